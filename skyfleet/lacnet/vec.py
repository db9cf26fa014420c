"""E independent LACNet episodes stepped as (E, N, …) arrays in one call (`VecLacnetEnv`).

What it is: the single env's slot (`skyfleet.lacnet.slot`) run on the E episodes at once, for
the scenarios without the chain (`trust.enabled = false`; reputation is still measured by the
contract's rating rule, off chain, as in `NoChain`) or with the closed-form chain
(`trust.engine = "closed_form"`, as `ClosedFormChain`: reputation observed and in the reward,
no Sybil identity admitted, T_BC and E_BC per offload from its own `task_overhead`, and the
records executed at the block boundaries, which fall at the same times in every env). Every
per-aircraft and per-task array of the single env gains a leading env axis or becomes a flat
array over all envs' tasks (env-major, each env's tasks in the single env's order); the few
sequential recursions are batched as follows: the FIFO CPUs of all envs are one
`schedule_fifo` call over (E·(N+1)) CPUs (envs share no CPU, so one heap serves them all in
each env's own order); the fleets are one Ruckig call over 2·E·N axes (axes are independent:
`Synchronization.No`), with the separation guard run per env only where a pair comes near;
the reputation records are rated record by record in compiled code (`lacnet.ratings`, shared
with the single env's model engines; without the kernels in numpy rounds, one record of every
env per round).

Two random modes (`rng=`):

- ``"exact"`` (default): every env keeps the single env's own random streams, so env e is
  *identical* to `LacnetEnv(scenario, seed=seed + e)` reset with episode seed + e: the same
  observations, masks, rewards, positions and queues, bit for bit (`tests/test_lacnet_vec.py`).
  The streams are drawn env by env (a dozen small draws each per slot), each kind of draw in
  one compiled loop over the envs' generators (`kernels.draw_*`: numba runs numpy's own
  algorithms on each generator's bit generator and advances it, so the same numbers as the
  Python calls, which run with the kernels off); everything else runs on the whole batch.
  Episode metrics are sums over the same numbers, added per env in one pass (`np.bincount`)
  instead of `np.sum`'s pairwise order: equal to float rounding.
  This is the mode for evaluation: a batched sweep gives the numbers of E single runs.
- ``"batched"``: one stream per kind for the whole batch (tasks, channels, behaviours, DoS),
  drawn in one call each. Each env then sees a different but equally distributed draw — the
  episodes are statistically indistinguishable from single-env ones, not identical (a test
  compares per-episode metrics over many episodes). The A2A fading's uniform phase is drawn
  and its cosine taken in float32 (a 2^-24 grid, an ulp of 6e-8), five times cheaper than
  in float64 and below anything a fading statistic can resolve. World draws (hardware, start
  positions, adversaries) stay per env and identical. For training, where only the
  distribution matters.

Not supported: the real SS-PBFT engine (`trust.engine = "pbft"`: refused), a `SlotRecord` per
slot (`last`), and Rerun recordings.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from skyfleet.comms import channel
from skyfleet.config import Scenario, load_scenario, replace
from skyfleet.flight.guidance import orbit_radius_limit, velocity_command
from skyfleet.flight.kinematics import halt, stop_at_area
from skyfleet.flight.propulsion import propulsion_power_w
from skyfleet.flight.separation import enforce_separation
from skyfleet.flight.smoothing import RuckigSmoother
from skyfleet.lacnet import kernels
from skyfleet.lacnet.adversaries import BYZANTINE, HONEST, SELFISH
from skyfleet.lacnet.chain import ClosedFormChain
from skyfleet.lacnet.metrics import EpisodeMetrics
from skyfleet.lacnet.observe import (
    OBS_BOUND,
    STATE_BATCH_FEATURES,
    NeighbourTable,
    ObsLayout,
    Scales,
    global_state,
    nearest,
    observe,
)
from skyfleet.lacnet.offloading import computation_energy_j, schedule_fifo
from skyfleet.lacnet.ratings import Ratings
from skyfleet.lacnet.slot import DECLINE_NOTICE_S, control_bounds
from skyfleet.lacnet.world import Hardware, World

RNG_MODES = ("exact", "batched")


def supports(sc: Scenario) -> bool:
    """The batched env runs `sc`: without the chain, or with the closed form (not pbft)."""
    return not sc.trust.enabled or sc.trust.engine == "closed_form"


class _Replay:
    """A stand-in generator that hands out pre-drawn arrays in call order (so a channel
    model's own `_draw` runs once on all envs' links with the draws of each env's stream)."""

    def __init__(self, *arrays: np.ndarray) -> None:
        self._arrays = list(arrays)

    def _next(self, size: Any) -> np.ndarray:
        a = self._arrays.pop(0)
        return a.reshape(size)

    random = standard_exponential = standard_normal = _next


class VecLacnetEnv:
    """E LACNet episodes of one scenario; the array API of `LacnetEnv` with a leading env axis."""

    metadata = {"name": "lacnet_vec_v0", "render_modes": [], "is_parallelizable": True}

    def __init__(
        self,
        scenario: Scenario,
        num_envs: int,
        seed: int | None = None,
        rng: str = "exact",
        hardware_seed: int | None = None,
    ) -> None:
        """`seed`: env e is `LacnetEnv(scenario, seed=seed + e)` (its hardware drawn from seed
        + e); `hardware_seed`: every env's hardware drawn from that one seed instead (E
        episodes on one set of aircraft and devices, as one `LacnetEnv(seed=hardware_seed)`
        runs them one after another: what the trainer's batched episodes are)."""
        sc = scenario
        if not supports(sc):
            raise ValueError(
                "the batched env runs the closed-form chain or none: set trust.engine = "
                f'"closed_form" or trust.enabled = false (scenario {sc.name!r} has '
                f"trust.engine = {sc.trust.engine!r})"
            )
        if num_envs < 1:
            raise ValueError(f"num_envs = {num_envs}: expected at least 1")
        if rng not in RNG_MODES:
            raise ValueError(f"rng = {rng!r}: expected one of {', '.join(RNG_MODES)}")
        self.scenario = sc
        self.num_envs = e = int(num_envs)
        self.rng_mode = rng
        self.n = n = sc.n_uav
        self.k = sc.comms.neighbor_slots
        self.dt = sc.sim.slot_s
        self.possible_agents = [f"uav_{i}" for i in range(n)]
        self.agents: list[str] = []
        self.layout = ObsLayout(self.k)
        self.scales = Scales.for_scenario(sc)
        self._base_seed = sc.seed if seed is None else int(seed)
        if hardware_seed is None:
            hws = [Hardware.draw(sc, self._base_seed + i) for i in range(e)]
        else:
            hws = [Hardware.draw(sc, int(hardware_seed))] * e
        self.hardware = hws
        self.cpu_max_hz = np.stack([h.cpu_max_hz for h in hws])
        self.cpu_min_hz = sc.tasks.f_alloc_min_fraction * self.cpu_max_hz
        self._capacity_cycles = np.array([float(h.cpu_max_hz.sum() * self.dt) for h in hws])
        self.dev_pos = np.stack([h.dev_pos_enu_m for h in hws])
        self.dev_rate = np.stack([h.dev_rate for h in hws])
        pairs = zip(self.cpu_min_hz, self.cpu_max_hz, strict=True)
        bounds = [control_bounds(sc, lo, hi) for lo, hi in pairs]
        self._ctrl_low = np.stack([b[0] for b in bounds])
        self._ctrl_high = np.stack([b[1] for b in bounds])
        self._ctrl_low.flags.writeable = self._ctrl_high.flags.writeable = False
        self.a2g = channel.A2GChannel(sc.comms)
        self.a2a = channel.A2AChannel(sc.comms)
        self.chain_enabled = bool(sc.trust.enabled)
        """The closed-form chain runs (`lacnet.chain.ClosedFormChain`): reputation is observed
        and rewarded, Sybil identities are refused, an offload pays T_BC and E_BC, and records
        execute at block boundaries."""
        self._closed: ClosedFormChain | None = None
        """With the chain, the batch's `ClosedFormChain` (made at each reset): its elementwise
        `task_overhead` prices every env's offloads in one call, and its block clock
        (`cut_blocks`) is every env's — the blocks fall at the same times in all."""
        self.noise_w = channel.noise_power_w(sc.comms.noise_dbm_per_hz, sc.comms.bandwidth_hz)
        self.state_dim = n * (len(self.layout.own_names) + len(STATE_BATCH_FEATURES))
        self._iu, self._ju = np.triu_indices(n, 1)
        self._pair = np.zeros((n, n), dtype=np.int64)
        """1 + the index of the unordered pair (i, j) in `_iu, _ju`; 0 on the diagonal."""
        self._pair[self._iu, self._ju] = self._pair[self._ju, self._iu] = 1 + np.arange(
            self._iu.size
        )
        self._row_ar = np.arange(e * n)
        self._row_env = self._row_ar // n
        """Each of the E·N (env, aircraft) rows' index and env."""
        self._smoother = RuckigSmoother(
            2 * n * e, self.dt, sc.flight.a_max_mps2, sc.flight.j_max_mps3
        )
        self._env_rngs = [
            np.random.default_rng(np.random.SeedSequence([self._base_seed + i, 0xE915]))
            for i in range(e)
        ]

    # ------------------------------------------------------------------ spaces and bounds

    @property
    def control_low(self) -> np.ndarray:
        """(E, N, 4) lower bounds of [v_x, v_y, P_tx, f_alloc] (read-only)."""
        return self._ctrl_low

    @property
    def control_high(self) -> np.ndarray:
        """(E, N, 4) upper bounds of [v_x, v_y, P_tx, f_alloc] (read-only)."""
        return self._ctrl_high

    # ------------------------------------------------------------------ reset

    def reset_arrays(self, seed: int | list[int] | None = None) -> np.ndarray:
        """Start E episodes: env e runs episode `seed + e` (or `seed[e]`; None: each env draws
        its episode seed from its own stream, as `LacnetEnv.reset_arrays(None)` does).
        Returns the (E, N, obs_dim) observations."""
        sc, e, n = self.scenario, self.num_envs, self.n
        if seed is None:
            seeds = [int(r.integers(2**62)) for r in self._env_rngs]
        elif isinstance(seed, int | np.integer):
            seeds = [int(seed) + i for i in range(e)]
        else:
            seeds = [int(s) for s in seed]
            if len(seeds) != e:
                raise ValueError(f"{len(seeds)} seeds for {e} envs")
        self.episode_seeds = seeds
        worlds = [World.episode(sc, s, hw) for s, hw in zip(seeds, self.hardware, strict=True)]
        advs = [w.adversaries for w in worlds]
        self.adv = advs
        self.role = np.stack([a.role for a in advs])
        self.identity_owner = np.stack([a.identity_owner for a in advs])
        self.n_id = n_id = self.identity_owner.shape[1]
        # offsets into flattened (E, I), (E, N), (E, P+1) and (N, N) arrays, shaped (E, N, K)
        self._off_id = np.arange(e)[:, None, None] * self.n_id
        self._off_n = np.arange(e)[:, None, None] * n
        self._off_pair = np.arange(e)[:, None, None] * (1 + self._iu.size)
        self._off_row = (np.arange(n) * n)[None, :, None]
        self.malicious = self.role != HONEST
        self._byz = np.stack([a._byz for a in advs])  # (E, B): every env has B Byzantines
        pairs = 1 + self._iu.size
        self._id_pair = (
            np.arange(e)[:, None, None] * pairs
            + self._pair[np.arange(n)[:, None], self.identity_owner[:, None, :]]
        )
        """(E, N, I) flat index into the (E, P+1) pair arrays of each (aircraft, identity)."""
        self._admission = np.concatenate(
            [self.role == HONEST, np.zeros((e, 1), dtype=bool)], axis=1
        ).ravel()
        self._p_max = np.full(n, sc.comms.p_tx_max_w)
        if self.rng_mode == "exact":
            st = [w.streams for w in worlds]
            self._st_task = [s.tasks for s in st]
            self._st_chan = [s.channel for s in st]
            self._st_beh = [s.behaviour for s in st]
            self._st_dos = [s.dos for s in st]
            # the same generators as the compiled draws take them (None: kernels off)
            self._typed = {
                id(x): kernels.generators(x)
                for x in (self._st_task, self._st_chan, self._st_beh, self._st_dos)
            }
        else:
            self._typed = {}
            ss = np.random.SeedSequence([*seeds, 0xBA7C4]).spawn(4)
            g = [np.random.default_rng(s) for s in ss]
            self._st_task, self._st_chan, self._st_beh, self._st_dos = ([x] for x in g)
        # fleet
        pos = np.stack([w.pos_enu_m for w in worlds]).astype(float)
        self.pos_enu_m = pos
        self.station_xy = pos[..., :2].copy()
        """(E, N, 2) each aircraft's station (where it was launched; the centre of its orbits)."""
        self.orbit_limit_m = orbit_radius_limit(self.station_xy, sc.flight.d_min_m)
        """(E, N) the largest orbit radius each aircraft flies (`flight.guidance`)."""
        self.vel_enu_mps = np.zeros((e, n, 2))
        self.acc_enu_mps2 = np.zeros((e, n, 2))
        self.speed_mps = np.zeros((e, n))
        self.held = np.zeros((e, n), dtype=bool)
        m = sc.tasks.n_devices
        self._assoc = np.zeros((e, m), dtype=np.int64)
        self._assoc_ok = np.zeros((e, m), dtype=bool)
        self._assoc_pos = np.full_like(pos, np.nan)  # never equal: the first slot computes
        # reputation (off chain): the tracks, the pending records and the lies counted
        tr = sc.trust
        self._ratings = Ratings(e, n_id, tr)
        if self.chain_enabled:
            self._closed = ClosedFormChain(n, n, tr, sc.comms)
        # queues, allocations, metrics
        self.slot = 0
        self.busy_until = np.zeros((e, n))
        self.f_alloc = self.cpu_max_hz.copy()
        self._m = _VecMetrics(e, n)
        self.agents = list(self.possible_agents)
        self._observe()
        return self._obs

    # ------------------------------------------------------------------ random streams

    def _draw(self, streams: list, method: str, sizes: list, *args: Any) -> np.ndarray:
        """One flat array: in exact mode each env's draw of its size from its own stream, in
        order; in batched mode one draw of the total size from the batch's stream."""
        if len(streams) == 1 and len(sizes) != 1:
            return getattr(streams[0], method)(*args, int(sum(sizes)))
        typed, draw = self._typed.get(id(streams)), kernels.draw_random
        if typed is not None and draw is not None and method == "random" and not args:
            out = np.empty(int(sum(sizes)))
            draw(typed, np.asarray(sizes, dtype=np.int64), out)
            return out
        return np.concatenate(
            [getattr(g, method)(*args, s).ravel() for g, s in zip(streams, sizes, strict=True)]
        )

    def _task_draws(self, streams: list, sizes: np.ndarray) -> tuple[np.ndarray, ...]:
        """(D bits, C cycles/bit, T^max s) of `sizes[e]` tasks per env (`tasks.draw_tasks`),
        flat, env-major: each env's from its own stream, or all from the batch's one.
        `draw_tasks`' three `uniform(lo, hi, n)` calls are one `random(3n)` per stream, scaled
        as `uniform` does (lo + (hi - lo)·u: the same numbers)."""
        tc = self.scenario.tasks
        sizes = np.asarray(sizes, dtype=np.int64)
        tot = int(sizes.sum())
        sz: int | np.ndarray  # each task's env's count (one count for the batch's stream)
        if len(streams) == 1 and sizes.size > 1:
            u = streams[0].random(3 * tot)
            base, sz = np.arange(tot), tot
        else:
            u = self._draw(streams, "random", (3 * sizes).tolist())
            env = np.repeat(np.arange(sizes.size), sizes)
            off = (np.cumsum(sizes) - sizes)[env]
            base = 2 * off + np.arange(tot)  # 3·(env's offset) + the task's index in its env
            sz = sizes[env]
        return tuple(
            lo + (hi - lo) * u[base + i * sz]
            for i, (lo, hi) in enumerate(
                (
                    (tc.data_min_bits, tc.data_max_bits),
                    (tc.density_min_cycles_per_bit, tc.density_max_cycles_per_bit),
                    (tc.deadline_min_s, tc.deadline_max_s),
                )
            )
        )

    # ------------------------------------------------------------------ observation

    @property
    def score(self) -> np.ndarray:
        """(E, I) fused reputation per identity (measured off chain)."""
        return self._ratings.score

    @property
    def audit_lies(self) -> np.ndarray:
        """(E,) verified commitment lies applied per env (the contract's `totals.lies`)."""
        return self._ratings.audit_lies

    def _observe(self) -> None:
        sc, e, n, k = self.scenario, self.num_envs, self.n, self.k
        pos = self.pos_enu_m
        comms = sc.comms
        # A2A channel at the fleet's positions (A2AChannel.sample on every env's pairs)
        iu, ju = self._iu, self._ju
        p = iu.size
        d = (np.take(pos, iu, axis=1) - np.take(pos, ju, axis=1)).reshape(e * p, 3)
        self._pair_sq = sq_u = np.einsum("ij,ij->i", d, d).reshape(e, p)  # _fly's guard reads it
        dist_u = np.sqrt(sq_u)
        a2a = self.a2a
        mean_u = a2a._mean_gain_1m / np.maximum(dist_u * dist_u, 1e-6)
        chan = self._st_chan
        if len(chan) == 1 and e > 1:
            ex = chan[0].standard_exponential((e, p))
            # the Rician phase in float32 (module docstring, "batched")
            u32 = chan[0].random((e, p), dtype=np.float32)
            cos_phi = np.cos(np.float32(2.0 * math.pi) * u32).astype(np.float64)
        else:
            ex = np.empty((e, p))
            cos_phi = np.empty((e, p))
            typed, draw_a2a = self._typed.get(id(chan)), kernels.draw_a2a
            if typed is not None and draw_a2a is not None:
                draw_a2a(typed, ex, cos_phi)
            else:
                for i, g in enumerate(chan):
                    ex[i] = g.standard_exponential(p)
                    cos_phi[i] = g.random(p)
            cos_phi = np.cos((2.0 * math.pi) * cos_phi)
        gain_u = mean_u * channel._rician_from_polar(a2a.k_lin, ex, cos_phi)
        # (E, P+1) per pair, column 0 the diagonal's zero; (N, N) matrices are gathers of it
        self._gain_pad = gain_pad = np.concatenate([np.zeros((e, 1)), gain_u], axis=1)
        if self.chain_enabled:  # the mean gain prices the chain's messages (Eq. 15's γ̄)
            self._mean_pad = np.concatenate([np.zeros((e, 1)), mean_u], axis=1)
        # distances cut at the A2A range, and column 0 (an aircraft to itself) inf: gathered
        # per identity, an aircraft's own identities and those out of range are no neighbours
        far = np.where(dist_u > comms.a2a_range_m, np.inf, dist_u)
        dist_pad = np.concatenate([np.full((e, 1), np.inf), far], axis=1)
        # tasks (TaskGenerators.emit per env) and their A2G association and upload
        tc = sc.tasks
        m = tc.n_devices
        if len(self._st_task) == 1 and e > 1:
            counts = self._st_task[0].poisson(self.dev_rate)
        elif (typed := self._typed.get(id(self._st_task))) is not None and (
            poisson := kernels.draw_poisson
        ) is not None:
            counts = np.empty(self.dev_rate.shape, dtype=np.int64)
            poisson(typed, self.dev_rate, counts)
        else:
            counts = np.stack(
                [g.poisson(r) for g, r in zip(self._st_task, self.dev_rate, strict=True)]
            )
        bits, dens, dl = self._task_draws(self._st_task, counts.sum(axis=1))
        flat_counts = counts.ravel()
        dev_g = np.repeat(np.arange(e * m), flat_counts)  # env·M + device of each task
        t_env = dev_g // m
        seen = flat_counts > 0
        active = np.flatnonzero(seen)  # env·M + device of each active device, env-major
        lut = np.cumsum(seen) - 1
        col = lut[dev_g]
        # the aircraft each active device attaches to: the argmax of the mean A2G gain
        # (A2GChannel.mean_gain_lin), kept per (env, device) until the env's fleet moves
        dev = self.dev_pos
        act_env = active // m
        dev_a = np.take(dev.reshape(e * m, 3), active, axis=0)
        moved = (pos != self._assoc_pos).any(axis=(1, 2))
        if moved.any():
            self._assoc_ok[moved] = False
            self._assoc_pos[moved] = pos[moved]
        ok_flat = self._assoc_ok.ravel()
        miss = active[~ok_flat[active]]
        if miss.size:
            mean_g = self._mean_gain(
                np.take(pos, miss // m, axis=0), np.take(dev.reshape(e * m, 3), miss, axis=0)
            )
            self._assoc.ravel()[miss] = np.argmax(mean_g, axis=1)
            ok_flat[miss] = True
        assoc = self._assoc.ravel()[active]  # (A,)
        uav_l = np.take(pos.reshape(e * n, 3), act_env * n + assoc, axis=0)
        dd = uav_l - dev_a
        r2l = dd[:, 0] * dd[:, 0] + dd[:, 1] * dd[:, 1]
        horiz_l = np.sqrt(r2l)
        dist_l = np.sqrt(r2l + dd[:, 2] * dd[:, 2])
        elev_l = np.degrees(np.arctan2(dd[:, 2], horiz_l))
        n_act = np.bincount(act_env, minlength=e)
        lt = int(n_act.sum())
        if len(chan) == 1 and e > 1:
            uni = chan[0].random((2, lt))
            ex_l = chan[0].standard_exponential(lt)
            z_l = chan[0].standard_normal(lt)
        elif (typed := self._typed.get(id(chan))) is not None and (
            draw_a2g := kernels.draw_a2g
        ) is not None:
            uni, ex_l, z_l = np.empty((2, lt)), np.empty(lt), np.empty(lt)
            draw_a2g(typed, n_act, uni, ex_l, z_l)
        else:
            uni0, uni1, ex_p, z_p = [], [], [], []
            for g, sz in zip(chan, n_act.tolist(), strict=True):
                u = g.random((2, sz))
                uni0.append(u[0])
                uni1.append(u[1])
                ex_p.append(g.standard_exponential(sz))
                z_p.append(g.standard_normal(sz))
            uni = np.stack([np.concatenate(uni0), np.concatenate(uni1)])
            ex_l = np.concatenate(ex_p)
            z_l = np.concatenate(z_p)
        # _Replay answers the Generator methods _draw calls, from the draws made above
        link = self.a2g._draw(dist_l, elev_l, _Replay(uni, ex_l, z_l))  # type: ignore[arg-type]
        up_rate = channel.shannon_rate_bps(
            comms.bandwidth_hz, comms.p_device_w, link.gain_lin[col], self.noise_w
        )
        home = assoc[col]
        self._t_env = t_env
        self._t_home = home
        self._t_row = t_env * n + home
        self._t_bits = bits
        self._t_cycles = bits * dens
        self._t_dl = dl
        self._t_upload = bits / up_rate
        self._t_count = np.bincount(t_env, minlength=e)
        # neighbours (select_neighbours on every env)
        owner = self.identity_owner
        dmat = dist_pad.ravel()[self._id_pair]  # (E, N, I) distance to each identity's aircraft
        if self.chain_enabled:  # the chain admits no forged identity (`admits_sybils`)
            dmat[:, :, n:] = np.inf
        self._nbr = nbr = nearest(dmat, k)
        # the neighbour table of all E·N rows (fleet_table with reputation not observed)
        rows = e * n
        backlog = np.maximum(self.busy_until - self.slot * self.dt, 0.0)
        min_dl = np.full(rows, tc.deadline_max_s)
        np.minimum.at(min_dl, self._t_row, dl)
        max_up = np.zeros(rows)
        np.maximum.at(max_up, self._t_row, self._t_upload)
        valid = nbr >= 0
        nb_id = np.where(valid, nbr, 0)
        # flat 1-D gathers (faster than take_along_axis or two index arrays)
        nb_flat = self._off_id + nb_id  # env·I + identity
        nb_phys = owner.ravel()[nb_flat]
        nb_g = (self._off_n + nb_phys).reshape(rows, k)
        flat_pos = pos.reshape(rows, 3)
        flat_backlog = backlog.ravel()
        flat_cpu = self.cpu_max_hz.ravel()
        flat_f = self.f_alloc.ravel()
        if self.chain_enabled:
            score = self.score
            own_rep = score[:, :n].ravel()
            nbr_rep = score.ravel()[nb_flat].reshape(rows, k)
        else:
            own_rep, nbr_rep = np.zeros(rows), np.zeros((rows, k))
        self._table = NeighbourTable(
            pos_enu_m=flat_pos,
            vel_enu_mps=self.vel_enu_mps.reshape(rows, 2),
            cpu_max_hz=flat_cpu,
            backlog_s=flat_backlog,
            f_alloc_hz=flat_f,
            reputation=own_rep,
            task_count=np.bincount(self._t_row, minlength=rows),
            task_bits=np.bincount(self._t_row, bits, rows),
            task_cycles=np.bincount(self._t_row, self._t_cycles, rows),
            task_min_deadline_s=min_dl,
            task_max_upload_s=max_up,
            nbr_valid=valid.reshape(rows, k),
            nbr_pos_enu_m=np.take(flat_pos, nb_g, axis=0),  # (take: ~6x fancy indexing)
            nbr_rate_bps=channel.shannon_rate_bps(
                comms.bandwidth_hz,
                self._p_max[:, None],
                gain_pad.ravel()[self._off_pair + self._pair.ravel()[self._off_row + nb_phys]],
                self.noise_w,
            ).reshape(rows, k),
            nbr_backlog_s=flat_backlog[nb_g],
            nbr_cpu_max_hz=flat_cpu[nb_g],
            nbr_reputation=nbr_rep,
            nbr_f_alloc_hz=flat_f[nb_g],
        )
        obs, mask = observe(self.layout, self.scales, self._table)
        self._obs = obs.reshape(e, n, -1)
        self._mask = mask.reshape(e, n, k + 1)

    def _mean_gain(self, uav: np.ndarray, dev: np.ndarray) -> np.ndarray:
        """(L, N) mean A2G gain of L fleets (L, N, 3) to one device each (L, 3): the
        arithmetic of `A2GChannel.mean_gain_lin`, element for element."""
        comms, a2g = self.scenario.comms, self.a2g
        dx = uav[:, :, 0] - dev[:, None, 0]
        dy = uav[:, :, 1] - dev[:, None, 1]
        dz = uav[:, :, 2] - dev[:, None, 2]
        r2 = dx * dx + dy * dy
        horiz = np.sqrt(r2)
        dist3 = np.sqrt(r2 + dz * dz)
        elev = np.degrees(np.arctan2(dz, horiz))
        p_los = channel.a2g_los_probability(elev, comms.los_a, comms.los_b)
        fs_gain = a2g._fs_gain / np.maximum(dist3 * dist3, 1e-6)
        return fs_gain * np.exp(channel._NEG_DB_TO_LN * (comms.eta_nlos_db + a2g._d_eta * p_los))

    @property
    def observations(self) -> np.ndarray:
        """(E, N, obs_dim) float32 observations of the current slot."""
        return self._obs

    @property
    def action_mask(self) -> np.ndarray:
        """(E, N, K+1) int8: 1 where the discrete target is available."""
        return self._mask

    @property
    def neighbor_ids(self) -> np.ndarray:
        """(E, N, K) identity behind each neighbour slot (−1: empty)."""
        return self._nbr

    @property
    def neighbour_table(self) -> NeighbourTable:
        """The current slot's table of all E·N rows (env-major)."""
        return self._table

    def state(self) -> np.ndarray:
        """(E, state_dim) global states (`LacnetEnv.state` of each env)."""
        rep = self.score[:, : self.n].ravel()
        st = global_state(self.layout, self.scales, self._table, rep)
        return st.reshape(self.num_envs, self.state_dim)

    # ------------------------------------------------------------------ step

    def step_arrays(self, target: np.ndarray, control: np.ndarray) -> np.ndarray:
        """Advance every env one slot. target (E, N) in 0..K; control (E, N, 4). Returns the
        rewards (E, N)."""
        sc, e, n, k = self.scenario, self.num_envs, self.n, self.k
        slot, dt = self.slot, self.dt
        t0 = slot * dt
        kappa = sc.tasks.kappa
        comms, rw = sc.comms, sc.reward
        rep = self.score  # the reputations the agents' providers had at decision time
        rows = e * n
        # decide
        target = np.asarray(target, dtype=np.int64).reshape(e, n)
        control = np.asarray(control, dtype=np.float64).reshape(e, n, 4)
        if not np.all(np.isfinite(control)):
            control = np.where(np.isfinite(control), control, 0.0)
        ctrl = np.minimum(np.maximum(control, self._ctrl_low), self._ctrl_high)
        t_ok = (target >= 0) & (target <= k)
        slot_idx = np.minimum(np.maximum(target, 0), k)
        r_ar = self._row_ar
        valid = t_ok & (self._mask.ravel()[r_ar * (k + 1) + slot_idx.ravel()] == 1).reshape(e, n)
        self._m.invalid_actions += np.count_nonzero(~valid, axis=1)
        slot_idx = np.where(valid, slot_idx, 0)
        nb = self._nbr.ravel()[r_ar * k + np.maximum(slot_idx - 1, 0).ravel()].reshape(e, n)
        chosen = np.where(slot_idx > 0, nb, np.arange(n))
        prov_of = self.identity_owner.ravel()[self._row_env * self.n_id + chosen.ravel()]
        p_tx = ctrl[..., 2].ravel()
        f_alloc = np.ascontiguousarray(ctrl[..., 3])
        self.f_alloc = f_alloc
        f_flat = f_alloc.ravel()
        # offload
        te, home, row = self._t_env, self._t_home, self._t_row
        bits, cycles, dl = self._t_bits, self._t_cycles, self._t_dl
        n_t = home.size
        prov_id = chosen.ravel()[row]
        prov = prov_of[row]
        off = prov != home
        release = t0 + self._t_upload
        tx_rate = channel.shannon_rate_bps(
            comms.bandwidth_hz, p_tx[row], self._gain_pad[te, self._pair[home, prov]], self.noise_w
        )
        tx_s = np.where(off, bits / np.maximum(tx_rate, 1.0), 0.0)
        e_tx = p_tx[row] * tx_s
        t_bc = np.zeros(n_t)
        e_bc = np.zeros(n_t)
        if self._closed is not None and off.any():
            p_off = p_tx[row[off]]
            pair_off = self._pair[home[off], prov[off]]
            snr = p_off * self._mean_pad[te[off], pair_off] / self.noise_w
            t_bc[off], e_bc[off] = self._closed.task_overhead(snr, p_off, tx_rate[off])
        acfg = sc.adversary
        attacking = self.adv[0].attacking(slot)
        u = self._draw(self._st_beh, "random", self._t_count.tolist())
        prow = te * n + prov
        role = self.role.ravel()[prow]
        byz = (role == BYZANTINE) & attacking
        b_drop = byz & (u < acfg.p_drop)
        b_tamper = byz & ~b_drop & (u < acfg.p_drop + acfg.p_tamper)
        selfish = (role == SELFISH) & attacking
        cpu_frac = np.where(selfish, acfg.selfish_cpu_fraction, 1.0)
        dropped = off & b_drop
        tampered = off & b_tamper
        cpu_fraction = np.where(off, cpu_frac, 1.0)
        queued = ~(dropped | tampered)
        arrival = release + tx_s
        deadline_abs = t0 + dl - t_bc
        # flood
        fake_env, fake_prov, fake_cyc, fake_dl = self._flood(slot, rep)
        # serve: every env's jobs on its N CPUs and its virtual CPU N, one FIFO call
        q_idx = np.flatnonzero(queued)
        cpus = n + 1
        q_env = te[q_idx]
        j_prov = q_env * cpus + prov[q_idx]
        j_arr = arrival[q_idx]
        j_cyc = cycles[q_idx]
        j_f = f_flat[prow[q_idx]] * cpu_fraction[q_idx]
        j_dl = deadline_abs[q_idx]
        j_adm = off[q_idx] & self._admission[j_prov]
        j_fb = q_env * cpus + home[q_idx]
        j_fb_f = f_flat[row[q_idx]]
        nq = q_idx.size
        if fake_env.size:
            fp = fake_env * cpus + fake_prov
            order = np.argsort(np.concatenate([q_env, fake_env]), kind="stable")
            j_env = np.concatenate([q_env, fake_env])[order]
            j_prov = np.concatenate([j_prov, fp])[order]
            j_arr = np.concatenate([j_arr, np.full(fp.size, t0)])[order]
            j_cyc = np.concatenate([j_cyc, fake_cyc])[order]
            j_f = np.concatenate([j_f, f_flat[fake_env * n + fake_prov]])[order]
            j_dl = np.concatenate([j_dl, t0 + fake_dl])[order]
            j_adm = np.concatenate([j_adm, self._admission[fp]])[order]
            j_fb = np.concatenate([j_fb, fake_env * cpus + n])[order]
            j_fb_f = np.concatenate([j_fb_f, np.full(fp.size, 1e30)])[order]
            pos_of = np.empty(order.size, dtype=np.int64)
            pos_of[order] = np.arange(order.size)
            q_job = pos_of[:nq]  # job index of each queued task
        else:
            j_env = q_env
            q_job = np.arange(nq)
        busy = np.concatenate([self.busy_until, np.full((e, 1), t0)], axis=1).ravel()
        sched = schedule_fifo(
            j_prov, j_arr, j_cyc, j_f, j_dl, busy, j_adm, j_fb, j_fb_f, DECLINE_NOTICE_S
        )
        self.busy_until = busy.reshape(e, cpus)[:, :n].copy()
        cpu_local = sched.cpu % cpus
        on_fleet = cpu_local < n
        e_comp_jobs = np.where(
            on_fleet, computation_energy_j(kappa, sched.f_hz, sched.cycles_done), 0.0
        )
        e_comp = np.zeros(n_t)
        e_comp[q_idx] = e_comp_jobs[q_job]
        finish = np.full(n_t, np.inf)
        finish[q_idx] = sched.finish_s[q_job]
        declined = np.zeros(n_t, dtype=bool)
        declined[q_idx] = sched.declined[q_job]
        latency = finish - t0 + np.where(declined, 0.0, t_bc)
        ok = queued & (latency <= dl + 1e-9)
        accepted = off & ~declined
        # settle
        cpu_home = self.cpu_max_hz.ravel()[row]
        detect = np.where(tampered, arrival - t0, dl)
        retry_s = cycles / cpu_home
        e_retry = np.where(ok, 0.0, computation_energy_j(kappa, cpu_home, cycles))
        delay = np.where(ok, latency, detect + retry_s)
        # record (off chain: rated when the requester learns the outcome)
        if accepted.any():
            returned = np.zeros(n_t, dtype=bool)
            returned[q_idx] = sched.on_time[q_job]
            t_service = np.zeros(n_t)
            t_service[q_idx] = sched.finish_s[q_job] - sched.start_s[q_job]
            a = np.flatnonzero(accepted)
            self._ratings.push(
                te[a],
                np.where(ok, t0 + latency, t0 + detect)[a],
                home[a],
                prov_id[a],
                (ok & (ok | tampered) & ~tampered)[a],
                cycles[a],
                np.where(returned, t_service, 0.0)[a],
                f_flat[prow][a],
                -1 if self._closed is None else self._closed.next_block,
            )
        # fly
        fc = self.scenario.flight
        e_prop = self._fly(
            velocity_command(
                fc.trajectory,
                ctrl[..., :2],
                self.pos_enu_m[..., :2],
                self.station_xy,
                fc.v_max_mps,
                self.orbit_limit_m,
                self.dt,
            )
        )
        # energy and reward
        task_e = e_tx + e_comp + e_bc + e_retry
        e_uav = (
            e_prop.ravel()
            + np.bincount(row, e_tx + e_bc + e_retry, rows)
            + np.bincount(
                j_env * n + np.minimum(cpu_local, n - 1),
                e_comp_jobs,
                rows,
            )
        )
        d_cost = np.bincount(row, np.where(ok, latency, rw.fail_delay_factor * dl), rows)
        trust_term: np.ndarray = np.zeros(rows)
        if self._closed is not None and off.any():
            trust_term = np.bincount(row[off], rep.ravel()[te * self.n_id + prov_id][off], rows)
        rewards = -(rw.w_d * d_cost / rw.delay_ref_s + rw.w_e * e_uav / rw.energy_ref_j)
        rewards += rw.w_r * trust_term
        # count
        self._m.add(
            e,
            te,
            row,
            ok,
            delay,
            task_e,
            off,
            off & self.malicious.ravel()[prow],
            rep.ravel()[te * self.n_id + prov_id],
            e_uav.reshape(e, n),
            e_prop,
            np.count_nonzero(self.held, axis=1),
            np.bincount(fake_env, minlength=e),
            np.bincount(j_env[on_fleet], sched.cycles_done[on_fleet], e),
            self._capacity_cycles,
            np.bincount(te, cycles, e),
        )
        # the slot's end: due records rated (with the chain, in each block cut by then), then
        # the next slot's channels and tasks
        if self._closed is None:
            self._ratings.execute_due(t0 + dt, 0)
        else:
            for t_block, block in self._closed.cut_blocks(t0 + dt):
                self._ratings.execute_due(t_block, block)
        self.slot += 1
        self._observe()
        return rewards.reshape(e, n)

    def _flood(self, slot: int, rep: np.ndarray):
        """DoS fake requests of every env (`slot.flood`): (env, provider, cycles, T^max) each."""
        e, n = self.num_envs, self.n
        acfg = self.scenario.adversary
        dos = np.zeros((e, n), dtype=np.int64)
        byz = self._byz
        nb = byz.shape[1]
        empty = (np.zeros(0, dtype=np.int64),) * 2 + (np.zeros(0),) * 2
        if not (self.adv[0].attacking(slot) and acfg.dos_tasks_per_slot > 0 and nb):
            return empty
        if len(self._st_dos) == 1 and e > 1:
            cnt = self._st_dos[0].poisson(acfg.dos_tasks_per_slot, (e, nb))
        elif (typed := self._typed.get(id(self._st_dos))) is not None and (
            poisson := kernels.draw_poisson
        ) is not None:
            cnt = np.empty((e, nb), dtype=np.int64)
            poisson(typed, np.full((e, nb), float(acfg.dos_tasks_per_slot)), cnt)
        else:
            cnt = np.stack([g.poisson(acfg.dos_tasks_per_slot, nb) for g in self._st_dos])
        dos[np.arange(e)[:, None], byz] = cnt
        nbr = self._nbr
        nbr_ok = nbr >= 0
        env_id = np.arange(e)[:, None, None] * self.n_id
        nb_rep = np.where(nbr_ok, rep.ravel()[env_id + np.maximum(nbr, 0)], -np.inf)
        best = nbr.reshape(-1, self.k)[self._row_ar, np.argmax(nb_rep, axis=2).ravel()]
        best = best.reshape(e, n)
        att = (dos > 0) & nbr_ok.any(axis=2)
        if not att.any():
            return empty
        ae, ai = np.nonzero(att)
        reps = dos[ae, ai]
        f_env = np.repeat(ae, reps)
        f_prov = np.repeat(self.identity_owner[ae, best[ae, ai]], reps)
        sizes = np.bincount(f_env, minlength=e)
        bits, dens, dl = self._task_draws(self._st_dos, sizes)
        return f_env, f_prov, bits * dens, dl

    # ------------------------------------------------------------------ reputation

    # ------------------------------------------------------------------ the fleets

    def _fly(self, v_xy: np.ndarray) -> np.ndarray:
        """`KinematicFleet.step` of every env (one Ruckig call); (E, N) propulsion energy."""
        cfg = self.scenario.flight
        e, n = self.num_envs, self.n
        v_max = cfg.v_max_mps
        budget = v_max * self.dt
        speed_before = self.speed_mps.copy()
        cmd = np.asarray(v_xy, dtype=float)
        norm = np.hypot(cmd[..., 0], cmd[..., 1])
        if not np.all(np.isfinite(norm)):
            raise ValueError("cmd_vel_enu_mps contains a non-finite value")
        # 1. clamp (a factor of exactly 1 where ‖v‖ ≤ v_max)
        cmd = cmd * np.minimum(1.0, v_max / np.maximum(norm, 1e-300))[..., None]
        prev = self.pos_enu_m
        prev_xy = prev[..., :2]
        vel0, acc0 = self.vel_enu_mps, self.acc_enu_mps2
        moving = (vel0 != 0.0).any() or (acc0 != 0.0).any() or (cmd != 0.0).any()
        if moving:
            p, v, a = self._smoother.step(prev_xy.ravel(), vel0.ravel(), acc0.ravel(), cmd.ravel())
            xy = p.reshape(e, n, 2)
            vel = v.reshape(e, n, 2)
            acc = a.reshape(e, n, 2)
        else:  # every axis at rest with a zero target: Ruckig leaves it where it is
            xy = prev_xy.copy()
            vel = np.zeros((e, n, 2))
            acc = np.zeros((e, n, 2))
        speed = np.hypot(vel[..., 0], vel[..., 1])
        s = np.minimum(1.0, v_max / np.maximum(speed, 1e-300))
        vel = vel * s[..., None]
        acc = acc * s[..., None]
        speed = speed * s
        disp = xy - prev_xy
        step_m = np.hypot(disp[..., 0], disp[..., 1])
        over = step_m.max(axis=1) > budget
        if over.any():
            sc_ = np.minimum(1.0, budget / np.maximum(step_m, 1e-300))
            xy = np.where(over[:, None, None], prev_xy + disp * sc_[..., None], xy)
        hi = np.array([cfg.area_x_m, cfg.area_y_m])
        xy = np.array(xy)  # owned: clipped in place
        edge: np.ndarray = np.asarray(stop_at_area(xy, vel, acc, hi).any(axis=(1, 2)))
        if edge.any():
            speed = np.where(edge[:, None], np.hypot(vel[..., 0], vel[..., 1]), speed)
        cand = prev.copy()
        cand[..., :2] = xy
        held = np.zeros((e, n), dtype=bool)
        # separation: only where some pair can come within d_min (exact guard per env)
        d_min = cfg.d_min_m
        iu, ju = self._iu, self._ju
        c = self._pair_sq  # the squared pair distances at `prev`, as _observe measured them
        step = cand - prev
        # a pair's relative step is at most twice the env's longest step, so an env whose
        # closest pair is farther apart than that bound (inflated by 1e-9, far beyond any
        # rounding) plus d_min cannot have a near pair: the exact test runs on the others only
        longest = np.sqrt(np.einsum("enk,enk->en", step, step).max(axis=1))
        bound = 2.0 * longest * (1.0 + 1e-9) + d_min
        near = c.min(axis=1, initial=np.inf) < (bound * 1.001 + 1e-6) ** 2
        if near.any():
            some = None if near.all() else np.flatnonzero(near)
            st, c_s = (step, c) if some is None else (step[some], c[some])
            dr = np.take(st, iu, axis=1) - np.take(st, ju, axis=1)
            reach = np.sqrt(np.einsum("epk,epk->ep", dr, dr)) + d_min
            exact = (c_s < (reach * 1.001 + 1e-6) ** 2).any(axis=1)
            if some is None:
                near = exact
            else:
                near[some] = exact
        pos = cand
        if near.any():
            pos = cand.copy()
            area = (cfg.area_x_m, cfg.area_y_m)
            for i in np.flatnonzero(near).tolist():
                pos_i, held_i, _ = enforce_separation(prev[i], cand[i], d_min, budget, area)
                pos[i] = pos_i
                held[i] = held_i
            halt(held, vel, acc, speed)
        self.pos_enu_m = pos
        self.vel_enu_mps = vel
        self.acc_enu_mps2 = acc
        self.speed_mps = speed
        self.held = held
        mean_speed = 0.5 * (speed_before + speed)
        return propulsion_power_w(mean_speed, cfg) * self.dt

    # ------------------------------------------------------------------ summary

    def summary(self, i: int | None = None) -> dict[str, Any] | list[dict[str, Any]]:
        """Env i's episode metrics so far (keys as `LacnetEnv.summary`); None: every env's."""
        if i is None:
            return [self._summary(j) for j in range(self.num_envs)]
        return self._summary(i)

    def _summary(self, i: int) -> dict[str, Any]:
        sc = self.scenario
        met = self._m.episode_metrics(i, sc)
        out = met.summary(self.dt)
        rep = self.score[i]
        role = self.role[i]
        out["nodes"] = [
            {
                "id": j,
                "malicious": bool(self.malicious[i, j]),
                "role": ["honest", "byzantine", "selfish"][int(role[j])],
                "reputation": round(float(rep[j]), 6),
            }
            for j in range(self.n)
        ]
        out["chain"] = self.chain_enabled
        if self.chain_enabled:
            out.update(blocks=self.blocks, engine="closed_form")
        out["audit_lies"] = int(self.audit_lies[i])
        return out

    @property
    def blocks(self) -> int:
        """Blocks cut so far in this episode (the same in every env; 0 without the chain)."""
        return 0 if self._closed is None else self._closed.blocks

    # ------------------------------------------------------------------ PettingZoo-style

    def reset(self, seed: int | None = None, options: dict | None = None):
        """`ParallelEnv.reset` with a leading env axis: ({agent: (E, obs_dim)}, infos)."""
        self.reset_arrays(seed)
        return self._obs_dict(), self._info_dict()

    def step(self, actions: dict[str, Any]):
        """`ParallelEnv.step` with a leading env axis: each agent's action is
        {"target": (E,), "control": (E, 4)}; rewards, terminations and truncations are (E,)."""
        e, n = self.num_envs, self.n
        target = np.zeros((e, n), dtype=np.int64)
        control = np.concatenate([np.zeros((e, n, 2)), self._ctrl_high[..., 2:]], axis=2)
        for i, a in enumerate(self.possible_agents):
            act = actions.get(a)
            if act is None:
                continue
            target[:, i] = np.asarray(act["target"]).reshape(e)
            control[:, i] = np.asarray(act["control"], dtype=np.float64).reshape(e, 4)
        rewards = self.step_arrays(target, control)
        done = self.slot >= self.scenario.sim.slots
        obs, infos = self._obs_dict(), self._info_dict()
        rew = {a: rewards[:, i] for i, a in enumerate(self.agents)}
        terms = {a: np.zeros(e, dtype=bool) for a in self.agents}
        truncs = {a: np.full(e, done) for a in self.agents}
        if done:
            self.agents = []
        return obs, rew, terms, truncs, infos

    def _obs_dict(self) -> dict[str, np.ndarray]:
        return {a: self._obs[:, i] for i, a in enumerate(self.agents)}

    def _info_dict(self) -> dict[str, dict]:
        return {
            a: {"action_mask": {"target": self._mask[:, i], "control": None}}
            for i, a in enumerate(self.agents)
        }


class _VecMetrics:
    """`EpisodeMetrics` of E envs as (E,) accumulators."""

    INT = ("slots", "tasks", "ok", "offloaded", "to_malicious", "held", "fake_jobs")
    slots: np.ndarray
    tasks: np.ndarray
    ok: np.ndarray
    offloaded: np.ndarray
    to_malicious: np.ndarray
    held: np.ndarray
    fake_jobs: np.ndarray
    delay_sum: np.ndarray
    task_energy_sum: np.ndarray
    trust_sum: np.ndarray
    system_energy_sum: np.ndarray
    propulsion_sum: np.ndarray
    cycles_done: np.ndarray
    capacity_cycles: np.ndarray
    offered_cycles: np.ndarray
    FLOAT = (
        "delay_sum",
        "task_energy_sum",
        "trust_sum",
        "system_energy_sum",
        "propulsion_sum",
        "cycles_done",
        "capacity_cycles",
        "offered_cycles",
    )

    def __init__(self, e: int, n: int) -> None:
        self.e, self.n = e, n
        for k in self.INT:
            setattr(self, k, np.zeros(e, dtype=np.int64))
        for k in self.FLOAT:
            setattr(self, k, np.zeros(e))
        self.invalid_actions = np.zeros(e, dtype=np.int64)
        self.tasks_by_requester = np.zeros((e, n), dtype=np.int64)
        self.ok_by_requester = np.zeros((e, n), dtype=np.int64)

    def add(
        self, e, te, row, ok, delay, task_e, off, to_mal, trust, e_uav, e_prop, held, fake,
        cycles_done, capacity, offered,
    ) -> None:  # fmt: skip
        n = self.n
        self.slots += 1
        self.tasks_by_requester += np.bincount(row, minlength=e * n).reshape(e, n)
        self.ok_by_requester += np.bincount(row[ok], minlength=e * n).reshape(e, n)
        self.cycles_done += cycles_done
        self.capacity_cycles += capacity
        self.offered_cycles += offered
        self.tasks += np.bincount(te, minlength=e)
        self.ok += np.bincount(te[ok], minlength=e)
        self.delay_sum += np.bincount(te, delay, e)
        self.task_energy_sum += np.bincount(te, task_e, e)
        self.offloaded += np.bincount(te[off], minlength=e)
        self.to_malicious += np.bincount(te[to_mal], minlength=e)
        self.trust_sum += np.bincount(te[off], trust[off], e)
        self.system_energy_sum += e_uav.sum(axis=1)
        self.propulsion_sum += e_prop.sum(axis=1)
        self.held += held
        self.fake_jobs += fake

    def episode_metrics(self, i: int, sc: Scenario) -> EpisodeMetrics:
        m = EpisodeMetrics(self.n, sc.sim.slots, sc.tasks.reliability)
        for k in self.INT:
            setattr(m, k, int(getattr(self, k)[i]))
        for k in self.FLOAT:
            setattr(m, k, float(getattr(self, k)[i]))
        m.invalid_actions = int(self.invalid_actions[i])
        m.tasks_by_requester = self.tasks_by_requester[i].copy()
        m.ok_by_requester = self.ok_by_requester[i].copy()
        return m


def make_vec_env(
    name_or_path: str | Scenario = "baseline",
    num_envs: int = 8,
    seed: int | None = None,
    rng: str = "exact",
    **overrides: Any,
) -> VecLacnetEnv:
    """E envs of a shipped scenario name, a TOML path or a `Scenario`, without the chain
    unless the overrides ask for the closed form (`trust.enabled` is set to false unless an
    override says otherwise; with `trust.engine` other than "closed_form" that is refused)."""
    sc = name_or_path if isinstance(name_or_path, Scenario) else load_scenario(name_or_path)
    overrides = {"trust.enabled": False, **overrides}
    sc = replace(sc, **overrides)
    return VecLacnetEnv(sc, num_envs, seed=seed, rng=rng)


__all__ = ["OBS_BOUND", "RNG_MODES", "VecLacnetEnv", "make_vec_env"]
