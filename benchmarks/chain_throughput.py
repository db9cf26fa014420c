"""Real-chain throughput: slots/s of the LACNet env with the SS-PBFT engine, new code vs old.

    python benchmarks/chain_throughput.py [--n 20] [--slots 200] [--repeats 3] [--old REV]
                                          [--no-old] [--closed-form] [--profile K] [--json]

Runs the env's array API (greedy scheme, its own time included) with `trust.engine = "pbft"`
on one thread, best of `--repeats`. With `--old REV` (default: the commit before the chain's
speed-up work) the same measurement also runs on that revision's `skyfleet` package — taken
from git into a temporary directory, in a child process on the same CPU — and the figures are
printed as ratios against it; `--closed-form` adds the closed-form engine on the new path
(what the real chain costs over it). `--profile K` prints the K functions with the most own time
(cProfile, one run) with their call counts and shares, for wall-clock-independent comparison,
and the Ed25519 signatures of that run by the function that asked for them.
Pin it: `taskset -c 1 python benchmarks/chain_throughput.py`.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tarfile  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
OLD_REV = "990c51e"
"""The last commit before the chain's speed-up (issue 13 item 3)."""


def measure(n: int, slots: int, repeats: int, profile: int = 0, engine: str = "pbft") -> dict:
    from skyfleet.brain.schemes import make_scheme
    from skyfleet.config import load_scenario, replace
    from skyfleet.lacnet.env import LacnetEnv

    sc = load_scenario("baseline", [f"n_uav={n}", f"sim.slots={slots}"])
    sc = replace(sc, **{"trust.enabled": True, "trust.engine": engine})
    env = LacnetEnv(sc, seed=0)
    best = best_cpu = float("inf")
    for r in range(repeats):
        env.reset_arrays(r)
        scheme = make_scheme("greedy")
        scheme.reset(env, r)
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(slots):
            env.step_arrays(*scheme.act(env.observations, env.action_mask))
        best = min(best, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    out: dict = {
        "n": n,
        "slots": slots,
        "slots_per_s": slots / best,
        "ms_per_slot": best / slots * 1e3,
        "cpu_slots_per_s": slots / best_cpu,
    }
    if profile:
        out["profile"] = _profile(env, slots, profile)
    return out


def _profile(env, slots: int, k: int) -> list[dict]:
    import cProfile
    import pstats

    from skyfleet.brain.schemes import make_scheme

    env.reset_arrays(0)
    scheme = make_scheme("greedy")
    scheme.reset(env, 0)
    pr = cProfile.Profile()
    pr.enable()
    for _ in range(slots):
        env.step_arrays(*scheme.act(env.observations, env.action_mask))
    pr.disable()
    st = pstats.Stats(pr)
    total = sum(v[2] for v in st.stats.values())  # type: ignore[attr-defined]
    rows = sorted(st.stats.items(), key=lambda kv: -kv[1][2])[:k]  # type: ignore[attr-defined]
    out = []
    for (file, line, fn), (_cc, nc, tt, ct, _callers) in rows:
        out.append(
            {
                "function": _where(file, line, fn),
                "calls": nc,
                "own_s": tt,
                "own_pct": 100 * tt / total,
                "cum_s": ct,
            }
        )
    # who signs: the callers of the identities' `sign` from outside identity.py, with counts
    for (file, _line, fn), (*_, callers) in st.stats.items():  # type: ignore[attr-defined]
        outside = {c: v for c, v in callers.items() if not c[0].endswith("identity.py")}
        if fn == "sign" and file.endswith("identity.py") and outside:
            for c, v in sorted(outside.items(), key=lambda kv: -kv[1][1]):
                out.append({"function": _where(*c), "calls": v[1], "signs": True})
    return out


def _where(file: str, line: int, fn: str) -> str:
    return f"{Path(file).name}:{line}({fn})" if line else fn


def _old_tree(rev: str, tmp: str) -> Path:
    """`rev`'s skyfleet package, extracted from git into `tmp`."""
    arch = Path(tmp) / "old.tar"
    subprocess.run(
        ["git", "-C", str(ROOT), "archive", "-o", str(arch), rev, "skyfleet"], check=True
    )
    with tarfile.open(arch) as t:
        t.extractall(Path(tmp) / "src", filter="data")
    return Path(tmp) / "src"


def _child(path: Path, a: argparse.Namespace, engine: str = "pbft") -> dict:
    env = dict(os.environ, PYTHONPATH=str(path))
    cmd = [
        sys.executable,
        __file__,
        "--child",
        "--n",
        str(a.n),
        "--slots",
        str(a.slots),
        "--repeats",
        str(a.repeats),
        "--profile",
        str(a.profile if engine == "pbft" else 0),
        "--engine",
        engine,
    ]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
    return json.loads(r.stdout)


def _print_profile(name: str, rows: list[dict]) -> None:
    print(f"\nprofile, {name} (one run; own time, share of the profiled total)")
    print(f"{'calls':>9} {'own s':>7} {'own %':>6}  function")
    for r in rows:
        if not r.get("signs"):
            print(f"{r['calls']:>9} {r['own_s']:>7.3f} {r['own_pct']:>6.1f}  {r['function']}")
    print("signatures by caller")
    for r in rows:
        if r.get("signs"):
            print(f"{r['calls']:>9}  {r['function']}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=20)
    p.add_argument("--slots", type=int, default=200)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--old", default=OLD_REV, help="git revision of the old path")
    p.add_argument("--no-old", action="store_true", help="measure the new path only")
    p.add_argument("--closed-form", action="store_true", help="also the closed form (new path)")
    p.add_argument("--profile", type=int, default=0, metavar="K")
    p.add_argument("--engine", default="pbft", help=argparse.SUPPRESS)
    p.add_argument("--json", action="store_true")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.child:
        print(json.dumps(measure(a.n, a.slots, a.repeats, a.profile, a.engine)))
        return
    rows = {"new": _child(ROOT, a)}
    if not a.no_old:
        with tempfile.TemporaryDirectory() as tmp:
            rows["old"] = _child(_old_tree(a.old, tmp), a)
    if a.closed_form:
        rows["closed_form"] = _child(ROOT, a, "closed_form")
    if "old" in rows:
        old = rows["old"]
        for r in (v for k, v in rows.items() if k != "old"):
            r["ratio_vs_old"] = r["slots_per_s"] / old["slots_per_s"]
            r["cpu_ratio_vs_old"] = r["cpu_slots_per_s"] / old["cpu_slots_per_s"]
    if a.json:
        print(json.dumps(rows))
        return
    print(f"N = {a.n}, {a.slots} slots, greedy, best of {a.repeats}, one thread; ratios vs old")
    print("(cpu: slots per second of the process's own CPU time, which other load moves less)")
    print(
        f"{'path':>16} {'slots/s':>8} {'ms/slot':>8} {'ratio':>6} {'cpu slots/s':>12} {'ratio':>6}"
    )
    for name, r in rows.items():
        label = {"new": "pbft, new", "old": f"pbft, {a.old}", "closed_form": "closed form"}[name]
        ratio, cpu_ratio = r.get("ratio_vs_old", 1.0), r.get("cpu_ratio_vs_old", 1.0)
        print(
            f"{label:>16} {r['slots_per_s']:>8.1f} {r['ms_per_slot']:>8.2f} {ratio:>5.2f}x "
            f"{r['cpu_slots_per_s']:>12.1f} {cpu_ratio:>5.2f}x"
        )
    for name, r in rows.items():
        if "profile" in r:
            _print_profile(name, r["profile"])


if __name__ == "__main__":
    main()
