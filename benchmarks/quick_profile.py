"""Wall and CPU time of every `skyfleet experiment NAME --quick` command of docs/results.md.

    python benchmarks/quick_profile.py --out results/quick [--only compare,ablation] [--json]

Runs, one after the other, each command that regenerates a table or figure of
`docs/results.md` with the quick profile (the commands printed there: compare and ablation in
the three scenarios, the three sweeps, convergence in the three scenarios), each with `--out
OUT/<name>` and the default workers (one per core). Prints per command the jobs it ran, its
wall time and the CPU time of its processes (user + sys of the command and its workers,
from `resource.getrusage(RUSAGE_CHILDREN)`), the load average before and after, and the
totals. What the commands write stays under OUT (copy the tables and plots into docs by
hand).

Figures, not asserts: on a shared machine wall time varies with what else runs; CPU time is
the steadier figure.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

SCENARIOS = ("baseline", "high_threat", "high_load")

COMMANDS: list[tuple[str, list[str]]] = [
    *((f"compare-{s}", ["compare", "--scenario", s, "--seeds", "10"]) for s in SCENARIOS),
    *((f"ablation-{s}", ["ablation", "--scenario", s, "--seeds", "5"]) for s in SCENARIOS),
    *(
        (e, [e, "--scenario", "baseline", "--seeds", "3"])
        for e in ("sweep-arrival", "sweep-density", "sweep-agents")
    ),
    *((f"convergence-{s}", ["convergence", "--scenario", s, "--seeds", "3"]) for s in SCENARIOS),
]
"""(name, arguments after `skyfleet experiment`, before `--quick --out DIR`)."""


def _children_cpu() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def _jobs(stderr: str) -> int:
    """Jobs the command reported done on stderr (one progress line per job: "[k/n] …")."""
    done = [ln for ln in stderr.splitlines() if ln.startswith("[")]
    return len(done)


def run(name: str, args: list[str], out: Path) -> dict:
    cmd = [sys.executable, "-m", "skyfleet", "experiment", *args, "--quick", "--out", str(out)]
    load0 = os.getloadavg()[0]
    c0, t0 = _children_cpu(), time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True)
    wall, cpu = time.perf_counter() - t0, _children_cpu() - c0
    if r.returncode != 0:
        tail = r.stderr.strip().splitlines()[-1:] or ["(no stderr)"]
        raise SystemExit(f"{name}: `{' '.join(cmd[1:])}` exited {r.returncode}: {tail[0]}")
    return {
        "name": name,
        "command": "skyfleet experiment " + " ".join(args) + " --quick",
        "jobs": _jobs(r.stderr),
        "wall_s": wall,
        "cpu_s": cpu,
        "load_before": load0,
        "load_after": os.getloadavg()[0],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--out", default="results/quick", help="one folder per command under it")
    ap.add_argument(
        "--only", default="", help="comma-separated names or prefixes (compare, ablation-baseline…)"
    )
    ap.add_argument("--json", action="store_true", help="print the rows as JSON")
    a = ap.parse_args()
    only = [s for s in a.only.split(",") if s]
    unknown = [s for s in only if not any(n.startswith(s) for n, _ in COMMANDS)]
    if unknown:
        ap.error(f"--only: {unknown[0]!r} names no command ({', '.join(n for n, _ in COMMANDS)})")
    todo = [(n, c) for n, c in COMMANDS if not only or any(n.startswith(s) for s in only)]
    rows = []
    for name, args in todo:
        row = run(name, args, Path(a.out) / name)
        rows.append(row)
        print(
            f"{row['command']}: {row['jobs']} jobs, wall {row['wall_s']:.1f} s, "
            f"CPU {row['cpu_s']:.1f} s, load {row['load_before']:.1f} → {row['load_after']:.1f}",
            file=sys.stderr,
            flush=True,
        )
    total = {
        "wall_s": sum(r["wall_s"] for r in rows),
        "cpu_s": sum(r["cpu_s"] for r in rows),
        "jobs": sum(r["jobs"] for r in rows),
    }
    if a.json:
        print(json.dumps({"commands": rows, "total": total}, indent=1))
        return
    print("| command | jobs | wall | CPU (user + sys) | load before → after |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(
            f"| `{r['command']}` | {r['jobs']} | {r['wall_s']:.0f} s | {r['cpu_s']:.0f} s "
            f"| {r['load_before']:.1f} → {r['load_after']:.1f} |"
        )
    print(
        f"| all | {total['jobs']} | {total['wall_s']:.0f} s ({total['wall_s'] / 60:.1f} min) "
        f"| {total['cpu_s']:.0f} s | |"
    )


if __name__ == "__main__":
    main()
