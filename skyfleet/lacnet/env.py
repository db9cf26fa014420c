"""The LACNet Dec-POMDP as a PettingZoo `ParallelEnv` with `state()` for centralised critics.

One `step` is one slot of length Δt (docs/architecture.md, "Where each concern lives"); the env
keeps the state that carries over and runs the slot as the named phases of `skyfleet.lacnet.slot`:

1. `decide`: each agent's action picks one target for its batch — itself or one of K
   neighbour slots — and the controls of `skyfleet.lacnet.controls` (under the shipped orbit
   trajectory [speed, radius, P_tx, f_alloc]; under the velocity one [v_x, v_y, P_tx,
   f_alloc]); the form of the action is the env's action mode (`skyfleet.lacnet.actions`:
   hybrid, discrete or continuous);
2. `offload`, `flood`, `serve`, `settle`: offloaded data goes over the A2A link at the chosen
   power; adversarial providers drop, tamper or free-ride and flood fake requests; every CPU
   serves its FIFO queue at the frequency it allocated; failed tasks are recomputed at home;
3. `record`, `forge`: requesters' feedback goes to the reputation table (through the chain model);
4. `fly`: the fleet moves (Ruckig-smoothed, v_max, d_min);
5. `energy`, `reward`, `count`, `chain_tick`: rewards r_i = −(w_D·T_i + w_E·E_i) + w_R·Σ_j R_j a_ij
   and the episode metrics; the chain advances to the slot's end;
6. `draw_links`, `arrive`: channels are re-drawn at the new positions and the next slot's tasks
   sit on the aircraft with the best A2G link; the observations are `observe.observe` of the
   `NeighbourTable` built from the env's arrays (`observe.fleet_table`).

Every task's outcome is posted in its slot and delivered (`outcomes`) in the slot its requester
learns it (`skyfleet.lacnet.outcomes`): the experience a learning scheme may use.

Seeding follows Gymnasium: the constructor's `seed` fixes the hardware (each aircraft's f^max,
the ground devices) unless `hardware_seed` is given, and seeds the stream of episode seeds that
`reset()` without a seed draws from; `reset(seed=s)` fixes the episode (positions, adversaries,
tasks, channels) and reseeds that stream, so copies of one env seeded with different episode
seeds (TorchRL's `SerialEnv.set_seed`) run different episodes on the same aircraft.

`infos[agent]` carries the action mask (in the mode's form) and the slot's fleet-wide metrics
(`STEP_METRICS`: tasks whose outcome was counted, completed, failed, their delay and the fleet's
energy, offloads and offloads to malicious aircraft); summed over an episode they are
`summary()`'s totals.

The hot path works on (N, …) arrays; `step_arrays` is the array API that `step` wraps.
`ObsLayout`, `Scales`, `OBS_BOUND`, `STATE_BATCH_FEATURES` (from `observe`) and `SlotRecord`,
`DECLINE_NOTICE_S` (from `slot`) are re-exported here.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from skyfleet.comms import channel
from skyfleet.config import Scenario, load_scenario, replace
from skyfleet.flight.guidance import orbit_radius_limit
from skyfleet.flight.kinematics import KinematicFleet
from skyfleet.lacnet import slot as ph
from skyfleet.lacnet.actions import action_mode
from skyfleet.lacnet.adversaries import BYZANTINE
from skyfleet.lacnet.chain import ChainModel, make_chain
from skyfleet.lacnet.draws import SlotDraws
from skyfleet.lacnet.metrics import BatchMetrics, EpisodeMetrics
from skyfleet.lacnet.observe import (
    OBS_BOUND,
    STATE_BATCH_FEATURES,
    NeighbourTable,
    ObsLayout,
    Scales,
    global_state,
)
from skyfleet.lacnet.outcomes import (
    OutcomeMailbox,
    TaskOutcomes,
    no_outcomes,
    slot_outcome_rows,
    unpacked,
)
from skyfleet.lacnet.slot import DECLINE_NOTICE_S, SlotRecord, control_bounds
from skyfleet.lacnet.world import Hardware, World

STEP_METRICS = (
    "tasks",
    "completed",
    "failed",
    "delay_sum_s",
    "energy_j",
    "offloaded",
    "malicious_offloads",
)
"""The per-slot metrics in every agent's `infos` (fleet-wide, the slot just run): tasks whose
outcome was counted in it, of those completed in time and correct, failed (the rest), the sum of
their delays (s, as `delay_s` counts them), the fleet's energy in the slot (J, propulsion,
transmission, computation, chain), offloads made, and offloads to malicious aircraft."""

_STEP_SOURCES = {
    "tasks": "tasks",
    "completed": "ok",
    "delay_sum_s": "delay_sum",
    "energy_j": "system_energy_sum",
    "offloaded": "offloaded",
    "malicious_offloads": "to_malicious",
}
"""`STEP_METRICS` read as the slot's change of a `BatchMetrics` accumulator (failed: the rest)."""


