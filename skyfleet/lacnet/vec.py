"""E independent LACNet episodes stepped as (E, N, …) arrays in one call (`VecLacnetEnv`).

What it is: the single env's slot (`skyfleet.lacnet.slot`: the same phase functions, which
take the batch) run on the E episodes at once, for the scenarios without the chain
(`trust.enabled = false`; reputation is still measured by the contract's rating rule, off
chain, as in `NoChain`) or with the closed-form chain (`trust.engine = "closed_form"`, as
`ClosedFormChain`: one chain model of E episodes, whose blocks fall at the same times in all).
`LacnetEnv` is the E = 1 case of the same code.

Two random modes (`rng=`):

- ``"exact"`` (default): every env keeps the single env's own random streams, so env e is
  *identical* to `LacnetEnv(scenario, seed=seed + e)` reset with episode seed + e: the same
  observations, masks, rewards, positions and queues, bit for bit (`tests/test_lacnet_vec.py`).
  The streams are drawn env by env (`lacnet.draws`); everything else runs on the whole batch.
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

from typing import Any

import numpy as np

from skyfleet.comms import channel
from skyfleet.config import Scenario, load_scenario, replace
from skyfleet.flight.guidance import orbit_radius_limit
from skyfleet.flight.kinematics import KinematicFleet
from skyfleet.lacnet import slot as ph
from skyfleet.lacnet.actions import action_mode
from skyfleet.lacnet.adversaries import BYZANTINE
from skyfleet.lacnet.chain import ChainModel, make_chain
from skyfleet.lacnet.draws import SlotDraws
from skyfleet.lacnet.metrics import BatchMetrics
from skyfleet.lacnet.observe import (
    OBS_BOUND,
    STATE_BATCH_FEATURES,
    NeighbourTable,
    ObsLayout,
    Scales,
    global_state,
)
from skyfleet.lacnet.slot import control_bounds
from skyfleet.lacnet.world import Hardware, World

RNG_MODES = ("exact", "batched")


def supports(sc: Scenario) -> bool:
    """The batched env runs `sc`: without the chain, or with the closed form (not pbft)."""
    return not sc.trust.enabled or sc.trust.engine == "closed_form"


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
        actions: str = "hybrid",
    ) -> None:
        """`seed`: env e is `LacnetEnv(scenario, seed=seed + e)` (its hardware drawn from seed
        + e); `hardware_seed`: every env's hardware drawn from that one seed instead (E
        episodes on one set of aircraft and devices, as one `LacnetEnv(seed=hardware_seed)`
        runs them one after another: what the trainer's batched episodes are); `actions`: the
        form of `step`'s actions, as `LacnetEnv`'s (`skyfleet.lacnet.actions`), each agent's
        with a leading env axis (`step_arrays` takes the physical arrays whatever the mode)."""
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
        self.actions = action_mode(actions)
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
        self._capacity = np.array([float(h.cpu_max_hz.sum() * self.dt) for h in hws])
        self.dev_pos = np.stack([h.dev_pos_enu_m for h in hws])
        self.dev_rate = np.stack([h.dev_rate for h in hws])
        self._ctrl_low, self._ctrl_high = control_bounds(sc, self.cpu_min_hz, self.cpu_max_hz)
        self.a2g = channel.A2GChannel(sc.comms)
        self.a2a = channel.A2AChannel(sc.comms)
        self.chain_enabled = bool(sc.trust.enabled)
        """The closed-form chain runs (`lacnet.chain.ClosedFormChain`): reputation is observed
        and rewarded, Sybil identities are refused, an offload pays T_BC and E_BC, and records
        execute at block boundaries."""
        self.noise_w = channel.noise_power_w(sc.comms.noise_dbm_per_hz, sc.comms.bandwidth_hz)
        self.state_dim = n * (len(self.layout.own_names) + len(STATE_BATCH_FEATURES))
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
        self.adv = [w.adversaries for w in worlds]
        self._roles = ph.roles(self.adv)
        self.role = self._roles.role
        self.malicious = self._roles.malicious
        self.identity_owner = np.stack([a.identity_owner for a in self.adv])
        self.n_id = n_id = self.identity_owner.shape[1]
        self._frame = ph.Frame(self.a2a, self.identity_owner, n, self.k)
        if self.rng_mode == "exact":
            self._draws = SlotDraws.exact([w.streams for w in worlds])
        else:
            self._draws = SlotDraws.batched_from(seeds)
        byz = self.role == BYZANTINE
        self.chain: ChainModel = make_chain(sc, n_id, seeds[0], byz[0], num_envs=e)
        pos = np.stack([w.pos_enu_m for w in worlds]).astype(float)
        self.fleet = KinematicFleet(sc.flight, n, self.dt, num_envs=e)
        self.fleet.reset(pos)
        self.station_xy = pos[..., :2].copy()
        """(E, N, 2) each aircraft's station (where it was launched; the centre of its orbits)."""
        self.orbit_limit_m = orbit_radius_limit(self.station_xy, sc.flight.d_min_m)
        """(E, N) the largest orbit radius each aircraft flies (`flight.guidance`)."""
        self._assoc = ph.Association(pos, sc.tasks.n_devices)
        self._task_seq = 0
        # queues, allocations, metrics
        self.slot = 0
        self.busy_until = np.zeros((e, n))
        self.f_alloc = self.cpu_max_hz.copy()
        self._m = BatchMetrics(e, n, sc.sim.slots, sc.tasks.reliability)
        self.agents = list(self.possible_agents)
        self._observe()
        return self._obs

    # ------------------------------------------------------------------ the fleets

    @property
    def pos_enu_m(self) -> np.ndarray:
        """(E, N, 3) positions, m."""
        return self.fleet.pos_enu_m

    @property
    def vel_enu_mps(self) -> np.ndarray:
        """(E, N, 2) horizontal velocities, m/s."""
        return self.fleet.vel_enu_mps

    @property
    def speed_mps(self) -> np.ndarray:
        """(E, N) horizontal speeds, m/s."""
        return self.fleet.speed_mps

    @property
    def held(self) -> np.ndarray:
        """(E, N) aircraft the separation guard held in the last slot."""
        return self.fleet.held

    # ------------------------------------------------------------------ observation

    @property
    def score(self) -> np.ndarray:
        """(E, I) fused reputation per identity (measured off chain)."""
        return self.chain.scores

    @property
    def audit_lies(self) -> np.ndarray:
        """(E,) verified commitment lies applied per env (the contract's `totals.lies`)."""
        return self.chain.audit_lies  # type: ignore[attr-defined]

    def _observe(self) -> None:
        sc, e, n, k = self.scenario, self.num_envs, self.n, self.k
        chain = self.chain
        v = ph.look(
            self._frame, sc, self.a2a, self.a2g, self._assoc, self.layout, self.scales,
            self.fleet.pos_enu_m, self.fleet.vel_enu_mps, self.dev_pos, self.dev_rate,
            self.cpu_max_hz, np.maximum(self.busy_until - self.slot * self.dt, 0.0),
            self.f_alloc, chain.scores if chain.enabled else None, chain.admits_sybils,
            self.noise_w, self._draws,
        )  # fmt: skip
        self._view = v
        self._table, self._nbr = v.table, v.nbr
        self._obs = v.obs.reshape(e, n, -1)
        self._mask = v.mask.reshape(e, n, k + 1)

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
        """Advance every env one slot (`LacnetEnv.step_arrays` of each: the same phases).
        target (E, N) in 0..K; control (E, N, 4). Returns the rewards (E, N)."""
        e, n = self.num_envs, self.n
        r = ph.step(
            self._frame, self.scenario, self._roles, self.chain, self.fleet, self._m,
            self._draws, self._view, self._ctrl_low, self._ctrl_high, self.busy_until,
            self.cpu_max_hz.ravel(), self.station_xy, self.orbit_limit_m, self._capacity,
            self.noise_w, self.slot, self._task_seq, target, control,
        )  # fmt: skip
        self._task_seq = r.task_seq
        self.f_alloc = r.decision.f_alloc_hz.reshape(e, n)
        self.busy_until = r.served.busy_until_s
        self.slot += 1
        self._observe()
        return r.reward.reward.reshape(e, n)

    # ------------------------------------------------------------------ summary

    def summary(self, i: int | None = None) -> dict[str, Any] | list[dict[str, Any]]:
        """Env i's episode metrics so far (keys as `LacnetEnv.summary`); None: every env's."""
        if i is None:
            return [self._summary(j) for j in range(self.num_envs)]
        return self._summary(i)

    def _summary(self, i: int) -> dict[str, Any]:
        out = self._m.episode(i).summary(self.dt)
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
        out.update(self.chain.stats(i))
        return out

    @property
    def blocks(self) -> int:
        """Blocks cut so far in this episode (the same in every env; 0 without the chain)."""
        return int(getattr(self.chain, "blocks", 0))

    # ------------------------------------------------------------------ PettingZoo-style

    def reset(self, seed: int | None = None, options: dict | None = None):
        """`ParallelEnv.reset` with a leading env axis: ({agent: (E, obs_dim)}, infos)."""
        self.reset_arrays(seed)
        return self._obs_dict(), self._info_dict()

    def step(self, actions: dict[str, Any]):
        """`ParallelEnv.step` with a leading env axis: each agent's action is its mode's with
        a leading env axis (hybrid: {"target": (E,), "control": (E, 4)}; discrete: (E,);
        continuous: (E, K+1+4)); rewards, terminations and truncations are (E,)."""
        e = self.num_envs
        rewards = self.step_arrays(*self.actions.decode(self, actions))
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
        key, mode = self.actions.mask_key, self.actions
        return {a: {key: mode.mask(self._mask[:, i])} for i, a in enumerate(self.agents)}


def make_vec_env(
    name_or_path: str | Scenario = "baseline",
    num_envs: int = 8,
    seed: int | None = None,
    rng: str = "exact",
    actions: str = "hybrid",
    **overrides: Any,
) -> VecLacnetEnv:
    """E envs of a shipped scenario name, a TOML path or a `Scenario`, without the chain
    unless the overrides ask for the closed form (`trust.enabled` is set to false unless an
    override says otherwise; with `trust.engine` other than "closed_form" that is refused)."""
    sc = name_or_path if isinstance(name_or_path, Scenario) else load_scenario(name_or_path)
    overrides = {"trust.enabled": False, **overrides}
    sc = replace(sc, **overrides)
    return VecLacnetEnv(sc, num_envs, seed=seed, rng=rng, actions=actions)


__all__ = ["OBS_BOUND", "RNG_MODES", "VecLacnetEnv", "make_vec_env"]
