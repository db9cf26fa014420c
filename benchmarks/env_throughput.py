"""Fast-path throughput: the single env's slots/s and the batched env's env-slots/s, N = 5…25.

Runs the envs' array API with a fixed policy (default `greedy`; the policy's own time is
included) on one thread. Also prints the cost per slot divided by N·(M + N) — the size of the
A2G (N×M) and A2A (N×N) channel state — which should stay flat if the cost per slot grows no
faster than N·(M + N).

    python benchmarks/env_throughput.py [--slots 1000] [--scheme greedy] [--no-chain]
                                        [--engine closed_form|pbft] [--json]
                                        [--num-envs 1,8,64,256] [--vec-slots 100]
                                        [--rng both|exact|batched] [--baseline REV]
                                        [--clock cpu|wall] [--ns 5,10,15,20,25]

Rows (`--json`): `n`, `slots_per_s` (env-slots/s for a batch), `agent_steps_per_s`,
`us_per_slot`, `ns_per_link`, plus `num_envs` (1 for the single env), `engine` (the chain
engine: `none` without the chain), `path` (`single`, `batched-exact`, `batched-rng`; a
baseline's rows `PATH@REV`), `env_bytes_per_env` (what one env's state takes: the single env, or
the batch's over E, traced after a few steps) and `replay_bytes_1e6` (a replay of 1e6
transitions at that N, `skyfleet/brain/replay.py`). The batched env (`skyfleet.lacnet.vec`) runs
without the chain or with the closed form, so its rows come with `--no-chain` or the default
`--engine closed_form`, not with `--engine pbft`. `--baseline REV` also runs this
script on the package of git revision REV (extracted to a temporary directory, run in a
subprocess in this run: the same harness, clock, N, E and modes) and prints each row's ratio to
REV's row of the same path, E and N (REV's single env where REV has no batched env). Times are
the process's CPU time (`--clock cpu`, the default: other work on the machine moves it least) or
wall time (`--clock wall`), best of `--repeats`. The memory line: per env at N = 20 (single; E =
64) and the replay at N = 20.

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
    return {  # (the memory keys are added by main)
        "n": n,
        "slots_per_s": env_slots / best,
        "agent_steps_per_s": env_slots * n / best,
        "us_per_slot": us_per_slot,
        "ns_per_link": us_per_slot * 1e3 / (n * (m + n)),
        "num_envs": num_envs,
        "engine": engine,
        "path": path,
    }


CLOCKS = {"cpu": time.process_time, "wall": time.perf_counter}
"""`cpu`: the process's CPU time (what the machine's other work moves least); `wall`."""
_clock = CLOCKS["cpu"]


def _best(env, scheme_name: str, slots: int, repeats: int, seeds_per_run: int) -> float:
    """Best time of `repeats` runs of `slots` steps (episode seeds r·seeds_per_run…)."""
    best = float("inf")
    for r in range(repeats):
        env.reset_arrays(r * seeds_per_run)
        scheme = make_scheme(scheme_name)
        scheme.reset(env, r)
        t0 = _clock()
        for _ in range(slots):
            env.step_arrays(*scheme.act(env.observations, env.action_mask))
        best = min(best, _clock() - t0)
    return best


def measure(
    n: int, slots: int, scheme_name: str, chain: bool, engine: str = "closed_form", repeats: int = 3
) -> dict:
    """The single env: best of `repeats` runs of `slots` slots."""
    sc = _scenario(n, slots, chain, engine)
    best = _best(LacnetEnv(sc, seed=0), scheme_name, slots, repeats, 1)
    return _row(n, sc.tasks.n_devices, slots, best, 1, engine if chain else "none", "single")


def measure_vec(
    n: int,
    num_envs: int,
    slots: int,
    scheme_name: str,
    rng: str,
    repeats: int = 3,
    chain: bool = False,
) -> dict:
    """The batched env (no chain, or the closed form): best of `repeats` runs of `slots` steps
    of `num_envs` envs."""
    from skyfleet.lacnet.vec import VecLacnetEnv

    sc = _scenario(n, slots, chain, "closed_form")
    best = _best(VecLacnetEnv(sc, num_envs, seed=0, rng=rng), scheme_name, slots, repeats, num_envs)
    path = "batched-exact" if rng == "exact" else "batched-rng"
    engine = "closed_form" if chain else "none"
    return _row(n, sc.tasks.n_devices, slots * num_envs, best, num_envs, engine, path)


def baseline_rows(rev: str, a: argparse.Namespace) -> list[dict]:
    """The rows of git revision `rev`'s package, measured now by this script (the same clock,
    N, E and modes; no batched rows where REV has no batched env), `path` suffixed `@rev`."""
    root = Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory() as tmp:
        archive = subprocess.run(
            ["git", "-C", str(root), "archive", rev], capture_output=True, check=True
        )
        subprocess.run(["tar", "-x", "-C", tmp], input=archive.stdout, check=True)
        args = [sys.executable, str(Path(__file__).resolve()), "--json", "--clock", a.clock]
        args += ["--slots", str(a.slots), "--scheme", a.scheme, "--repeats", str(a.repeats)]
        args += ["--no-chain"] if a.no_chain else ["--engine", a.engine]
        args += ["--ns", a.ns, "--vec-slots", str(a.vec_slots), "--rng", a.rng]
        has_vec = (Path(tmp) / "skyfleet" / "lacnet" / "vec.py").exists()
        args += ["--num-envs", a.num_envs if has_vec else ""]
        env = {**os.environ, "PYTHONPATH": tmp}
        out = subprocess.run(args, capture_output=True, text=True, check=True, env=env)
    rows = json.loads(out.stdout)
    for r in rows:
        r["path"] = f"{r['path']}@{rev}"
    return rows


def _ratio(row: dict, base: list[dict]) -> str:
    """`row`'s slots/s over the baseline row of its path, E and N (else REV's single env)."""
    key = (row["path"], row["num_envs"], row["n"])
    by_key = {(r["path"].split("@")[0], r["num_envs"], r["n"]): r for r in base}
    ref = by_key.get(key) or by_key.get(("single", 1, row["n"]))
    if ref is None or row["path"].count("@"):
        return ""
    mark = "" if ref is by_key.get(key) else " (vs single)"
    return f"{row['slots_per_s'] / ref['slots_per_s']:.2f}x{mark}"


def env_bytes(n: int, num_envs: int, chain: bool = False, engine: str = "closed_form") -> float:
    """Bytes one env's state takes at N = n: what building it, a reset and three steps leave
    allocated (tracemalloc), over E for a batch (`num_envs` 0: the single env)."""
    from skyfleet.lacnet.vec import VecLacnetEnv

    sc = _scenario(n, 10, chain, engine)
    tracemalloc.start()
    env = VecLacnetEnv(sc, num_envs, seed=0) if num_envs else LacnetEnv(sc, seed=0)
    env.reset_arrays(0)
    scheme = make_scheme("greedy")
    scheme.reset(env, 0)
    for _ in range(3):
        env.step_arrays(*scheme.act(env.observations, env.action_mask))
    used = tracemalloc.get_traced_memory()[0]
    tracemalloc.stop()
    return used / max(num_envs, 1)


def replay_bytes(n: int, transitions: int = 1_000_000) -> int:
    """Bytes of a replay of `transitions` at N = n (the replay's arrays for one, times)."""
    from skyfleet.brain.replay import Replay, ReplaySpec

    env = LacnetEnv(_scenario(n, 10, False, "closed_form"), seed=0)
    one = Replay(ReplaySpec(1, n, env.layout.dim, env.state_dim, env.k + 1))
    return sum(v.nbytes for v in vars(one).values() if hasattr(v, "nbytes")) * transitions


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--slots", type=int, default=1000)
    p.add_argument("--scheme", default="greedy")
    p.add_argument("--no-chain", action="store_true")
    p.add_argument("--engine", default="closed_form", choices=["closed_form", "pbft"])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--json", action="store_true")
    p.add_argument("--num-envs", default="1,8,64,256", help="batch sizes (not with pbft)")
    p.add_argument("--vec-slots", type=int, default=100, help="steps per batched measurement")
    p.add_argument("--rng", default="both", choices=["both", "exact", "batched"])
    p.add_argument("--baseline", metavar="REV", help="also measure the single env of REV")
    p.add_argument("--ns", default=",".join(map(str, NS)), help="fleet sizes N")
    p.add_argument("--clock", default="cpu", choices=sorted(CLOCKS), help="what is timed")
    a = p.parse_args()
    global _clock
    _clock = CLOCKS[a.clock]
    ns = [int(x) for x in a.ns.split(",")]
    rows = [measure(n, a.slots, a.scheme, not a.no_chain, a.engine, a.repeats) for n in ns]
    if (a.no_chain or a.engine == "closed_form") and a.num_envs:
        modes = ["exact", "batched"] if a.rng == "both" else [a.rng]
        for mode in modes:
            for e in (int(x) for x in a.num_envs.split(",")):
                rows += [
                    measure_vec(n, e, a.vec_slots, a.scheme, mode, a.repeats, not a.no_chain)
                    for n in ns
                ]
    for r in rows:
        chain_on = r["engine"] != "none"
        vec_e = 0 if r["path"] == "single" else r["num_envs"]
        r["env_bytes_per_env"] = env_bytes(r["n"], vec_e, chain_on, a.engine)
        r["replay_bytes_1e6"] = replay_bytes(r["n"])
    base = baseline_rows(a.baseline, a) if a.baseline else []
    rows += base
    if a.json:
        print(json.dumps(rows))
        return
    chain = "off" if a.no_chain else f"on ({a.engine})"
    print(f"scheme {a.scheme}, chain {chain}, best of {a.repeats}, one thread, {a.clock} time")
    print(
        f"{'path':>20} {'E':>4} {'N':>3} {'slots/s':>9} {'agent-steps/s':>14} {'us/slot':>8} "
        f"{'ns per N(M+N)':>14} {'kB/env':>7} {'vs ' + (a.baseline or 'baseline'):>18}"
    )
    for r in rows:
        kb = f"{r['env_bytes_per_env'] / 1e3:.0f}" if "env_bytes_per_env" in r else ""
        print(
            f"{r['path']:>20} {r['num_envs']:>4} {r['n']:>3} {r['slots_per_s']:>9.0f} "
            f"{r['agent_steps_per_s']:>14.0f} {r['us_per_slot']:>8.1f} "
            f"{r['ns_per_link']:>14.1f} {kb:>7} {_ratio(r, base):>18}"
        )
    vec64 = env_bytes(20, 64, not a.no_chain) if a.engine == "closed_form" else float("nan")
    print(
        f"memory at N = 20: single env {env_bytes(20, 0) / 1e3:.0f} kB, batched env "
        f"{vec64 / 1e3:.0f} kB per env (E = 64), replay of 1e6 transitions "
        f"{replay_bytes(20) / 1e9:.2f} GB"
    )


if __name__ == "__main__":
    main()
