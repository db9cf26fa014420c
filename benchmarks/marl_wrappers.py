"""What TorchRL's wrapper costs: slots/s of the env's own dict step against a TorchRL rollout of
the same env (discrete mode, every agent computing locally or a random masked action).

    python benchmarks/marl_wrappers.py [--scenario train_baseline] [--slots 300]

Needs the ``torchrl`` extra. One thread; figures printed, never asserted.
"""

from __future__ import annotations

import argparse
import time

import torch
from torchrl.envs import PettingZooWrapper

import skyfleet


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="train_baseline")
    p.add_argument("--slots", type=int, default=300)
    args = p.parse_args()
    torch.set_num_threads(1)
    env = skyfleet.make_env(args.scenario, actions="discrete")
    env.reset(seed=0)
    t0 = time.perf_counter()
    for i in range(args.slots):
        if not env.agents:
            env.reset(seed=i)
        env.step(dict.fromkeys(env.agents, 0))
    raw = args.slots / (time.perf_counter() - t0)
    wrapped = PettingZooWrapper(
        skyfleet.make_env(args.scenario, actions="discrete"), categorical_actions=True
    )
    torch.manual_seed(0)
    t0 = time.perf_counter()
    wrapped.rollout(args.slots, break_when_any_done=False)
    rollout = args.slots / (time.perf_counter() - t0)
    print(
        f"{args.scenario} (N = {env.n}): env.step {raw:.0f} slots/s, "
        f"TorchRL PettingZooWrapper rollout {rollout:.0f} slots/s ({raw / rollout:.1f}x slower)"
    )


if __name__ == "__main__":
    main()
