"""Golden numbers: record what the simulator computes, so a refactoring can show it changed none.

    python benchmarks/golden.py record [--out benchmarks/golden.json]   # before a change
    python benchmarks/golden.py check  [--out benchmarks/golden.json]   # after it

It runs `skyfleet run --json` (wall time, file paths and the ledger head's hash, which is of
the run's fresh signing keys, removed) for the baseline, high_load and high_threat scenarios ×
the local, greedy and bundled skychain schemes × seeds 1 and 2 × both chain engines (closed
form and the real SS-PBFT chain), at `--slots` slots (default 200), and `skyfleet eval
--policy bundled` on the closed form, and it trains the first `--train-episodes` episodes
(default 30) of `skyfleet train --scenario train_baseline --seed 0`
and keeps its log (wall time removed; `record --train-only` re-records just that, keeping the
runs). `check` compares both row for row. `check` exits 1 and lists every run
whose output differs from the recorded one (key by key), 0 when all are identical. The file
holds the numbers of the commit that recorded it; record again when a change is meant to move
them, and say so in the commit.

The numbers are the machine's too: numpy picks its SIMD loops by CPU, and float functions such
as tanh and exp (the numpy actor, the channel models) can differ in the last bit between
vector units. Recorded on the project's usual machine, the bundled skychain runs and the
training log differ on an AVX2-only AMD EPYC while the local and greedy runs agree. `record`
writes the CPU, numpy's release and the SIMD targets numpy uses (`machine`), and `check`
says when they are not this machine's. On a new machine, record the tree before a change
there first and check against that file:

    mkdir -p /tmp/base && git archive REV skyfleet benchmarks | tar -x -C /tmp/base
    PYTHONPATH=/tmp/base python /tmp/base/benchmarks/golden.py record --out /tmp/base.json
    python benchmarks/golden.py check --out /tmp/base.json
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SCENARIOS = ("baseline", "high_load", "high_threat")
SCHEMES = ("local", "greedy", "skychain")
SEEDS = (1, 2)
ENGINES = ("closed_form", "pbft")
DROP = ("wall_s", "record", "ledger")


def machine() -> dict:
    """What the numbers depend on beyond the code: the CPU, numpy's release and the SIMD
    targets numpy dispatches to on it (its float loops differ between them in the last bit)."""
    import platform

    import numpy as np

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    try:
        from numpy._core import _multiarray_umath as um

        feats = um.__cpu_features__
        simd = [t for t in um.__cpu_dispatch__ if feats.get(t)]
    except (ImportError, AttributeError):
        simd = []
    return {"cpu": cpu, "numpy": np.__version__, "simd": simd}


def _skyfleet(*args: str) -> dict:
    r = subprocess.run(
        [sys.executable, "-m", "skyfleet", *args], capture_output=True, text=True, check=False
    )
    if r.returncode != 0:
        raise SystemExit(f"skyfleet {' '.join(args)} failed: {r.stderr.strip()}")
    out = json.loads(r.stdout)
    for k in DROP:
        out.pop(k, None)
    if isinstance(out.get("ledger_head"), dict):  # its height is the run's; its hash is of the
        out["ledger_head"].pop("hash", None)  # run's fresh signing keys, another every run
    for p in out.get("per_episode", []):
        for k in DROP:
            p.pop(k, None)
    return out


def runs(slots: int) -> dict[str, dict]:
    out: dict[str, dict] = {}
    for engine in ENGINES:
        for sc in SCENARIOS:
            for scheme in SCHEMES:
                for seed in SEEDS:
                    args = ["run", "--scenario", sc, "--scheme", scheme, "--seed", str(seed)]
                    args += ["--chain"]  # every scheme on the chain engine under test
                    if scheme == "skychain":
                        args += ["--policy", "bundled"]
                    args += ["--set", f'trust.engine="{engine}"', "--slots", str(slots), "--json"]
                    key = f"run {sc} {scheme} seed {seed} {engine}"
                    t0 = time.perf_counter()
                    out[key] = _skyfleet(*args)
                    print(f"{key}: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    ev = ["eval", "--policy", "bundled", "--scenario", "baseline", "--episodes", "2"]
    ev += ["--set", 'trust.engine="closed_form"', "--slots", str(slots), "--json"]
    out["eval bundled baseline closed_form"] = _skyfleet(*ev)
    return out


def _rows(path: Path, n: int) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))[:n]
    for r in rows:
        r.pop("wall_s", None)
    return rows


def train_log(episodes: int) -> list[dict[str, str]]:
    """The log of `episodes` episodes of the convergence recipe (seed 0), wall time removed."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        args = ["train", "--scenario", "train_baseline", "--seed", "0", "--quiet"]
        args += ["--episodes", str(episodes), "--out", str(out)]
        r = subprocess.run(
            [sys.executable, "-m", "skyfleet", *args],
            capture_output=True,
            text=True,
            check=False,
        )
        if r.returncode != 0:
            raise SystemExit(f"skyfleet train failed: {r.stderr.strip()}")
        return _rows(out / "train.csv", episodes)


def train_differs(want: list[dict[str, str]]) -> list[str]:
    """Train as many episodes as `want` holds and list the rows of the log that differ."""
    have = train_log(len(want))
    pairs = zip(want, have, strict=False)
    bad = [f"train episode {w['episode']}: differs" for w, h in pairs if w != h]
    if len(have) != len(want):
        bad.append(f"train: {len(have)} rows, the recorded log has {len(want)}")
    return bad


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("action", choices=["record", "check"])
    p.add_argument("--out", default=str(Path(__file__).with_name("golden.json")))
    p.add_argument("--slots", type=int, default=200)
    p.add_argument("--train-episodes", type=int, default=30, help="0: no training log")
    p.add_argument(
        "--train-only", action="store_true", help="record: only the training log (keep the runs)"
    )
    a = p.parse_args()
    if a.action == "record":
        if a.train_only:
            data = json.loads(Path(a.out).read_text())
        else:
            data = {"slots": a.slots, "runs": runs(a.slots)}
        data["train"] = train_log(a.train_episodes) if a.train_episodes else []
        data["machine"] = machine()
        Path(a.out).write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
        n_runs, n_train = len(data["runs"]), len(data["train"])
        print(f"recorded {n_runs} runs, {n_train} training episodes to {a.out}")
        return 0
    try:
        want = json.loads(Path(a.out).read_text())
    except (OSError, ValueError) as err:
        print(f"{a.out}: cannot read the recorded numbers ({err})", file=sys.stderr)
        return 2
    here, there = machine(), want.get("machine")
    if there != here:
        print(
            f"recorded on {there or 'a machine it does not name'}, checked on {here}: runs that"
            " differ may be the machine's (see this script's docstring)"
        )
    have = runs(int(want["slots"]))
    bad = []
    for key, exp in want["runs"].items():
        got = have.get(key)
        if got != exp:
            diff = sorted(k for k in set(exp) | set(got or {}) if (got or {}).get(k) != exp.get(k))
            bad.append(f"{key}: differs in {', '.join(diff)}")
    for line in bad:
        print(line)
    print(f"{len(want['runs']) - len(bad)} of {len(want['runs'])} runs identical")
    want_train = want.get("train", [])[: a.train_episodes]
    if want_train:
        t0 = time.perf_counter()
        train_bad = train_differs(want_train)
        print(f"train: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
        for line in train_bad:
            print(line)
        print(
            f"train: {len(want_train) - len(train_bad)} of {len(want_train)} episodes "
            "identical to the recorded log"
        )
        bad += train_bad
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
