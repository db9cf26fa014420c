"""`skyfleet train`: train the hybrid-action MADDPG on a scenario (CSV log, checkpoints, resume).

Outputs in --out DIR: `train.csv` (one row per episode: reward and the four metrics),
`scenario.toml` (resolved), `checkpoints/ep_NNNNNN.pt` (weights, optimisers, RNG states,
scenario, package versions) and `actor.npz` (the latest actor for the numpy runtime).
With `--tensorboard DIR`, each episode's row also goes to TensorBoard event files in DIR
(episode reward, TCR, delay, energy, trust, actor and critic losses, exploration temperature and
noise; `skyfleet.brain.training.BOARD_TAGS`): `tensorboard --logdir DIR` plots them. It needs
the `tensorboard` package (`pip install 'skyfleet[tensorboard]'`); without it, one line says so.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from skyfleet.commands import add_options, progress_bar
from skyfleet.config import load_scenario
from skyfleet.errors import UsageError

VALUE_FLAGS: tuple[tuple[str, str, type, str], ...] = (
    ("--update-every", "update_every", int, "env steps between update rounds"),
    ("--updates-per", "updates_per", int, "gradient steps per update round"),
    ("--warmup", "warmup_steps", int, "exploration steps before updates"),
    ("--critic-warmup", "critic_warmup", int, "updates of the critics alone first"),
    ("--temp-start", "temp_start", float, "Gumbel temperature at start"),
    ("--temp-end", "temp_end", float, "Gumbel temperature after annealing"),
    ("--noise-start", "noise_start", float, "control noise std at start"),
    ("--noise-end", "noise_end", float, "control noise std after annealing"),
    ("--anneal-episodes", "anneal_episodes", int, "episodes of linear annealing"),
    ("--team-reward", "team_reward", float, "critics learn (1-C)*r_i + C*mean_j r_j"),
)
"""(flag, brain field, type, help): `--flag V` stands for `--set brain.field=V`."""

SWITCHES: tuple[tuple[str, tuple[str, ...], str], ...] = (
    (
        "--per-agent",
        ("brain.share_actor=false", "brain.share_critic=false"),
        "N actors and N critics instead of shared ones + id",
    ),
    ("--no-rep-obs", ("brain.rep_obs=false",), "ablation: hide reputations from the actor"),
    ("--discrete-only", ("brain.discrete_only=true",), "ablation: offloading head only"),
    ("--hover", ("brain.hover=true",), "hold velocities at 0; P_tx and f_alloc still learned"),
    ("--twin-critics", ("brain.twin_critics=true",), "clipped double Q (TD3/MATD3)"),
    ("--no-chain", ("trust.enabled=false",), "ablation: train without the chain"),
    ("--no-trust-reward", ("reward.w_r=0.0",), "ablation: w_R = 0"),
)
"""(flag, the `--set` strings it stands for, help)."""


def _dest(flag: str) -> str:
    return flag.lstrip("-").replace("-", "_")


def shorthand_overrides(args: argparse.Namespace) -> list[str]:
    """The `--set` strings the given shorthands stand for (only those given)."""
    out = [
        f"brain.{fld}={getattr(args, fld)!r}"
        for _flag, fld, _kind, _text in VALUE_FLAGS
        if getattr(args, fld) is not None
    ]
    for flag, sets, _text in SWITCHES:
        if getattr(args, _dest(flag)):
            out += sets
    return out


def scheme_overrides(name: str | None) -> list[str]:
    """The `--set` strings that make the recipe train learned scheme `name` (none for None)."""
    from skyfleet.brain.policy import LEARNED

    if name is None:
        return []
    if name not in LEARNED:
        raise UsageError(f"--scheme = {name!r}: expected one of {', '.join(LEARNED)}")
    return list(LEARNED[name].train_sets)


def add_arguments(p: argparse.ArgumentParser) -> None:
    from skyfleet.brain.policy import LEARNED

    add_options(p, "scenario", "set")
    p.add_argument(
        "--scheme",
        metavar="NAME",
        help="train a learned scheme: its changes apply to the scenario's values before --set "
        f"({', '.join(LEARNED)}; docs/schemes.md)",
    )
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
    p.add_argument(
        "--tensorboard",
        metavar="DIR",
        help="also write the training curves as TensorBoard scalars in DIR (the tensorboard "
        "extra; with --resume: default the run's own)",
    )
    g = p.add_argument_group("learning (shorthands for --set; defaults: the scenario's values)")
    for flag, fld, kind, text in VALUE_FLAGS:
        g.add_argument(flag, dest=fld, type=kind, metavar=fld.upper(), help=text)
    for flag, _sets, text in SWITCHES:
        g.add_argument(flag, action="store_true", help=text)
    p.add_argument("--checkpoint-every", type=int, default=50, help="episodes between checkpoints")
    p.add_argument("--threads", type=int, default=1, help="torch threads (this machine: 2 cores)")
    add_options(p, "progress")
    p.add_argument("--quiet", action="store_true", help="no per-episode lines on stderr")


def main(args: argparse.Namespace) -> int:
    import dataclasses

    from skyfleet.brain.training import TrainConfig, Trainer, board_class

    if args.tensorboard:
        board_class()  # the package is there (before any training)
        if Path(args.tensorboard).exists() and not Path(args.tensorboard).is_dir():
            raise UsageError(f"--tensorboard = {args.tensorboard!r}: not a directory")
    if args.resume:
        if args.out and Path(args.out).resolve() != Path(args.resume).resolve():
            raise UsageError("--resume continues in its own directory: drop --out")
        if args.episodes is not None and args.episodes < 1:
            raise UsageError(f"--episodes = {args.episodes}: expected a positive integer")
        if args.overrides or shorthand_overrides(args) or args.scheme:
            raise UsageError(
                "--resume keeps the run's own scenario: drop --set, --scheme and the learning flags"
            )
        trainer = Trainer.resume(args.resume, episodes=args.episodes)
        if args.tensorboard:
            trainer.cfg = dataclasses.replace(trainer.cfg, tensorboard=args.tensorboard)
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
        sets = [*scheme_overrides(args.scheme), *args.overrides, *shorthand_overrides(args)]
        sc = load_scenario(args.scenario, sets)
        cfg = TrainConfig(
            episodes=300 if args.episodes is None else args.episodes,
            episode_slots=args.episode_slots,
            seed=args.seed,
            checkpoint_every=args.checkpoint_every,
            threads=args.threads,
            tensorboard=args.tensorboard,
        )
        trainer = Trainer(sc, cfg, out)
    todo = trainer.cfg.episodes - trainer.episode
    bar = progress_bar(todo, "episodes", enabled=args.progress or sys.stderr.isatty())

    def report(row: dict) -> None:
        bar.update(1)
        if not args.quiet and bar.disable:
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
