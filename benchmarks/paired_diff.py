"""Paired differences of two trees' `experiment compare` runs: seed by seed, new minus base, of
TCR, delay, energy per task and malicious share, mean ± 95 % CI (Student t over the seeds) per
scenario and scheme; a markdown table, and exit status 1 when a CI leaves out 0 or a mean TCR
difference exceeds `--tcr-tol`.

Each run directory holds one `compare.csv` (its per-seed rows). To compare revision REV with
the working tree on the same seeds, scenarios and schemes:

    git worktree add /tmp/base REV
    for s in baseline high_load high_threat; do
      for t in /tmp/base .; do
        PYTHONPATH=$t python -m skyfleet experiment compare --quick --seeds 10 --scenario $s \\
          --schemes local,greedy,gto,skychain --workers 1 --out /tmp/eq/$(basename $t)-$s
      done
    done
    python benchmarks/paired_diff.py /tmp/eq/base-{baseline,high_load,high_threat} \\
      --new /tmp/eq/.-{baseline,high_load,high_threat}
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

from skyfleet.experiments.stats import mean_ci95

METRICS = {
    "tcr": "TCR",
    "delay_s": "delay, s",
    "energy_task_j": "energy per task, J",
    "malicious_share": "malicious share",
}


def _rows(run: Path) -> dict[tuple[str, str, int], dict[str, str]]:
    with open(run / "compare.csv", newline="") as f:
        return {(r["scenario"], r["scheme"], int(r["seed"])): r for r in csv.DictReader(f)}


def _cell(diffs: list[float]) -> tuple[str, bool, float]:
    mean, ci, _ = mean_ci95(diffs)
    assert mean is not None
    ci = 0.0 if ci is None else ci
    return f"{mean:+.2e} ± {ci:.1e}", abs(mean) <= ci, mean


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("base", nargs="+", type=Path, help="the base tree's run directories")
    p.add_argument("--new", nargs="+", type=Path, required=True, help="the new tree's, as many")
    p.add_argument("--tcr-tol", type=float, default=0.003, help="largest |mean| TCR difference")
    a = p.parse_args()
    base: dict = {}
    new: dict = {}
    for d in a.base:
        base |= _rows(d)
    for d in a.new:
        new |= _rows(d)
    if base.keys() != new.keys():
        print(f"the runs differ: {sorted(base.keys() ^ new.keys())[:5]} …", file=sys.stderr)
        return 2
    groups: dict[tuple[str, str], list[int]] = {}
    for sc, scheme, seed in base:
        groups.setdefault((sc, scheme), []).append(seed)
    print("| scenario | scheme | seeds | " + " | ".join(METRICS.values()) + " |")
    print("|---|---|---|" + "---|" * len(METRICS))
    ok = True
    for (sc, scheme), seeds in groups.items():
        cells = []
        for m in METRICS:
            diffs = [float(new[sc, scheme, s][m]) - float(base[sc, scheme, s][m]) for s in seeds]
            text, holds, mean = _cell(diffs)
            ok &= holds and (m != "tcr" or abs(mean) <= a.tcr_tol)
            cells.append(text)
        print(f"| {sc} | {scheme} | {len(seeds)} | " + " | ".join(cells) + " |")
    n_base = sum(1 for k in base if base[k] == new[k])
    print(f"\n{n_base} of {len(base)} runs have every column equal in both trees.")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
