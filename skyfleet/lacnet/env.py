"""The LACNet Dec-POMDP as a PettingZoo `ParallelEnv` with `state()` for centralised critics.

One `step` is one slot of length Δt (docs/architecture.md, "Where each concern lives"):

1. the tasks released at the start of the slot sit on the aircraft with the best A2G link
   (uploaded from their device at the instantaneous A2G rate);
2. each agent's hybrid action picks one target for its batch — itself or one of K neighbour
   slots — and continuous controls [v_x, v_y, P_tx, f_alloc];
3. offloaded data goes over the A2A link at the chosen power; every CPU serves its FIFO queue at
   the frequency it allocated; adversarial providers drop, tamper or free-ride;
4. the fleet moves (Ruckig-smoothed, v_max, d_min); channels are re-drawn at the new positions;
5. requesters' feedback reaches the reputation table (through the chain model);
6. rewards r_i = −(w_D·T_i + w_E·E_i) + w_R·Σ_j R_j a_ij and the episode metrics are updated.

The hot path works on (N, …) arrays; `step_arrays` is the array API that `step` wraps.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from skyfleet.comms import channel
from skyfleet.config import Scenario, load_scenario, replace
from skyfleet.flight.kinematics import KinematicFleet
from skyfleet.flight.propulsion import propulsion_power_w
from skyfleet.lacnet.adversaries import BYZANTINE, HONEST, Adversaries
from skyfleet.lacnet.chain import ChainModel, Offloads, Outcomes, make_chain
from skyfleet.lacnet.layout import device_positions, initial_uav_positions
from skyfleet.lacnet.metrics import EpisodeMetrics
from skyfleet.lacnet.offloading import computation_energy_j, schedule_fifo, transmission_energy_j
from skyfleet.lacnet.tasks import TaskGenerators, device_rates, draw_tasks

OBS_BOUND = 1.0e3
DECLINE_NOTICE_S = 1.0e-3
"""Time for a provider's decline to reach the requester, s."""


@dataclass(frozen=True)
class ObsLayout:
    """Where each feature sits in an agent's observation vector, and its scale.

    Every feature is divided by its scale, so `value_phys = obs[slice] * scale`.
    """

    k: int
    own_names: tuple[str, ...] = (
        "x",
        "y",
        "altitude",
        "vx",
        "vy",
        "cpu_max",
        "backlog",
        "f_alloc",
        "reputation",
    )
    batch_names: tuple[str, ...] = ("count", "bits", "cycles", "min_deadline", "upload")
    nbr_names: tuple[str, ...] = (
        "mask",
        "dx",
        "dy",
        "rate",
        "backlog",
        "cpu_max",
        "reputation",
        "f_alloc",
    )

    @property
    def own(self) -> slice:
        return slice(0, len(self.own_names))

    @property
    def batch(self) -> slice:
        a = len(self.own_names)
        return slice(a, a + len(self.batch_names))

    @property
    def nbr_start(self) -> int:
        return len(self.own_names) + len(self.batch_names)

    @property
    def dim(self) -> int:
        return self.nbr_start + self.k * len(self.nbr_names)

    def own_index(self, name: str) -> int:
        return self.own_names.index(name)

    def batch_index(self, name: str) -> int:
        return self.nbr_start - len(self.batch_names) + self.batch_names.index(name)

    def nbr_index(self, name: str) -> np.ndarray:
        """Indices (K,) of one neighbour feature across the K slots."""
        return self.nbr_start + np.arange(self.k) * len(self.nbr_names) + self.nbr_names.index(name)


STATE_BATCH_FEATURES = ("count", "cycles")
"""The batch features `state()` carries beside every own feature of `ObsLayout`."""


@dataclass(frozen=True)
class Scales:
    """Physical units per observation unit (see `ObsLayout`)."""

    length_m: float
    altitude_m: float
    speed_mps: float
    cpu_hz: float
    time_s: float
    bits: float
    cycles: float
    rate_bps: float
    range_m: float
    count: float = 4.0


