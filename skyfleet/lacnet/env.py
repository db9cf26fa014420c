"""The LACNet Dec-POMDP as a PettingZoo `ParallelEnv` with `state()` for centralised critics.

One `step` is one slot of length Δt (docs/architecture.md, "Where each concern lives"); the env
keeps the state that carries over and runs the slot as the named phases of `skyfleet.lacnet.slot`:

1. `decide`: each agent's hybrid action picks one target for its batch — itself or one of K
   neighbour slots — and continuous controls [v_x, v_y, P_tx, f_alloc];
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
from skyfleet.lacnet.outcomes import OutcomeMailbox, TaskOutcomes, no_outcomes, slot_outcomes
from skyfleet.lacnet.slot import DECLINE_NOTICE_S, SlotRecord, control_bounds
from skyfleet.lacnet.world import Hardware, World


class LacnetEnv(ParallelEnv):
    """LACNet offloading game: N aircraft agents with hybrid actions."""

    metadata = {"name": "lacnet_v0", "render_modes": [], "is_parallelizable": True}

    def __init__(
        self,
        scenario: Scenario,
        seed: int | None = None,
        ledger_path: str | None = None,
        keys: str | None = None,
    ) -> None:
        self.scenario = sc = scenario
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
        # Hardware is fixed for the env's life (it bounds the action spaces): f_n^max per aircraft.
        self.hardware = hw = Hardware.draw(sc, self._base_seed)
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
        self.state_dim = n * (len(self.layout.own_names) + len(STATE_BATCH_FEATURES))
        self.state_space = spaces.Box(-OBS_BOUND, OBS_BOUND, (self.state_dim,), np.float32)
        self._episode = 0
        self._rng = np.random.default_rng(np.random.SeedSequence([self._base_seed, 0xE915]))

    # ------------------------------------------------------------------ spaces

    @functools.cache  # noqa: B019 - one space object per agent, env-lifetime
    def observation_space(self, agent: str) -> spaces.Space:
        return self._obs_space

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.Space:
        i = self.possible_agents.index(agent)
        low = self._ctrl_low[i].astype(np.float32)
        high = self._ctrl_high[i].astype(np.float32)
        return spaces.Dict(
            {
                "target": spaces.Discrete(self.k + 1),
                "control": spaces.Box(low, high, dtype=np.float32),
            }
        )

    @property
    def control_low(self) -> np.ndarray:
        """(N, 4) lower bounds of [v_x, v_y, P_tx, f_alloc] (read-only)."""
        return self._ctrl_low

    @property
    def control_high(self) -> np.ndarray:
        """(N, 4) upper bounds of [v_x, v_y, P_tx, f_alloc] (read-only)."""
        return self._ctrl_high

    # ------------------------------------------------------------------ reset

    def reset(self, seed: int | None = None, options: dict | None = None):
        self.reset_arrays(seed)
        return self._obs_dict(), self._info_dict()

    def reset_arrays(self, seed: int | None = None) -> np.ndarray:
        sc = self.scenario
        if seed is None:
            seed = int(self._rng.integers(2**62))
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
        self.last: SlotRecord | None = None
        self._mailbox = OutcomeMailbox()
        self._outcomes = no_outcomes()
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
        return self._outcomes

    @property
    def neighbor_ids(self) -> np.ndarray:
        """(N, K) identity behind each neighbour slot (−1: empty)."""
        return self._nbr

    def _obs_dict(self) -> dict[str, np.ndarray]:
        return {a: self._obs[i] for i, a in enumerate(self.agents)}

    def _info_dict(self) -> dict[str, dict]:
        # the mask takes the form the declared Dict action space's `sample(mask=...)` accepts:
        # one entry per sub-space, an int8 mask for the discrete target, None for the Box
        return {
            a: {"action_mask": {"target": self._mask[i], "control": None}}
            for i, a in enumerate(self.agents)
        }

    def state(self) -> np.ndarray:
        """Global state for centralised critics: per aircraft the own features of `ObsLayout`
        (reputation always, even where the actors do not observe it) and the batch's count and
        cycles, normalised like the observations (`observe.global_state`)."""
        return global_state(self.layout, self.scales, self._table, self.chain.score[: self.n])

    # ------------------------------------------------------------------ step

    def step(self, actions: dict[str, Any]):
        n = self.n
        target = np.zeros(n, dtype=np.int64)
        control = np.column_stack([np.zeros(n), np.zeros(n), self.control_high[:, 2:]])
        for i, a in enumerate(self.possible_agents):
            act = actions.get(a)
            if act is None:
                continue
            target[i] = int(np.asarray(act["target"]).reshape(-1)[0])
            control[i] = np.asarray(act["control"], dtype=np.float64).reshape(4)
        rewards = self.step_arrays(target, control)
        done = self.slot >= self.scenario.sim.slots
        obs, infos = self._obs_dict(), self._info_dict()
        rew = {a: float(rewards[i]) for i, a in enumerate(self.agents)}
        terms = {a: False for a in self.agents}
        truncs = {a: done for a in self.agents}
        if done:
            self.agents = []
        return obs, rew, terms, truncs, infos

    def step_arrays(self, target: np.ndarray, control: np.ndarray) -> np.ndarray:
        """Advance one slot. target: (N,) slot index in 0..K (0 = local); control: (N, 4)
        [v_x m/s, v_y m/s, P_tx W, f_alloc Hz]. Returns rewards (N,)."""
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
        self._mailbox.post(slot_outcomes(slot, t0, r.decision, arr, off, sv, r.settled))
        t_end = t0 + self.dt
        self.last = ph.slot_record(
            slot,
            t_end,
            self.fleet.pos_enu_m,
            self.busy_until,
            chain.score[: self.n],
            arr,
            off,
            sv,
            r.reward,
            r.e_uav_j,
            r.tick,
            self._m.so_far(0),
        )
        self._outcomes = self._mailbox.deliver(t_end)
        self.slot += 1
        self._observe()
        return r.reward.reward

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
    name_or_path: str = "baseline", seed: int | None = None, **overrides: Any
) -> LacnetEnv:
    """Build the env from a shipped scenario name, a TOML path, or a `Scenario`."""
    sc = name_or_path if isinstance(name_or_path, Scenario) else load_scenario(name_or_path)
    if overrides:
        sc = replace(sc, **overrides)
    return LacnetEnv(sc, seed=seed)


__all__ = [
    "DECLINE_NOTICE_S",
    "OBS_BOUND",
    "STATE_BATCH_FEATURES",
    "LacnetEnv",
    "ObsLayout",
    "Scales",
    "SlotRecord",
    "make_env",
]
