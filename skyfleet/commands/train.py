"""`skyfleet train`: train the hybrid-action MADDPG on a scenario (CSV log, checkpoints, resume).

Outputs in --out DIR: `train.csv` (one row per episode: reward and the four metrics),
`scenario.toml` (resolved), `checkpoints/ep_NNNNNN.pt` (weights, optimisers, RNG states,
scenario, package versions) and `actor.npz` (the latest actor for the numpy runtime).
TensorBoard is not written: `torch.utils.tensorboard` needs the `tensorboard` package, which
is not a dependency.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from skyfleet.commands import add_scenario_arguments
from skyfleet.config import load_scenario, replace
from skyfleet.errors import UsageError
from skyfleet.progress import Progress


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_scenario_arguments(p)
    p.add_argument("--episodes", type=int, default=None, help="episodes to train (default 300)")
    p.add_argument(
        "--episode-slots",
        type=int,
        default=None,
        help="slots per training episode (default: scenario's sim.slots)",
    )
    p.add_argument("--seed", type=int, default=0, help="training seed")
    p.add_argument("--out", help="output directory (must be new or empty)")
    p.add_argument(
        "--resume", metavar="DIR", help="continue the run in DIR from its latest checkpoint"
    )
    p.add_argument("--update-every", type=int, default=1, help="env steps between update rounds")
    p.add_argument("--updates-per", type=int, default=1, help="gradient steps per update round")
    p.add_argument("--warmup", type=int, default=1000, help="exploration steps before updates")
    p.add_argument("--temp-start", type=float, default=1.0, help="Gumbel temperature at start")
    p.add_argument("--temp-end", type=float, default=0.5, help="Gumbel temperature after annealing")
    p.add_argument("--noise-start", type=float, default=0.3, help="control noise std at start")
    p.add_argument(
        "--noise-end", type=float, default=0.05, help="control noise std after annealing"
    )
    p.add_argument("--anneal-episodes", type=int, default=150, help="episodes of linear annealing")
    p.add_argument(
        "--per-agent",
        action="store_true",
        help="N actors and N critics (the paper's layout) instead of shared ones with an id",
    )
    p.add_argument("--no-chain", action="store_true", help="ablation: train without the chain")
    p.add_argument("--no-trust-reward", action="store_true", help="ablation: w_R = 0")
    p.add_argument(
        "--no-rep-obs", action="store_true", help="ablation: hide reputations from the actor"
    )
    p.add_argument(
        "--discrete-only",
        action="store_true",
        help="ablation: offloading head only (hover, full power, full CPU)",
    )
    p.add_argument(
        "--hover",
        action="store_true",
        help="hold velocities at 0 (no trajectory control); P_tx, f_alloc still learned",
    )
    p.add_argument(
        "--team-reward",
        type=float,
        default=0.0,
        metavar="C",
        help="critics learn (1-C)*r_i + C*mean_j r_j (0: the paper's per-agent reward)",
    )
    p.add_argument(
        "--critic-warmup",
        type=int,
        default=0,
        metavar="U",
        help="updates of the critics alone before the actors follow",
    )
    p.add_argument("--checkpoint-every", type=int, default=50, help="episodes between checkpoints")
    p.add_argument("--threads", type=int, default=1, help="torch threads (this machine: 2 cores)")
    p.add_argument("--progress", action="store_true", help="progress bar even if not a TTY")
    p.add_argument("--quiet", action="store_true", help="no per-episode lines on stderr")


def main(args: argparse.Namespace) -> int:
    from skyfleet.brain.training import TrainConfig, Trainer

    if args.resume:
        if args.out and Path(args.out).resolve() != Path(args.resume).resolve():
            raise UsageError("--resume continues in its own directory: drop --out")
        if args.episodes is not None and args.episodes < 1:
            raise UsageError(f"--episodes = {args.episodes}: expected a positive integer")
        trainer = Trainer.resume(args.resume, episodes=args.episodes)
        if trainer.episode >= trainer.cfg.episodes:
            raise UsageError(
                f"--resume {args.resume}: already at episode {trainer.episode} of "
                f"{trainer.cfg.episodes}; pass a larger --episodes"
            )
    else:
        if not args.out:
            raise UsageError("--out DIR is required (or --resume DIR)")
        out = Path(args.out)
        if out.exists() and any(out.iterdir()):
            raise UsageError(
                f"--out = {args.out!r}: directory is not empty (use --resume to continue)"
            )
        sc = load_scenario(args.scenario, args.overrides)
        if args.no_chain:
            sc = replace(sc, **{"trust.enabled": False})
        if args.no_trust_reward:
            sc = replace(sc, **{"reward.w_r": 0.0})
        cfg = TrainConfig(
            episodes=300 if args.episodes is None else args.episodes,
            episode_slots=args.episode_slots,
            seed=args.seed,
            update_every=args.update_every,
            updates_per=args.updates_per,
            warmup_steps=args.warmup,
            temp_start=args.temp_start,
            temp_end=args.temp_end,
            noise_start=args.noise_start,
            noise_end=args.noise_end,
            anneal_episodes=args.anneal_episodes,
            share_actor=not args.per_agent,
            share_critic=not args.per_agent,
            discrete_only=args.discrete_only,
            hover=args.hover,
            team_reward=args.team_reward,
            critic_warmup=args.critic_warmup,
            rep_obs=not args.no_rep_obs,
            checkpoint_every=args.checkpoint_every,
            threads=args.threads,
        )
        trainer = Trainer(sc, cfg, out)
    todo = trainer.cfg.episodes - trainer.episode
    bar = Progress(todo, "episodes", enabled=args.progress or sys.stderr.isatty())

    def report(row: dict) -> None:
        bar.update(1)
        if not args.quiet and not bar.enabled:
            print(
                f"episode {row['episode']}  reward {row['reward']:.2f}  tcr {row['tcr']:.3f}  "
                f"delay {row['delay_s']:.2f} s  energy {row['energy_task_j']:.2f} J  "
                f"malicious {row['malicious_share']:.3f}  ({row['wall_s']:.1f} s)",
                file=sys.stderr,
            )

    trainer.run(progress=report)
    bar.close()
    print(
        f"trained {trainer.episode} episodes, {trainer.env_steps} env steps, "
        f"{trainer.learner.updates} updates; outputs in {trainer.out}"
    )
    return 0