class LacnetEnv(ParallelEnv):
    """LACNet offloading game: N aircraft agents, actions in one of `actions.ACTION_MODES`.

    `actions`: "hybrid" (target and physical control), "discrete" (target only, station held)
    or "continuous" (one Box(−1, 1)), see `skyfleet.lacnet.actions`. `team_reward` C ∈ [0, 1]:
    each agent's reward is (1 − C)·r_i + C·mean_j r_j. `hardware_seed`: the hardware's seed
    (default: `seed`). `state_neighbours`: `state()` also carries every agent's K neighbour
    slots as it observes them."""

    metadata = {"name": "lacnet_v0", "render_modes": [], "is_parallelizable": True}

    def __init__(
        self,
        scenario: Scenario,
        seed: int | None = None,
        ledger_path: str | None = None,
        keys: str | None = None,
        actions: str = "hybrid",
        team_reward: float = 0.0,
        hardware_seed: int | None = None,
        state_neighbours: bool = False,
    ) -> None:
        if not 0.0 <= float(team_reward) <= 1.0:
            raise ValueError(f"team_reward = {team_reward}: expected a number in [0, 1]")
        self.scenario = sc = scenario
        self.actions = action_mode(actions)
        self.team_reward = float(team_reward)
        self.state_neighbours = bool(state_neighbours)
        self.ledger_path = ledger_path
        self.keys = keys
        """Key store directory for the pbft engine's consortium (None: fresh CSPRNG keys); the
        chain's ledger is the SQLite file `ledger_path` (pbft engine; None keeps it in memory)."""
        self.n = n = sc.n_uav
        self.k = sc.comms.neighbor_slots
        self.dt = sc.sim.slot_s
        self.possible_agents = [f"uav_{i}" for i in range(n)]
        self.agents: list[str] = []
        self.layout = ObsLayout(self.k)
        self._base_seed = sc.seed if seed is None else int(seed)
        self.hardware_seed = self._base_seed if hardware_seed is None else int(hardware_seed)
        # Hardware is fixed for the env's life (it bounds the action spaces): f_n^max per aircraft.
        self.hardware = hw = Hardware.draw(sc, self.hardware_seed)
        self.cpu_max_hz = hw.cpu_max_hz
        self.cpu_min_hz = sc.tasks.f_alloc_min_fraction * self.cpu_max_hz
        self._capacity = np.array([float(self.cpu_max_hz.sum() * self.dt)])
        self.dev_pos = hw.dev_pos_enu_m
        self.dev_rate = hw.dev_rate
        self.a2g = channel.A2GChannel(sc.comms)
        self.a2a = channel.A2AChannel(sc.comms)
        self.noise_w = channel.noise_power_w(sc.comms.noise_dbm_per_hz, sc.comms.bandwidth_hz)
        self.scales = Scales.for_scenario(sc)
        self._ctrl_low, self._ctrl_high = control_bounds(sc, self.cpu_min_hz, self.cpu_max_hz)
        self._obs_space = spaces.Box(-OBS_BOUND, OBS_BOUND, (self.layout.dim,), np.float32)
        per_agent = len(self.layout.own_names) + len(STATE_BATCH_FEATURES)
        if self.state_neighbours:
            per_agent += self.layout.dim - self.layout.nbr_start
        self.state_dim = n * per_agent
        self.state_space = spaces.Box(-OBS_BOUND, OBS_BOUND, (self.state_dim,), np.float32)
        self._episode = 0
        self._rng = self._episode_stream(self._base_seed)

    @staticmethod
    def _episode_stream(seed: int) -> np.random.Generator:
        """The stream of episode seeds that `reset()` without a seed draws from."""
        return np.random.default_rng(np.random.SeedSequence([int(seed), 0xE915]))

    # ------------------------------------------------------------------ spaces

    @functools.cache  # noqa: B019 - one space object per agent, env-lifetime
    def observation_space(self, agent: str) -> spaces.Space:
        return self._obs_space

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.Space:
        """The agent's space in the env's action mode (`skyfleet.lacnet.actions`)."""
        return self.actions.space(self, self.possible_agents.index(agent))

    @property
    def control_low(self) -> np.ndarray:
        """(N, 4) lower bounds of the physical control (read-only): [−v_max, −v_max, P_min,
        f_min] under the velocity trajectory, [−v_max, 0, P_min, f_min] under orbits (speed,
        radius); the components are those of `skyfleet.lacnet.controls`."""
        return self._ctrl_low

    @property
    def control_high(self) -> np.ndarray:
        """(N, 4) upper bounds of the physical control (read-only): [v_max, v_max, P_max,
        f^max] under the velocity trajectory, [v_max, orbit_radius_max_m, P_max, f^max] under
        orbits; the components are those of `skyfleet.lacnet.controls`."""
        return self._ctrl_high

    # ------------------------------------------------------------------ reset

    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start an episode: `seed` fixes it (and reseeds the stream of later unseeded
        resets); None takes the next seed of that stream."""
        self.reset_arrays(seed)
        return self._obs_dict(), self._info_dict(None)

    def reset_arrays(self, seed: int | None = None) -> np.ndarray:
        sc = self.scenario
        if seed is None:
            seed = int(self._rng.integers(2**62))
        else:
            self._rng = self._episode_stream(int(seed))
        self.episode_seed = int(seed)
        world = World.episode(sc, int(seed), self.hardware)
        self._draws = SlotDraws.exact([world.streams])
        self.adv = world.adversaries
        self._roles = ph.roles([self.adv])
        n_id = self.adv.n_identities
        self.chain: ChainModel = make_chain(
            sc, n_id, int(seed), self.adv.role == BYZANTINE, self.ledger_path, self.keys
        )
        self._task_seq = 0
        self._frame = ph.Frame(self.a2a, self.adv.identity_owner[None], self.n, self.k)
        self.fleet = KinematicFleet(sc.flight, self.n, self.dt)
        self.fleet.reset(world.pos_enu_m)
        self.station_xy = world.pos_enu_m[:, :2].copy()
        """(N, 2) each aircraft's station: where it was launched (the centre of its orbits)."""
        self.orbit_limit_m = orbit_radius_limit(self.station_xy, sc.flight.d_min_m)
        """(N,) the largest orbit radius each aircraft flies (`flight.guidance`)."""
        self._assoc = ph.Association(world.pos_enu_m[None], sc.tasks.n_devices)
        self.slot = 0
        self.busy_until = np.zeros(self.n)
        self.f_alloc = self.cpu_max_hz.copy()
        self._m = BatchMetrics(1, self.n, sc.sim.slots, sc.tasks.reliability)
        self._last: SlotRecord | None = None
        self._last_parts: tuple | None = None
        self._mailbox = OutcomeMailbox()
        self._outcomes: TaskOutcomes | None = no_outcomes()
        self._outcome_rows = np.zeros((len(TaskOutcomes._fields), 0))
        self.agents = list(self.possible_agents)
        self._observe()
        return self._obs

    @property
    def metrics(self) -> EpisodeMetrics:
        """The episode's metrics so far (a copy)."""
        return self._m.episode(0)

    # ------------------------------------------------------------------ observation

    def _observe(self) -> None:
        """Draw this slot's channels and tasks at the current positions; build observations."""
        sc, fleet, chain = self.scenario, self.fleet, self.chain
        v = ph.look(
            self._frame, sc, self.a2a, self.a2g, self._assoc, self.layout, self.scales,
            fleet.pos_enu_m[None], fleet.vel_enu_mps, self.dev_pos[None], self.dev_rate[None],
            self.cpu_max_hz, np.maximum(self.busy_until - self.slot * self.dt, 0.0),
            self.f_alloc, chain.scores if chain.enabled else None, chain.admits_sybils,
            self.noise_w, self._draws,
        )  # fmt: skip
        self._view = v
        self._links, self._arrivals, self._table = v.links, v.arrivals, v.table
        self._nbr, self._obs, self._mask = v.nbr[0], v.obs, v.mask

    @property
    def a2a_sample(self) -> channel.A2ASample:
        """This slot's A2A channel as (N, N) matrices."""
        return self._links.sample(0, self._frame.pair)

    @property
    def arrivals(self) -> ph.Arrivals:
        """This slot's tasks (T,), each on the aircraft it sits on."""
        return self._arrivals

    @property
    def neighbour_table(self) -> NeighbourTable:
        """The current slot's `NeighbourTable` (R = N rows) the observations are made of."""
        return self._table

    @property
    def action_mask(self) -> np.ndarray:
        """(N, K+1) int8: 1 where the discrete target is available (slot 0 = compute locally)."""
        return self._mask

    @property
    def observations(self) -> np.ndarray:
        """(N, obs_dim) float32 observations of the current slot."""
        return self._obs

    @property
    def outcomes(self) -> TaskOutcomes:
        """The tasks whose requesters learned their outcome during the last slot (none after a
        reset): what a scheme may learn from its agents' own experience
        (`skyfleet.lacnet.outcomes`)."""
        if self._outcomes is None:  # read from the mailbox's rows when first asked for
            self._outcomes = unpacked(self._outcome_rows)
        return self._outcomes

    @property
    def last(self) -> SlotRecord | None:
        """What happened in the last slot (None after a reset): `slot.slot_record` of what
        the step kept, built when first read."""
        if self._last_parts is not None:
            self._last, self._last_parts = ph.slot_record(*self._last_parts), None
        return self._last

    @property
    def neighbor_ids(self) -> np.ndarray:
        """(N, K) identity behind each neighbour slot (−1: empty)."""
        return self._nbr

    def _obs_dict(self) -> dict[str, np.ndarray]:
        return {a: self._obs[i] for i, a in enumerate(self.agents)}

    def _info_dict(self, step: dict[str, float] | None) -> dict[str, dict]:
        """Each agent's mask in the action mode's form and the slot's `STEP_METRICS` (zeros
        after a reset, so that the keys never change)."""
        metrics = step if step is not None else dict.fromkeys(STEP_METRICS, 0.0)
        key, mode = self.actions.mask_key, self.actions
        return {a: {key: mode.mask(self._mask[i]), **metrics} for i, a in enumerate(self.agents)}

    def _step_metrics(self, before: dict[str, float]) -> dict[str, float]:
        """`STEP_METRICS` of the slot just run, from the accumulators `before` it."""
        acc = self._m.acc
        out = {k: float(acc[src][0]) - before[src] for k, src in _STEP_SOURCES.items()}
        out["failed"] = out["tasks"] - out["completed"]
        return {k: out[k] for k in STEP_METRICS}

    def state(self) -> np.ndarray:
        """Global state for centralised critics, (state_dim,) float32, normalised like the
        observations: per aircraft the own features of `ObsLayout` (reputation always, even
        where the actors do not observe it) and the batch's count and cycles
        (`observe.global_state`); with `state_neighbours`, then every aircraft's K neighbour
        slots as its observation holds them (`ObsLayout.nbr_names` per slot)."""
        st = global_state(self.layout, self.scales, self._table, self.chain.score[: self.n])
        if not self.state_neighbours:
            return st
        own = st.reshape(self.n, -1)
        return np.concatenate([own, self._obs[:, self.layout.nbr_start :]], axis=1).ravel()

    # ------------------------------------------------------------------ step

    def step(self, actions: dict[str, Any]):
        """One slot from each agent's action in the env's mode; an agent missing from
        `actions` computes locally and holds station."""
        target, control = self.actions.decode(self, actions)
        before = {src: float(self._m.acc[src][0]) for src in _STEP_SOURCES.values()}
        rewards = self.step_arrays(target, control)
        done = self.slot >= self.scenario.sim.slots
        obs, infos = self._obs_dict(), self._info_dict(self._step_metrics(before))
        rew = {a: float(rewards[i]) for i, a in enumerate(self.agents)}
        terms = {a: False for a in self.agents}
        truncs = {a: done for a in self.agents}
        if done:
            self.agents = []
        return obs, rew, terms, truncs, infos

    def step_arrays(self, target: np.ndarray, control: np.ndarray) -> np.ndarray:
        """Advance one slot. target: (N,) slot index in 0..K (0 = local); control: (N, 4)
        physical (`skyfleet.lacnet.controls`: [v_x m/s, v_y m/s, P_tx W, f_alloc Hz], under
        orbits [speed m/s, radius m, P_tx W, f_alloc Hz]), whatever the action mode. Returns
        rewards (N,), with the env's `team_reward` mixing applied."""
        sc, slot, chain = self.scenario, self.slot, self.chain
        t0 = slot * self.dt
        r = ph.step(
            self._frame, sc, self._roles, chain, self.fleet, self._m, self._draws, self._view,
            self._ctrl_low, self._ctrl_high, self.busy_until[None], self.cpu_max_hz,
            self.station_xy, self.orbit_limit_m, self._capacity, self.noise_w, slot,
            self._task_seq, target, control,
        )  # fmt: skip
        self._task_seq = r.task_seq
        self.f_alloc = r.decision.f_alloc_hz
        self.busy_until = r.served.busy_until_s[0]
        arr, off, sv = self._arrivals, r.offload, r.served
        self._mailbox.post_rows(slot_outcome_rows(slot, t0, r.decision, arr, off, sv, r.settled))
        t_end = t0 + self.dt
        # what the slot's record reads, held (positions and reputations as now) until asked for
        self._last_parts = (
            slot, t_end, self.fleet.pos_enu_m.copy(), self.busy_until, chain.score[: self.n].copy(),
            arr, off, sv, r.reward, r.e_uav_j, r.tick, self._m.so_far(0),
        )  # fmt: skip
        self._outcome_rows, self._outcomes = self._mailbox.deliver_rows(t_end), None
        self.slot += 1
        self._observe()
        rew = r.reward.reward
        c = self.team_reward
        return rew if c == 0.0 else (1.0 - c) * rew + c * rew.mean()

    # ------------------------------------------------------------------ summary

    def summary(self) -> dict[str, Any]:
        """Episode metrics so far (keys as in `skyfleet run --json`)."""
        out = self._m.episode(0).summary(self.dt)
        rep = self.chain.score
        out["nodes"] = [
            {
                "id": i,
                "malicious": bool(self.adv.malicious[i]),
                "role": ["honest", "byzantine", "selfish"][int(self.adv.role[i])],
                "reputation": round(float(rep[i]), 6),
            }
            for i in range(self.n)
        ]
        out["chain"] = self.chain.enabled
        out.update(self.chain.stats())
        return out


def make_env(
    name_or_path: str | Scenario = "baseline",
    seed: int | None = None,
    actions: str = "hybrid",
    team_reward: float = 0.0,
    hardware_seed: int | None = None,
    state_neighbours: bool = False,
    **overrides: Any,
) -> LacnetEnv:
    """Build the env from a shipped scenario name, a TOML path, or a `Scenario`; the options
    are `LacnetEnv`'s, the other keywords scenario overrides."""
    sc = name_or_path if isinstance(name_or_path, Scenario) else load_scenario(name_or_path)
    if overrides:
        sc = replace(sc, **overrides)
    return LacnetEnv(
        sc,
        seed=seed,
        actions=actions,
        team_reward=team_reward,
        hardware_seed=hardware_seed,
        state_neighbours=state_neighbours,
    )


__all__ = [
    "DECLINE_NOTICE_S",
    "OBS_BOUND",
    "STATE_BATCH_FEATURES",
    "LacnetEnv",
    "ObsLayout",
    "Scales",
    "STEP_METRICS",
    "SlotRecord",
    "make_env",
]
