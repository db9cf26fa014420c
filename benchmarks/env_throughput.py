"""Fast-path throughput: the single env's slots/s and the batched env's env-slots/s, N = 5…25.

Runs the envs' array API with a fixed policy (default `greedy`; the policy's own time is
included) on one thread. Also prints the cost per slot divided by N·(M + N) — the size of the
A2G (N×M) and A2A (N×N) channel state — which should stay flat if the cost per slot grows no
faster than N·(M + N).

    python benchmarks/env_throughput.py [--slots 1000] [--scheme greedy] [--no-chain]
                                        [--engine closed_form|pbft] [--json]
                                        [--num-envs 1,8,64,256] [--vec-slots 100]
                                        [--rng both|exact|batched] [--baseline REV]

Rows (`--json`): `n`, `slots_per_s` (env-slots/s for a batch), `agent_steps_per_s`,
`us_per_slot`, `ns_per_link`, plus `num_envs` (1 for the single env), `engine` (the chain
engine: `none` without the chain) and `path` (`single`, `batched-exact`, `batched-rng`, or
`baseline@REV`). The batched env runs without the chain only (`skyfleet.lacnet.vec`), so its
rows come with `--no-chain`. `--baseline REV` also measures the single env of git revision
REV (extracted to a temporary directory, run in a subprocess in this run) and prints the
ratios against it. The memory lines: the bytes one env's state takes (single, and per env of
a batch of 64) and a replay of 1e6 transitions at N = 20 (`skyfleet/brain/replay.py`).

The fast-path figure the issue targets is `--no-chain`; `--engine pbft` runs the real SS-PBFT
chain (use fewer slots: it costs tens of ms per block).
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402
from pathlib import Path  # noqa: E402

from skyfleet.brain.schemes import make_scheme  # noqa: E402
from skyfleet.config import load_scenario, replace  # noqa: E402
from skyfleet.lacnet.env import LacnetEnv  # noqa: E402

NS = (5, 10, 15, 20, 25)


def _scenario(n: int, slots: int, chain: bool, engine: str):
    sc = load_scenario("baseline", [f"n_uav={n}", f"sim.slots={slots}"])
    return replace(sc, **{"trust.enabled": chain, "trust.engine": engine})


def _row(n: int, m: int, env_slots: int, best: float, num_envs: int, engine: str, path: str):
    us_per_slot = best / env_slots * 1e6
    return {
        "n": n,
        "slots_per_s": env_slots / best,
        "agent_steps_per_s": env_slots * n / best,
        "us_per_slot": us_per_slot,
        "ns_per_link": us_per_slot * 1e3 / (n * (m + n)),
        "num_envs": num_envs,
        "engine": engine,
        "path": path,
    }


def _best(env, scheme_name: str, slots: int, repeats: int, seeds_per_run: int) -> float:
    """Best wall time of `repeats` runs of `slots` steps (episode seeds r·seeds_per_run…)."""
    best = float("inf")
    for r in range(repeats):
        env.reset_arrays(r * seeds_per_run)
        scheme = make_scheme(scheme_name)
        scheme.reset(env, r)
        t0 = time.perf_counter()
        for _ in range(slots):
            env.step_arrays(*scheme.act(env.observations, env.action_mask))
        best = min(best, time.perf_counter() - t0)
    return best


def measure(
    n: int, slots: int, scheme_name: str, chain: bool, engine: str = "closed_form", repeats: int = 3
) -> dict:
    """The single env: best of `repeats` runs of `slots` slots."""
    sc = _scenario(n, slots, chain, engine)
    best = _best(LacnetEnv(sc, seed=0), scheme_name, slots, repeats, 1)
    return _row(n, sc.tasks.n_devices, slots, best, 1, engine if chain else "none", "single")


def measure_vec(
    n: int, num_envs: int, slots: int, scheme_name: str, rng: str, repeats: int = 3
) -> dict:
    """The batched env (no chain): best of `repeats` runs of `slots` steps of `num_envs` envs."""
    from skyfleet.lacnet.vec import VecLacnetEnv

    sc = _scenario(n, slots, False, "closed_form")
    best = _best(VecLacnetEnv(sc, num_envs, seed=0, rng=rng), scheme_name, slots, repeats, num_envs)
    path = "batched-exact" if rng == "exact" else "batched-rng"
    return _row(n, sc.tasks.n_devices, slots * num_envs, best, num_envs, "none", path)


def baseline_rows(rev: str, a: argparse.Namespace) -> list[dict]:
    """The single-env rows of git revision `rev`, measured now by its own benchmark."""
    root = Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory() as tmp:
        archive = subprocess.run(
            ["git", "-C", str(root), "archive", rev], capture_output=True, check=True
        )
        subprocess.run(["tar", "-x", "-C", tmp], input=archive.stdout, check=True)
        args = [sys.executable, str(Path(tmp) / "benchmarks" / "env_throughput.py"), "--json"]
        args += ["--slots", str(a.slots), "--scheme", a.scheme, "--repeats", str(a.repeats)]
        args += ["--no-chain"] if a.no_chain else ["--engine", a.engine]
        out = subprocess.run(
            args, capture_output=True, text=True, check=True, env={**os.environ, "PYTHONPATH": tmp}
        )
    rows = [r for r in json.loads(out.stdout) if r.get("num_envs", 1) == 1]
    for r in rows:
        r.update(num_envs=1, engine="none" if a.no_chain else a.engine, path=f"baseline@{rev}")
    return rows


def memory() -> dict:
    """Bytes of one env's state (single env; per env of a batch of 64) and of a replay of 1e6
    transitions at N = 20, from what is allocated (tracemalloc) and the replay's dtypes."""
    from skyfleet.brain.replay import Replay, ReplaySpec
    from skyfleet.lacnet.vec import VecLacnetEnv

    sc = _scenario(20, 10, False, "closed_form")
    out = {}
    for label, build, per in (
        ("single_env_bytes", lambda: LacnetEnv(sc, seed=0), 1),
        ("batched_env_bytes_per_env", lambda: VecLacnetEnv(sc, 64, seed=0), 64),
    ):
        tracemalloc.start()
        env = build()
        env.reset_arrays(0)
        scheme = make_scheme("greedy")
        scheme.reset(env, 0)
        for _ in range(3):
            env.step_arrays(*scheme.act(env.observations, env.action_mask))
        out[label] = tracemalloc.get_traced_memory()[0] / per
        tracemalloc.stop()
        del env
    env = LacnetEnv(sc, seed=0)
    spec = ReplaySpec(1, sc.n_uav, env.layout.dim, env.state_dim, env.k + 1)
    one = Replay(spec)
    per_t = sum(v.nbytes for v in vars(one).values() if hasattr(v, "nbytes"))
    out["replay_bytes_per_1e6_transitions_n20"] = per_t * 1_000_000
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--slots", type=int, default=1000)
    p.add_argument("--scheme", default="greedy")
    p.add_argument("--no-chain", action="store_true")
    p.add_argument("--engine", default="closed_form", choices=["closed_form", "pbft"])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--json", action="store_true")
    p.add_argument("--num-envs", default="1,8,64,256", help="batch sizes (no chain only)")
    p.add_argument("--vec-slots", type=int, default=100, help="steps per batched measurement")
    p.add_argument("--rng", default="both", choices=["both", "exact", "batched"])
    p.add_argument("--baseline", metavar="REV", help="also measure the single env of REV")
    p.add_argument("--ns", default=",".join(map(str, NS)), help="fleet sizes N")
    a = p.parse_args()
    ns = [int(x) for x in a.ns.split(",")]
    rows = [measure(n, a.slots, a.scheme, not a.no_chain, a.engine, a.repeats) for n in ns]
    if a.no_chain and a.num_envs:
        modes = ["exact", "batched"] if a.rng == "both" else [a.rng]
        for mode in modes:
            for e in (int(x) for x in a.num_envs.split(",")):
                rows += [measure_vec(n, e, a.vec_slots, a.scheme, mode, a.repeats) for n in ns]
    base = baseline_rows(a.baseline, a) if a.baseline else []
    rows += base
    if a.json:
        print(json.dumps(rows))
        return
    chain = "off" if a.no_chain else f"on ({a.engine})"
    print(f"scheme {a.scheme}, chain {chain}, best of {a.repeats}, one thread")
    print(
        f"{'path':>14} {'E':>4} {'N':>3} {'slots/s':>9} {'agent-steps/s':>14} {'us/slot':>8} "
        f"{'ns per N(M+N)':>14} {'vs baseline':>11}"
    )
    base_by_n = {r["n"]: r["slots_per_s"] for r in base}
    for r in rows:
        ratio = ""
        if r["n"] in base_by_n and not r["path"].startswith("baseline"):
            ratio = f"{r['slots_per_s'] / base_by_n[r['n']]:.2f}x"
        print(
            f"{r['path']:>14} {r['num_envs']:>4} {r['n']:>3} {r['slots_per_s']:>9.0f} "
            f"{r['agent_steps_per_s']:>14.0f} {r['us_per_slot']:>8.1f} "
            f"{r['ns_per_link']:>14.1f} {ratio:>11}"
        )
    mem = memory()
    print(
        f"memory: single env {mem['single_env_bytes'] / 1e3:.0f} kB, batched env "
        f"{mem['batched_env_bytes_per_env'] / 1e3:.0f} kB per env (E = 64), replay of 1e6 "
        f"transitions at N = 20 {mem['replay_bytes_per_1e6_transitions_n20'] / 1e9:.2f} GB"
    )


if __name__ == "__main__":
    main()
