"""One episode of a scheme in the fast path: the loop `skyfleet run`, `skyfleet eval` (and the
experiments) share. It owns nothing but the loop; what happens after each slot (a recording,
a progress bar) is the caller's `on_slot`.

A scheme that learns from its agents' own experience has a `learn(outcomes)` method: the loop
hands it, after every slot, the `env.outcomes` its requesters learned during that slot
(`skyfleet.lacnet.outcomes`), before it acts on the next."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any


def run_episode(
    env: Any,
    scheme: Any,
    seed: int,
    slots: int | None = None,
    on_slot: Callable[[Any], None] | None = None,
    on_start: Callable[[Any], None] | None = None,
) -> Any:
    """Reset `env` and `scheme` with `seed`, step `slots` slots (default: the scenario's) with
    the scheme's actions, and return `env.summary()` with the loop's wall time (`wall_s`).
    `on_start(env)` runs after the reset, `on_slot(env)` after every slot. A batched env
    (`VecLacnetEnv`: episodes seed, seed + 1, …) gives one summary per env, each with the
    batch's wall time."""
    n = env.scenario.sim.slots if slots is None else slots
    t0 = time.perf_counter()
    env.reset_arrays(seed)
    scheme.reset(env, seed)
    if on_start is not None:
        on_start(env)
    learn = getattr(scheme, "learn", None)
    for _ in range(n):
        env.step_arrays(*scheme.act(env.observations, env.action_mask))
        if learn is not None:
            learn(env.outcomes)
        if on_slot is not None:
            on_slot(env)
    out = env.summary()
    wall = time.perf_counter() - t0
    for summary in out if isinstance(out, list) else [out]:
        summary["wall_s"] = wall
    return out
