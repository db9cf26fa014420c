"""`skyfleet eval`: run a trained policy (deterministic actor), an outside policy
(``--policy module:function``: any callable from observations and masks to actions in one of the
env's action modes, `brain.policy.CallableScheme`), or any scheme by name, for E episodes of a
scenario and report the episode metrics with the same keys as `skyfleet run` (numbers are means
over the episodes; `per_episode` lists each episode's summary). Each episode starts the scheme
afresh (`reset`): a learning scheme such as `flao` learns again from scratch in each, and the
first episode is `skyfleet run --seed S` of the scheme."""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from skyfleet.brain.schemes import scheme_names
from skyfleet.commands import (
    add_options,
    record_spec_from_args,
    scenario_from_args,
    scheme_from_args,
)
from skyfleet.errors import UsageError
from skyfleet.lacnet.actions import ACTION_MODES


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_options(
        p,
        "policy",
        policy={
            "metavar": "PATH|bundled|MODULE:FUNCTION",
            "help": "weights of a learned scheme (an exported actor .npz, a checkpoint, a "
            "training output directory, or 'bundled'), or an outside policy: a callable "
            "(obs, mask) -> actions named as module:function or file.py:function",
        },
    )
    p.add_argument(
        "--actions",
        choices=sorted(ACTION_MODES),
        help="the action mode an outside policy answers in (default: its `actions` attribute, "
        "else hybrid)",
    )
    p.add_argument(
        "--scheme",
        help=f"a scheme by name instead of a policy alone: one of {', '.join(scheme_names())} "
        "(a learned one also takes --policy)",
    )
    add_options(p, "scenario", "set")
    p.add_argument("--episodes", type=int, default=1, help="episodes to evaluate")
    add_options(p, "slots", "chain", "no-chain", "record", "serve", "viewer", "json")
    add_options(p, "seed", seed={"help": "first episode seed (default: the scenario's)"})


def evaluate(
    policy,
    scenario="baseline",
    seed: int | None = None,
    episodes: int = 1,
    recorder=None,
    actions: str | None = None,
) -> dict:
    """Mean of `env.summary()` over `episodes` episodes (seeds seed, seed+1, …; default the
    scenario's seed) of `scenario` (a `Scenario` or a shipped name or TOML path); a `recorder`
    records them one after another on its one timeline. `policy` is a scheme (`reset`, `act`)
    or an outside callable (obs, mask) -> actions in the mode `actions` (`CallableScheme`)."""
    from skyfleet.brain.policy import CallableScheme
    from skyfleet.config import Scenario, load_scenario
    from skyfleet.lacnet.env import LacnetEnv
    from skyfleet.lacnet.episode import run_episode

    scheme = policy if hasattr(policy, "act") else CallableScheme(policy, actions)
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    seed = sc.seed if seed is None else int(seed)
    env = LacnetEnv(sc, seed=seed)
    per = []
    t0 = time.perf_counter()
    hooks = {} if recorder is None else {"on_start": recorder.start, "on_slot": recorder.log_slot}
    for e in range(episodes):
        s = run_episode(env, scheme, seed + e, **hooks)
        s.pop("wall_s")
        s["episode_seed"] = seed + e
        per.append(s)
    out: dict = {}
    for key, v in per[-1].items():
        vals = [p[key] for p in per]
        if isinstance(v, bool) or not isinstance(v, int | float):
            out[key] = v
        elif all(isinstance(x, int | float) for x in vals):
            if key == "slots":
                out[key] = v
            else:
                out[key] = int(np.sum(vals)) if isinstance(v, int) else float(np.mean(vals))
        else:
            good = [x for x in vals if x is not None]
            out[key] = float(np.mean(good)) if good else None
    if any(p.get("trust") is not None for p in per):
        out["trust"] = float(np.mean([p["trust"] for p in per if p.get("trust") is not None]))
    out["wall_s"] = time.perf_counter() - t0
    out["per_episode"] = [{k: v for k, v in p.items() if k != "nodes"} for p in per]
    return out


def main(args: argparse.Namespace) -> int:
    from skyfleet.brain.policy import (
        check_actor,
        is_callable_spec,
        load_callable,
        load_scheme_policy,
    )
    from skyfleet.lacnet.env import LacnetEnv

    if args.episodes < 1:
        raise UsageError(f"--episodes = {args.episodes}: expected a positive integer")
    if args.scheme is None and args.policy is None:
        raise UsageError("give --policy PATH (a trained policy) or --scheme NAME")
    if args.actions is not None and (args.policy is None or not is_callable_spec(args.policy)):
        raise UsageError("--actions: only an outside policy (--policy module:function) takes it")
    if args.scheme is None and is_callable_spec(args.policy):
        scheme = load_callable(args.policy, args.actions)
    elif args.scheme is None:
        scheme = load_scheme_policy(args.policy)
    else:
        scheme = scheme_from_args(args)
    record = record_spec_from_args(args)
    sc, seed = scenario_from_args(args, scheme)
    a = getattr(scheme, "actor", None)
    if a is not None:
        env = LacnetEnv(sc, seed=seed)
        check_actor(a, env, scheme.source)
    recorder = None
    if record:
        from skyfleet.record import open_recorder

        recorder = open_recorder(record)
    out = evaluate(scheme, sc, seed, args.episodes, recorder)
    if recorder is not None:
        recorder.close()
    out.update(
        {
            "scenario": sc.name,
            "scheme": scheme.name,
            "policy": None if args.policy is None else str(args.policy),
            "seed": seed,
            "episodes": args.episodes,
            "record": args.record,
        }
    )
    if args.json:
        print(json.dumps(out), flush=True)
    else:
        from skyfleet.commands.run import format_summary

        what = f"policy {args.policy}" if args.scheme is None else f"scheme {args.scheme}"
        print(f"{what}  ({args.episodes} episode(s), means)")
        print(format_summary(out), flush=True)
    if recorder is not None:
        recorder.linger()
    return 0
