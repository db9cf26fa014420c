"""The training loop of Algorithm 1 around `HybridMADDPG`: act with exploration, step the env's
array API, store joint transitions, update every `update_every` env steps; log one CSV row per
episode (and, with `TrainConfig.tensorboard`, the same row as TensorBoard scalars); checkpoint
every `checkpoint_every` episodes (weights, optimisers, RNG states, resolved scenario, package
versions); resume from an output directory.

Everything that shapes learning — network sizes, γ, τ, learning rates, batch and replay size,
and the loop's knobs (schedules, update frequency, sharing, ablations, stabilisers) — comes
from the scenario's `[brain]` section; `TrainConfig` says only how long and where.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import platform
import sys
import time
import tomllib
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from skyfleet.brain.export import ControlDecoding, decode_controls, save_actor
from skyfleet.brain.hybrid_maddpg import HybridMADDPG, LearnerSpec
from skyfleet.brain.policy import actor_arrays, resolve_checkpoint
from skyfleet.brain.replay import Replay, ReplaySpec
from skyfleet.config import (
    BrainConfig,
    Scenario,
    replace,
    scenario_from_dict,
    scenario_to_toml,
)
from skyfleet.errors import UsageError

BOARD_TAGS: dict[str, str] = {
    "reward": "episode/reward",
    "tcr": "metrics/tcr",
    "delay_s": "metrics/delay_s",
    "energy_task_j": "metrics/energy_task_j",
    "trust": "metrics/trust",
    "malicious_share": "metrics/malicious_share",
    "offload_share": "metrics/offload_share",
    "actor_loss": "loss/actor",
    "critic_loss": "loss/critic",
    "temperature": "exploration/temperature",
    "noise_std": "exploration/noise_std",
    "updates": "progress/updates",
    "wall_s": "progress/wall_s",
}
"""CSV column → TensorBoard tag of the scalars written per episode (step: the episode number);
an undefined value (a loss before the first update, trust with nothing offloaded) is left out."""

CSV_FIELDS = (
    "episode",
    "env_steps",
    "updates",
    "reward",
    "tcr",
    "delay_s",
    "energy_task_j",
    "trust",
    "malicious_share",
    "offload_share",
    "temperature",
    "noise_std",
    "critic_loss",
    "actor_loss",
    "wall_s",
)


@dataclass(frozen=True)
class TrainConfig:
    """How long and where to train. Everything that shapes the learning — the paper's
    hyper-parameters and the loop's knobs — is the scenario's `[brain]` section."""

    episodes: int = 300
    episode_slots: int | None = None
    """Slots per training episode (None: the scenario's `sim.slots`)."""
    seed: int = 0
    checkpoint_every: int = 50
    """Episodes between checkpoints (the last episode always checkpoints)."""
    keep_checkpoints: int = 3
    threads: int = 1
    """torch intra-op threads."""
    tensorboard: str | None = None
    """Also write each episode's row as TensorBoard scalars (`BOARD_TAGS`) to this directory
    (needs the `tensorboard` package: the `tensorboard` extra)."""
    reference_update: bool = False
    """Run the learner's reference path (`LearnerSpec.factored` and `fused_adam` off): the
    same update as the default path to float rounding, and the path that reproduces the
    training logs recorded before those two (`docs/brain.md`, "Training speed")."""

    def __post_init__(self) -> None:
        for name in ("episodes", "checkpoint_every", "keep_checkpoints", "threads"):
            if getattr(self, name) < 1:
                raise UsageError(f"{name} = {getattr(self, name)}: expected a positive integer")
        if self.episode_slots is not None and self.episode_slots < 1:
            raise UsageError(f"episode_slots = {self.episode_slots}: expected a positive integer")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        """From a checkpoint's `train_config` (keys of older layouts are ignored)."""
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


def schedule(brain: BrainConfig, episode: int) -> tuple[float, float]:
    """(Gumbel temperature, control noise std) for an episode: linear from start to end over
    `anneal_episodes`, then held."""
    f = min(1.0, episode / brain.anneal_episodes)
    return (
        brain.temp_start + f * (brain.temp_end - brain.temp_start),
        brain.noise_start + f * (brain.noise_end - brain.noise_start),
    )


def slot_features(env) -> tuple[tuple[int, ...], ...]:
    """(K+1, 8) observation indices of each target slot's features for the critic: row 0 the
    agent itself (mask, −, −, −, backlog, cpu_max, reputation, f_alloc), row k neighbour slot k
    (mask, dx, dy, rate, backlog, cpu_max, reputation, f_alloc); −1 = absent (0)."""
    lay = env.layout
    own = (
        -1,
        -1,
        -1,
        -1,
        lay.own_index("backlog"),
        lay.own_index("cpu_max"),
        lay.own_index("reputation"),
        lay.own_index("f_alloc"),
    )
    rows = [own]
    for k in range(env.k):
        rows.append(tuple(int(lay.nbr_index(name)[k]) for name in lay.nbr_names))
    return tuple(rows)


def reputation_features(env) -> tuple[int, ...]:
    """Observation indices of the reputation features (own + every neighbour slot)."""
    lay = env.layout
    return (lay.own_index("reputation"), *map(int, lay.nbr_index("reputation")))


def versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version(), "torch": torch.__version__, "numpy": np.__version__}
    for pkg in ("skyfleet", "pettingzoo"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = "unknown"
    return out


class Trainer:
    """One training run on one scenario; `run()` trains to `cfg.episodes`."""

    def __init__(self, scenario: Scenario, cfg: TrainConfig, out_dir: str | Path | None) -> None:
        from skyfleet.lacnet.env import LacnetEnv

        torch.set_num_threads(cfg.threads)
        if cfg.episode_slots is not None:
            scenario = replace(scenario, **{"sim.slots": cfg.episode_slots})
        self.scenario, self.cfg = scenario, cfg
        self.out = None if out_dir is None else Path(out_dir)
        self.env = env = LacnetEnv(scenario, seed=cfg.seed)
        e = scenario.brain.num_envs
        self.vec = None if e == 1 else self._batched_env(e)
        """E > 1: the batched env of `brain.num_envs` episodes (on `env`'s hardware)."""
        self.decoding = ControlDecoding.from_env(env)
        b = scenario.brain
        self.spec = LearnerSpec.from_brain(
            b,
            n_agents=env.n,
            obs_dim=env.layout.dim,
            state_dim=env.state_dim,
            n_targets=env.k + 1,
            zero_features=() if b.rep_obs else reputation_features(env),
            slot_index=slot_features(env) if (b.slot_critic or b.slot_actor) else None,
            factored=not cfg.reference_update,
            fused_adam=not cfg.reference_update,
        )
        self.learner = HybridMADDPG(self.spec, seed=cfg.seed)
        cap = min(b.replay_size, cfg.episodes * scenario.sim.slots)
        self.replay = Replay(ReplaySpec(cap, env.n, env.layout.dim, env.state_dim, env.k + 1))
        ss = np.random.SeedSequence([cfg.seed, 0xB12A])
        self.rng_explore, self.rng_sample = (np.random.default_rng(s) for s in ss.spawn(2))
        self.episode = 0
        self.env_steps = 0
        self.rows: list[dict[str, Any]] = []

    # ------------------------------------------------------------------ loop

    def episode_seed(self, episode: int) -> int:
        return int(np.random.SeedSequence([self.cfg.seed, episode]).generate_state(1)[0])

    def run_episode(self) -> dict[str, Any]:
        """One episode on the single env (`brain.num_envs` = 1)."""
        env, replay = self.env, self.replay
        bc = self.scenario.brain
        t0 = time.perf_counter()
        temperature, noise = schedule(bc, self.episode)
        obs = env.reset_arrays(self.episode_seed(self.episode)).copy()
        state, mask = env.state(), env.action_mask.copy()
        total, losses = 0.0, []
        for _ in range(self.scenario.sim.slots):
            target, u = self.learner.act(obs, mask, temperature, noise, self.rng_explore)
            reward = env.step_arrays(target, decode_controls(u, obs, self.decoding))
            nobs, nstate, nmask = env.observations.copy(), env.state(), env.action_mask.copy()
            # the episode ends on a time limit, not a terminal state: bootstrap through it
            r_train = (1.0 - bc.team_reward) * reward + bc.team_reward * reward.mean()
            replay.add(obs, state, mask, target, u, r_train, nobs, nstate, nmask, done=False)
            obs, state, mask = nobs, nstate, nmask
            total += float(reward.mean())
            self._learn(1, temperature, losses)
        self.episode += 1
        row = self._row(self.episode, env.summary(), total, temperature, noise, losses)
        row["wall_s"] = time.perf_counter() - t0
        self.rows.append(row)
        return row

    def run_round(self) -> list[dict[str, Any]]:
        """`brain.num_envs` episodes side by side on the batched env (at the end of the run,
        the episodes left): the episode seeds of the next E episode numbers, one actor call a
        slot for all of them, their transitions added env by env, an update round every
        `update_every` transitions; each episode's row as `run_episode`'s, the round's wall
        time shared equally and its temperature and noise those of its first episode."""
        vec, replay, bc = self.vec, self.replay, self.scenario.brain
        assert vec is not None
        t0 = time.perf_counter()
        first = self.episode
        e = min(vec.num_envs, self.cfg.episodes - first)
        if e < vec.num_envs:
            vec = self._batched_env(e)
        temperature, noise = schedule(bc, first)
        obs = vec.reset_arrays([self.episode_seed(first + i) for i in range(e)]).copy()
        state, mask = vec.state(), vec.action_mask.copy()
        total, losses = np.zeros(e), []
        for _ in range(self.scenario.sim.slots):
            target, u = self.learner.act(obs, mask, temperature, noise, self.rng_explore)
            reward = vec.step_arrays(target, decode_controls(u, obs, self.decoding))
            nobs, nstate, nmask = vec.observations.copy(), vec.state(), vec.action_mask.copy()
            mean = reward.mean(axis=1)
            r_train = (1.0 - bc.team_reward) * reward + bc.team_reward * mean[:, None]
            for i in range(e):
                replay.add(
                    obs[i], state[i], mask[i], target[i], u[i], r_train[i],
                    nobs[i], nstate[i], nmask[i], done=False,
                )  # fmt: skip
            obs, state, mask = nobs, nstate, nmask
            total += mean
            self._learn(e, temperature, losses)
        wall = (time.perf_counter() - t0) / e
        rows = []
        for i in range(e):
            m = vec.summary(i)
            row = self._row(first + i + 1, m, float(total[i]), temperature, noise, losses)
            row["wall_s"] = wall
            rows.append(row)
        self.episode = first + e
        self.rows.extend(rows)
        return rows

    def _batched_env(self, e: int):
        """`e` episodes side by side, all on the single env's hardware (seed `cfg.seed`)."""
        from skyfleet.lacnet.vec import VecLacnetEnv, supports

        sc = self.scenario
        if not supports(sc):
            raise UsageError(
                f"brain.num_envs = {sc.brain.num_envs}: the batched env runs the closed-form "
                f'chain or none (trust.engine = "{sc.trust.engine}"; set trust.engine = '
                '"closed_form" or brain.num_envs = 1)'
            )
        return VecLacnetEnv(sc, e, seed=self.cfg.seed, hardware_seed=self.cfg.seed)

    def _learn(self, transitions: int, temperature: float, losses: list) -> None:
        """`transitions` more in the replay: the update rounds due, each of `updates_per`
        gradient steps — one at every `update_every`-th transition at which the replay held
        the warm-up (and a batch), as the single env's loop has them one transition at a
        time (their updates come after the last of the `transitions`)."""
        bc, learner, replay = self.scenario.brain, self.learner, self.replay
        ue, after = bc.update_every, self.env_steps + transitions
        # the first transition count c at which the replay held the warm-up
        first = max(self.env_steps + 1, after - replay.size + max(bc.warmup_steps, bc.batch_size))
        self.env_steps = after
        for _ in range(max(0, after // ue - (first - 1) // ue)):
            if learner.updates == 0:
                learner.init_value(replay.reward_mean())
            for _ in range(bc.updates_per):
                train_actor = learner.updates >= bc.critic_warmup
                b = replay.sample(bc.batch_size, self.rng_sample)
                losses.append(learner.update(b, temperature, train_actor))

    def _row(self, episode, m, total, temperature, noise, losses) -> dict[str, Any]:
        learner = self.learner
        return {
            "episode": episode,
            "env_steps": self.env_steps,
            "updates": learner.updates,
            "reward": total,
            "tcr": m["tcr"],
            "delay_s": m["delay_s"],
            "energy_task_j": m["energy_task_j"],
            "trust": m["trust"] if m["trust"] is not None else float("nan"),
            "malicious_share": m["malicious_share"],
            "offload_share": m["offload_share"],
            "temperature": temperature,
            "noise_std": noise,
            "critic_loss": float(np.mean([x["critic_loss"] for x in losses]))
            if losses
            else float("nan"),
            "actor_loss": float(np.mean([x["actor_loss"] for x in losses]))
            if losses
            else float("nan"),
        }

    def run(self, progress=None) -> list[dict[str, Any]]:
        """Train until `cfg.episodes` episodes are done; checkpoint and log as configured."""
        if self.out is not None:
            self.out.mkdir(parents=True, exist_ok=True)
            (self.out / "scenario.toml").write_text(scenario_to_toml(self.scenario))
        every = self.cfg.checkpoint_every
        board = None if self.cfg.tensorboard is None else board_writer(self.cfg.tensorboard)
        try:
            while self.episode < self.cfg.episodes:
                before = self.episode
                rows = [self.run_episode()] if self.vec is None else self.run_round()
                if board is not None:
                    for row in rows:
                        write_board(board, row)
                    board.flush()
                if self.out is not None:
                    for row in rows:
                        self._log(row)
                    last = self.episode == self.cfg.episodes
                    if last or self.episode // every > before // every:
                        self.save_checkpoint()
                if progress is not None:
                    for row in rows:
                        progress(row)
        finally:
            if board is not None:
                board.close()
        return self.rows

    # ------------------------------------------------------------------ outputs

    def _log(self, row: dict[str, Any]) -> None:
        path = self.out / "train.csv"
        new = not path.exists()
        with open(path, "a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=CSV_FIELDS)
            if new:
                w.writeheader()
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})

    def checkpoint(self) -> dict[str, Any]:
        return {
            "kind": "skyfleet-train-checkpoint/1",
            "learner": self.learner.state_dict(),
            "train_config": asdict(self.cfg),
            "scenario_toml": scenario_to_toml(self.scenario),
            "scenario_name": self.scenario.name,
            "uses_chain": bool(self.scenario.trust.enabled),
            "decoding": asdict(self.decoding),
            "episode": self.episode,
            "env_steps": self.env_steps,
            "rng_explore": self.rng_explore.bit_generator.state,
            "rng_sample": self.rng_sample.bit_generator.state,
            "versions": versions(),
            "argv": sys.argv,
        }

    def save_checkpoint(self) -> Path:
        d = self.out / "checkpoints"
        d.mkdir(parents=True, exist_ok=True)
        path = d / f"ep_{self.episode:06d}.pt"
        tmp = path.with_suffix(".tmp")
        ckpt = self.checkpoint()
        torch.save(ckpt, tmp)
        tmp.replace(path)
        arrays, meta = actor_arrays(ckpt)
        save_actor(self.out / "actor.npz", arrays, meta)
        for old in sorted(d.glob("ep_*.pt"))[: -self.cfg.keep_checkpoints]:
            old.unlink()
        return path

    @classmethod
    def resume(cls, out_dir: str | Path, episodes: int | None = None) -> Trainer:
        """Continue a run from its latest checkpoint (optionally to more episodes). The replay
        buffer is not checkpointed: it refills from the resumed policy (warm-up included)."""
        path = resolve_checkpoint(out_dir)
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
        cfg_d = dict(ckpt["train_config"])
        if episodes is not None:
            cfg_d["episodes"] = episodes
        cfg = TrainConfig.from_dict(cfg_d)
        sc = scenario_from_dict(tomllib.loads(ckpt["scenario_toml"]), f"{path} (scenario)")
        tr = cls(sc, dataclasses.replace(cfg, episode_slots=None), out_dir)
        tr.cfg = cfg
        tr.learner.load_state_dict(ckpt["learner"])
        tr.episode, tr.env_steps = int(ckpt["episode"]), int(ckpt["env_steps"])
        tr.rng_explore.bit_generator.state = ckpt["rng_explore"]
        tr.rng_sample.bit_generator.state = ckpt["rng_sample"]
        return tr


def board_class():
    """torch's TensorBoard event writer class, or one clear line if the package is absent."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        raise UsageError(
            "--tensorboard needs the tensorboard package: pip install 'skyfleet[tensorboard]' "
            "(or pip install tensorboard)"
        ) from None
    return SummaryWriter


def board_writer(log_dir: str | Path):
    """A TensorBoard event writer for `log_dir` (see `board_class`)."""
    return board_class()(log_dir=str(log_dir))


def write_board(writer, row: dict[str, Any]) -> None:
    """One episode's row as scalars at step = its episode number."""
    for key, tag in BOARD_TAGS.items():
        v = row.get(key)
        if v is not None and np.isfinite(v):
            writer.add_scalar(tag, float(v), global_step=int(row["episode"]))


def summary_line(row: dict[str, Any]) -> str:
    return json.dumps({k: row[k] for k in ("episode", "reward", "tcr", "malicious_share")})


__all__ = [
    "BOARD_TAGS",
    "CSV_FIELDS",
    "TrainConfig",
    "Trainer",
    "reputation_features",
    "schedule",
    "versions",
]