@dataclass
class SlotRecord:
    """What happened in the last slot — for recorders, tests and the CLI."""

    slot: int
    time_s: float
    pos_enu_m: np.ndarray
    backlog_s: np.ndarray
    reputation: np.ndarray
    offload_from: np.ndarray
    offload_to: np.ndarray
    offload_ok: np.ndarray
    offload_identity: np.ndarray
    """Identity chosen for each offloaded task (a Sybil identity when admitted)."""
    n_tasks: int
    n_ok: int
    delay_cost_s: np.ndarray
    """Per agent: Σ latency of completed + fail_delay_factor·T^max of failed tasks, s (N,)."""
    energy_j: np.ndarray
    """Per agent: its energy in the slot (the E_i of the reward), J (N,)."""
    trust_term: np.ndarray
    """Per agent: Σ R_j over its offloaded tasks (0 without the chain) (N,)."""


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
        """Key store directory for the pbft engine's consortium (None: fresh CSPRNG keys)."""
        """SQLite file for the chain's ledger (pbft engine); None keeps it in memory."""
        self.n = n = sc.n_uav
        self.k = sc.comms.neighbor_slots
        self.dt = sc.sim.slot_s
        self.possible_agents = [f"uav_{i}" for i in range(n)]
        self.agents: list[str] = []
        self.layout = ObsLayout(self.k)
        self._base_seed = sc.seed if seed is None else int(seed)
        # Hardware is fixed for the env's life (it bounds the action spaces): f_n^max per aircraft.
        hw_rng = np.random.default_rng(np.random.SeedSequence([self._base_seed, 0xC0DE]))
        self.cpu_max_hz = hw_rng.uniform(sc.tasks.cpu_min_hz, sc.tasks.cpu_max_hz, n)
        self.cpu_min_hz = sc.tasks.f_alloc_min_fraction * self.cpu_max_hz
        self._capacity_cycles = float(self.cpu_max_hz.sum() * self.dt)
        self.dev_pos = device_positions(sc, self._base_seed)
        self.dev_rate = device_rates(sc.tasks, hw_rng)
        self.a2g = channel.A2GChannel(sc.comms)
        self.a2a = channel.A2AChannel(sc.comms)
        self.noise_w = channel.noise_power_w(sc.comms.noise_dbm_per_hz, sc.comms.bandwidth_hz)
        self.scales = Scales(
            length_m=max(sc.flight.area_x_m, sc.flight.area_y_m),
            altitude_m=sc.flight.altitude_max_m,
            speed_mps=sc.flight.v_max_mps,
            cpu_hz=sc.tasks.cpu_max_hz,
            time_s=sc.reward.delay_ref_s,
            bits=2.0 * sc.tasks.data_max_bits,
            cycles=sc.tasks.cpu_max_hz * self.dt,
            rate_bps=sc.comms.bandwidth_hz * 10.0,
            range_m=sc.comms.a2a_range_m,
        )
        self._ctrl_low, self._ctrl_high = self._control_bounds()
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

    def _control_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The one definition of the continuous action's bounds, (N, 4) each (read-only):
        [v_x, v_y] within ±v_max, P_tx in [P_min, P_max], f_alloc in [f_min, f^max] per aircraft."""
        c = self.scenario.comms
        v = self.scenario.flight.v_max_mps
        n = self.n
        low = np.column_stack(
            [np.full(n, -v), np.full(n, -v), np.full(n, c.p_tx_min_w), self.cpu_min_hz]
        )
        high = np.column_stack(
            [np.full(n, v), np.full(n, v), np.full(n, c.p_tx_max_w), self.cpu_max_hz]
        )
        low.flags.writeable = high.flags.writeable = False
        return low, high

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
        ss = np.random.SeedSequence([int(seed), 0x51A7])
        r_adv, r_task, r_chan, r_beh, r_dos = (np.random.default_rng(s) for s in ss.spawn(5))
        self._rng_task, self._rng_chan, self._rng_beh, self._rng_dos = r_task, r_chan, r_beh, r_dos
        self.adv = Adversaries(sc.adversary, self.n, sc.n_byzantine, sc.n_selfish, r_adv)
        n_id = self.adv.n_identities
        self.chain: ChainModel = make_chain(
            sc, n_id, int(seed), self.adv.role == BYZANTINE, self.ledger_path, self.keys
        )
        self._task_seq = 0
        admitted = np.ones(n_id, dtype=bool)
        admitted[self.n :] = self.chain.admits_sybils
        self._admitted = admitted
        self._own_identity = self.adv.identity_owner[None, :] == np.arange(self.n)[:, None]
        self._admission = np.append(self.adv.role == HONEST, False)
        self._p_max = np.full(self.n, sc.comms.p_tx_max_w)
        self._rows = np.arange(self.n)[:, None]
        self.fleet = KinematicFleet(sc.flight, self.n, self.dt)
        self.fleet.reset(initial_uav_positions(sc, seed))
        self.gen = TaskGenerators(sc.tasks, self.dev_rate, r_task)
        self.slot = 0
        self.busy_until = np.zeros(self.n)
        self.f_alloc = self.cpu_max_hz.copy()
        self.metrics = EpisodeMetrics(self.n, sc.sim.slots, sc.tasks.reliability)
        self.last: SlotRecord | None = None
        self.agents = list(self.possible_agents)
        self._observe()
        return self._obs

    # ------------------------------------------------------------------ observation

    def _observe(self) -> None:
        """Draw this slot's channels and tasks at the current positions; build observations."""
        sc, n, k, s = self.scenario, self.n, self.k, self.scales
        pos = self.fleet.pos_enu_m
        t_now = self.slot * self.dt
        self._a2a = a2a = self.a2a.sample(pos, self._rng_chan)
        self._rate_pmax = self.a2a.rate_bps(a2a, self._p_max)
        # tasks land on the aircraft with the best A2G link on average (Eq. 3 path loss: a
        # device associates on its long-term link, as in cellular attach); the upload itself
        # runs at the slot's instantaneous rate on that link. Only the links of devices that
        # emitted a task this slot are drawn.
        batch = self.gen.emit()
        seen = np.bincount(batch.device, minlength=sc.tasks.n_devices) > 0
        active = np.flatnonzero(seen)
        lut = np.cumsum(seen) - 1
        col = lut[batch.device]
        mean_g = self.a2g.mean_gain_lin(pos, self.dev_pos[active])  # (N, M_active)
        assoc = np.argmax(mean_g, axis=0)  # the aircraft each active device attaches to
        link = self.a2g.sample_pairs(pos[assoc], self.dev_pos[active], self._rng_chan)
        home = assoc[col]
        g = link.gain_lin[col]
        up_rate = channel.shannon_rate_bps(
            sc.comms.bandwidth_hz, sc.comms.p_device_w, g, self.noise_w
        )
        self._batch, self._home, self._upload_s = batch, home, batch.data_bits / up_rate
        # neighbour table over admitted identities (forged ones only without admission control)
        owner = self.adv.identity_owner
        d = a2a.dist_m[:, owner]  # (N, I) 3-D distance to each identity's aircraft
        d[self._own_identity] = np.inf
        d[:, ~self._admitted] = np.inf
        d[d > sc.comms.a2a_range_m] = np.inf
        kk = min(k, d.shape[1])
        idx = np.argsort(d, axis=1, kind="stable")[:, :kk]
        dsel = d[self._rows, idx]
        nbr = np.where(np.isfinite(dsel), idx, -1)
        if kk < k:
            nbr = np.pad(nbr, ((0, 0), (0, k - kk)), constant_values=-1)
        self._nbr = nbr
        valid = nbr >= 0
        nb_id = np.where(valid, nbr, 0)
        nb_phys = owner[nb_id]
        rep = self.chain.score
        rep_obs = self.chain.enabled
        backlog = np.maximum(self.busy_until - t_now, 0.0)
        # every feature by its ObsLayout name: the layout alone says where each one goes
        lay = self.layout
        obs = np.zeros((n, lay.dim), dtype=np.float64)
        vel = self.fleet.vel_enu_mps
        own = {
            "x": pos[:, 0] / s.length_m,
            "y": pos[:, 1] / s.length_m,
            "altitude": pos[:, 2] / s.altitude_m,
            "vx": vel[:, 0] / s.speed_mps,
            "vy": vel[:, 1] / s.speed_mps,
            "cpu_max": self.cpu_max_hz / s.cpu_hz,
            "backlog": backlog / s.time_s,
            "f_alloc": self.f_alloc / s.cpu_hz,
            "reputation": rep[:n] if rep_obs else 0.0,
        }
        for name in lay.own_names:
            obs[:, lay.own_index(name)] = own[name]
        cnt = np.bincount(home, minlength=n)
        min_dl = np.full(n, sc.tasks.deadline_max_s)
        np.minimum.at(min_dl, home, batch.deadline_s)
        max_up = np.zeros(n)
        np.maximum.at(max_up, home, self._upload_s)
        per_batch = {
            "count": cnt / s.count,
            "bits": np.bincount(home, batch.data_bits, n) / s.bits,
            "cycles": np.bincount(home, batch.cycles, n) / s.cycles,
            "min_deadline": np.where(cnt > 0, min_dl, 0.0) / s.time_s,
            "upload": max_up / s.time_s,
        }
        for name in lay.batch_names:
            obs[:, lay.batch_index(name)] = per_batch[name]
        self._state_src = (own, per_batch)
        # --- neighbour slots: one gather of a per-aircraft feature table
        node = np.column_stack(
            [
                pos[:, 0] / s.range_m,
                pos[:, 1] / s.range_m,
                backlog / s.time_s,
                self.cpu_max_hz / s.cpu_hz,
                self.f_alloc / s.cpu_hz,
            ]
        )
        g_node = node[nb_phys]  # (N, K, 5)
        per_nbr = {
            "mask": valid,
            "dx": g_node[..., 0] - node[:, None, 0],
            "dy": g_node[..., 1] - node[:, None, 1],
            "rate": self._rate_pmax[np.arange(n)[:, None], nb_phys] / s.rate_bps,
            "backlog": g_node[..., 2],
            "cpu_max": g_node[..., 3],
            "reputation": rep[nb_id] if rep_obs else 0.0,
            "f_alloc": g_node[..., 4],
        }
        f = np.empty((n, k, len(lay.nbr_names)))
        for j, name in enumerate(lay.nbr_names):
            f[..., j] = per_nbr[name]
        f[~valid] = 0.0
        obs[:, lay.nbr_start :] = f.reshape(n, -1)
        np.minimum(obs, OBS_BOUND, out=obs)
        np.maximum(obs, -OBS_BOUND, out=obs)
        self._obs = obs.astype(np.float32)
        self._mask = np.concatenate([np.ones((n, 1), dtype=np.int8), valid.astype(np.int8)], axis=1)
        self._backlog = backlog

    @property
    def action_mask(self) -> np.ndarray:
        """(N, K+1) int8: 1 where the discrete target is available (slot 0 = compute locally)."""
        return self._mask

    @property
    def observations(self) -> np.ndarray:
        """(N, obs_dim) float32 observations of the current slot."""
        return self._obs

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
        cycles, normalised like the observations — taken from the observation's named parts."""
        own, per_batch = self._state_src
        rep = self.chain.score[: self.n]
        cols = [rep if name == "reputation" else own[name] for name in self.layout.own_names]
        cols += [per_batch[name] for name in STATE_BATCH_FEATURES]
        st = np.column_stack(cols)
        return np.clip(st, -OBS_BOUND, OBS_BOUND).astype(np.float32).ravel()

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
        sc, n, dt = self.scenario, self.n, self.dt
        t0 = self.slot * dt
        rw = sc.reward
        target = np.asarray(target, dtype=np.int64)
        control = np.asarray(control, dtype=np.float64)
        if not np.all(np.isfinite(control)):
            control = np.where(np.isfinite(control), control, 0.0)
        ctrl = np.minimum(np.maximum(control, self._ctrl_low), self._ctrl_high)
        p_tx = ctrl[:, 2]
        self.f_alloc = ctrl[:, 3]
        rep = self.chain.score  # the reputations the agents saw (they change in `advance`)
        # --- 1. decode the discrete target (a masked or out-of-range slot computes locally)
        t_ok = (target >= 0) & (target <= self.k)
        slot_idx = np.minimum(np.maximum(target, 0), self.k)
        valid = t_ok & (self._mask[np.arange(n), slot_idx] == 1)
        self.metrics.invalid_actions += int(np.count_nonzero(~valid))
        slot_idx = np.where(valid, slot_idx, 0)
        nb = np.where(slot_idx > 0, self._nbr[np.arange(n), np.maximum(slot_idx - 1, 0)], -1)
        chosen_id = np.where(slot_idx > 0, nb, np.arange(n))
        chosen_phys = self.adv.identity_owner[chosen_id]

        # --- 2. the slot's real tasks
        b, home = self._batch, self._home
        n_t = len(b)
        cycles = b.cycles
        prov_id = chosen_id[home]
        prov = chosen_phys[home]
        off = prov != home
        release = t0 + self._upload_s
        tx_rate = channel.shannon_rate_bps(
            sc.comms.bandwidth_hz, p_tx[home], self._a2a.gain_lin[home, prov], self.noise_w
        )
        tx_s = np.where(off, b.data_bits / np.maximum(tx_rate, 1.0), 0.0)
        e_tx = transmission_energy_j(p_tx[home], tx_s)
        t_bc = np.zeros(n_t)
        e_bc = np.zeros(n_t)
        if self.chain.enabled and off.any():
            snr = p_tx[home[off]] * self._a2a.mean_gain_lin[home[off], prov[off]] / self.noise_w
            t_bc[off], e_bc[off] = self.chain.task_overhead(snr, p_tx[home[off]], tx_rate[off])
        beh = self.adv.provider_behaviour(prov, self.slot, self._rng_beh)
        dropped = off & beh.dropped
        tampered = off & beh.tampered
        cpu_frac = np.where(off, beh.cpu_fraction, 1.0)
        queued = ~(dropped | tampered)
        arrival = release + tx_s
        deadline_abs = t0 + b.deadline_s - t_bc

        # --- DoS: fake requests flooded at each attacker's highest-reputation physical neighbour
        dos = self.adv.dos_counts(self.slot, self._rng_dos)
        dos_prov = np.zeros(0, dtype=np.int64)
        fake = None
        if dos.any():
            nbr_ok = self._nbr >= 0
            nb_rep = np.where(nbr_ok, rep[np.maximum(self._nbr, 0)], -np.inf)
            best = self._nbr[np.arange(n), np.argmax(nb_rep, axis=1)]
            attackers = np.flatnonzero((dos > 0) & nbr_ok.any(axis=1))
            if attackers.size:
                dos_victim = self.adv.identity_owner[best[attackers]]
                dos_prov = np.repeat(dos_victim, dos[attackers])
                fake = draw_tasks(sc.tasks, int(dos_prov.size), self._rng_dos)
        # --- 3. queue every job that reaches a CPU. Honest providers run admission control on
        # offloaded jobs (decline what they cannot finish in time; the requester then computes
        # it itself); DoS fake jobs a victim declines are discarded (virtual CPU n).
        q_idx = np.flatnonzero(queued)
        j_prov = prov[q_idx]
        j_arr = arrival[q_idx]
        j_cyc = cycles[q_idx]
        j_f = self.f_alloc[j_prov] * cpu_frac[q_idx]
        j_dl = deadline_abs[q_idx]
        j_adm = off[q_idx] & self._admission[j_prov]
        j_fb = home[q_idx]
        j_fb_f = self.f_alloc[j_fb]
        if fake is not None:
            j_prov = np.concatenate([j_prov, dos_prov])
            j_arr = np.concatenate([j_arr, np.full(dos_prov.size, t0)])
            j_cyc = np.concatenate([j_cyc, fake.cycles])
            j_f = np.concatenate([j_f, self.f_alloc[dos_prov]])
            j_dl = np.concatenate([j_dl, t0 + fake.deadline_s])
            j_adm = np.concatenate([j_adm, self._admission[dos_prov]])
            j_fb = np.concatenate([j_fb, np.full(dos_prov.size, n)])
            j_fb_f = np.concatenate([j_fb_f, np.full(dos_prov.size, 1e30)])
        busy = np.append(self.busy_until, t0)
        sched = schedule_fifo(
            j_prov, j_arr, j_cyc, j_f, j_dl, busy, j_adm, j_fb, j_fb_f, DECLINE_NOTICE_S
        )
        self.busy_until = busy[:n]
        on_fleet = sched.cpu < n
        e_comp_jobs = np.where(
            on_fleet, computation_energy_j(sc.tasks.kappa, sched.f_hz, sched.cycles_done), 0.0
        )
        e_comp = np.zeros(n_t)
        e_comp[q_idx] = e_comp_jobs[: q_idx.size]
        finish = np.full(n_t, np.inf)
        finish[q_idx] = sched.finish_s[: q_idx.size]
        declined = np.zeros(n_t, dtype=bool)
        declined[q_idx] = sched.declined[: q_idx.size]
        latency = finish - t0 + np.where(declined, 0.0, t_bc)
        ok = queued & (latency <= b.deadline_s + 1e-9)
        accepted = off & ~declined
        # --- failure rule: the requester learns of a failure at T^max (at once for a detected
        # tamper) and recomputes the task itself at full speed — charged, not queued.
        detect = np.where(tampered, arrival - t0, b.deadline_s)
        retry_s = cycles / self.cpu_max_hz[home]
        e_retry = np.where(
            ok, 0.0, computation_energy_j(sc.tasks.kappa, self.cpu_max_hz[home], cycles)
        )
        delay = np.where(ok, latency, detect + retry_s)
        # --- 4. commitments and the requesters' records, effective when the chain commits them
        if accepted.any():
            n_off = int(np.count_nonzero(accepted))
            offl = Offloads(
                task_id=self._task_seq + np.arange(n_off),
                requester=home[accepted],
                provider=prov_id[accepted],
                cycles=cycles[accepted],
                price=cycles[accepted] / 1e9,
                f_commit_hz=self.f_alloc[prov[accepted]],
                p_tx_w=p_tx[prov[accepted]],
            )
            self._task_seq += n_off
            self.chain.commit(self.slot, offl)
            returned = np.zeros(n_t, dtype=bool)
            returned[q_idx] = sched.on_time[: q_idx.size]
            t_service = np.zeros(n_t)
            t_service[q_idx] = sched.finish_s[: q_idx.size] - sched.start_s[: q_idx.size]
            self.chain.submit(
                self.slot,
                offl,
                Outcomes(
                    time_s=np.where(ok, t0 + latency, t0 + detect)[accepted],
                    ok=ok[accepted],
                    deadline_met=(ok | tampered)[accepted],
                    hash_ok=~tampered[accepted],
                    t_compute_s=np.where(returned, t_service, 0.0)[accepted],
                ),
            )
        byz_on = self.adv.role == BYZANTINE
        if self.chain.enabled and sc.adversary.sybil_identities and self.adv.attacking(self.slot):
            if byz_on.any():
                self.chain.forge_identities(self.slot, np.flatnonzero(byz_on))
        # --- 5. energy per aircraft
        speed_before = self.fleet.speed_mps.copy()
        self.fleet.step(ctrl[:, :2])
        speed = 0.5 * (speed_before + self.fleet.speed_mps)
        e_prop = propulsion_power_w(speed, sc.flight) * dt
        task_e = e_tx + e_comp + e_bc + e_retry
        e_uav = (
            e_prop
            + np.bincount(home, e_tx + e_bc + e_retry, n)
            + np.bincount(np.minimum(sched.cpu, n - 1), e_comp_jobs, n)  # virtual CPU: 0 J
        )
        # --- 6. reward
        d_cost = np.bincount(home, np.where(ok, latency, rw.fail_delay_factor * b.deadline_s), n)
        trust_term = np.zeros(n)
        if self.chain.enabled and off.any():
            trust_term = np.bincount(home[off], rep[prov_id[off]], n).astype(np.float64)
        rewards = -(rw.w_d * d_cost / rw.delay_ref_s + rw.w_e * e_uav / rw.energy_ref_j)
        rewards += rw.w_r * trust_term
        # --- 7. metrics, then the next slot
        mal = self.adv.malicious
        self.metrics.add_slot(
            ok=ok,
            delay_s=delay,
            task_energy_j=task_e,
            offloaded=off,
            to_malicious=off & mal[prov],
            trust=rep[prov_id[off]],
            uav_energy_j=e_uav,
            propulsion_j=e_prop,
            held=int(np.count_nonzero(self.fleet.held)),
            fake_jobs=int(dos_prov.size),
            cycles_done=float(sched.cycles_done[on_fleet].sum()),
            capacity_cycles=self._capacity_cycles,
            offered_cycles=float(cycles.sum()),
            requester=home,
        )
        t_end = t0 + dt
        tick = self.chain.advance(t_end, self.fleet.pos_enu_m, self.fleet.speed_mps)
        if tick.blocks:
            self.metrics.add_chain(tick)
            # the pbft engine measures each aircraft's chain energy in the slot's blocks (the
            # closed form charges it per task above, as e_bc): it is part of E_i, so the reward
            if tick.e_bc_j.any():
                e_uav = e_uav + tick.e_bc_j
                rewards -= rw.w_e * tick.e_bc_j / rw.energy_ref_j
        self.last = SlotRecord(
            slot=self.slot,
            time_s=t_end,
            pos_enu_m=self.fleet.pos_enu_m.copy(),
            backlog_s=np.maximum(self.busy_until - t_end, 0.0),
            reputation=self.chain.score[:n].copy(),
            offload_from=home[off],
            offload_to=prov[off],
            offload_ok=ok[off],
            offload_identity=prov_id[off],
            n_tasks=n_t,
            n_ok=int(np.count_nonzero(ok)),
            delay_cost_s=d_cost,
            energy_j=e_uav,
            trust_term=trust_term,
        )
        self.slot += 1
        self._observe()
        return rewards

    # ------------------------------------------------------------------ summary

    def summary(self) -> dict[str, Any]:
        """Episode metrics so far (keys as in `skyfleet run --json`)."""
        out = self.metrics.summary(self.dt)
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


__all__ = ["LacnetEnv", "ObsLayout", "SlotRecord", "make_env"]
