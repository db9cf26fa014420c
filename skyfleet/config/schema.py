"""The scenario's schema: one frozen dataclass per subsystem, composed into `Scenario`.

Every field carries its unit in its name or in the docstring line under it. Values are checked
at construction (`__post_init__`) with an error that names the field, the value and what was
expected; the TOML front end (`skyfleet.config.loader`) adds the file name. Nothing here
imports torch, PettingZoo or rerun, nor reads a file.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any


class ScenarioError(ValueError):
    """A scenario value is unknown, mistyped, out of range or inconsistent.

    `str(err)` is one line: ``<file>: <key> = <value>: <what was expected>``.
    """

    def __init__(self, key: str, value: Any, expected: str, source: str = "") -> None:
        self.key, self.value, self.expected, self.source = key, value, expected, source
        super().__init__(self._line())

    def _line(self) -> str:
        where = f"{self.source}: " if self.source else ""
        if self.key:
            return f"{where}{self.key} = {self.value!r}: expected {self.expected}"
        return f"{where}{self.expected}"

    def at(self, source: str, section: str = "") -> ScenarioError:
        key = f"{section}.{self.key}" if section and self.key else self.key
        return ScenarioError(key, self.value, self.expected, source)


def _check(cond: bool, key: str, value: Any, expected: str) -> None:
    if not cond:
        raise ScenarioError(key, value, expected)


def _in(obj: Any, name: str, lo: float, hi: float, *, lo_open: bool = False) -> None:
    v = getattr(obj, name)
    ok = (lo < v if lo_open else lo <= v) and v <= hi and math.isfinite(v)
    lo_s = "(" if lo_open else "["
    _check(ok, name, v, f"a value in {lo_s}{lo}, {hi}]")


def _ordered(obj: Any, lo_name: str, hi_name: str) -> None:
    lo, hi = getattr(obj, lo_name), getattr(obj, hi_name)
    _check(lo <= hi, hi_name, hi, f"a value >= {lo_name} = {lo}")


def _divides(whole_key: str, whole: float, part_key: str, part: float) -> None:
    ratio = whole / part
    _check(
        abs(ratio - round(ratio)) < 1e-9 and round(ratio) >= 1,
        part_key,
        part,
        f"a period that divides {whole_key} = {whole} (ratio {ratio:.6g} is not a whole number)",
    )


@dataclass(frozen=True)
class SimConfig:
    """Time base of the fast path."""

    slot_s: float = 2.5
    """Slot length Δt in seconds (paper: unspecified; see docs/paper-deviations.md)."""
    slots: int = 2000
    """Slots per episode (paper: 2000)."""

    def __post_init__(self) -> None:
        _in(self, "slot_s", 0.0, 3600.0, lo_open=True)
        _in(self, "slots", 1, 10_000_000)


@dataclass(frozen=True)
class FlightConfig:
    """Kinematics, limits and rotary-wing propulsion (Zeng et al. 2019 constants)."""

    area_x_m: float = 2000.0
    """Width of the operating area along x (east), metres."""
    area_y_m: float = 2000.0
    """Depth of the operating area along y (north), metres."""
    altitude_min_m: float = 50.0
    """Lowest quasi-static altitude H_n, metres above ground."""
    altitude_max_m: float = 100.0
    """Highest quasi-static altitude H_n, metres above ground."""
    v_max_mps: float = 25.0
    """Maximum horizontal speed v_max (constraint C1), m/s."""
    a_max_mps2: float = 4.0
    """Per-axis acceleration limit for Ruckig smoothing, m/s² (paper: silent)."""
    j_max_mps3: float = 8.0
    """Per-axis jerk limit for Ruckig smoothing, m/s³ (paper: silent)."""
    d_min_m: float = 50.0
    """Minimum separation between any two aircraft (constraint C2), metres."""
    p0_w: float = 79.86
    """Blade profile power in hover P0, W."""
    pi_w: float = 88.63
    """Induced power in hover P_i, W."""
    u_tip_mps: float = 120.0
    """Rotor blade tip speed U_tip, m/s."""
    v0_mps: float = 4.03
    """Mean rotor induced velocity in hover v0, m/s."""
    d0: float = 0.6
    """Fuselage drag ratio d0, dimensionless."""
    rho_kgpm3: float = 1.225
    """Air density ρ, kg/m³."""
    rotor_solidity: float = 0.05
    """Rotor solidity s, dimensionless."""
    rotor_area_m2: float = 0.503
    """Rotor disc area A, m²."""
    trajectory: str = "velocity"
    """What the horizontal action is (`skyfleet.flight.guidance`): "velocity" — the command
    (v_x, v_y) itself; "orbit" — (speed, radius) of a circle about the aircraft's station."""
    orbit_radius_max_m: float = 100.0
    """Largest orbit radius an "orbit" action may ask for, metres."""
    setpoint_hz: float = 10.0
    """Velocity-setpoint stream rate of the SIL fleet (MavlinkFleet), Hz; must divide the slot."""
    origin_lat_deg: float = 47.397742
    """Geodetic latitude of the area's (0, 0) corner, degrees (for SIL and geodetic output)."""
    origin_lon_deg: float = 8.545594
    """Geodetic longitude of the area's (0, 0) corner, degrees."""
    origin_alt_m: float = 488.0
    """Ground altitude above MSL at the origin, metres."""

    def __post_init__(self) -> None:
        for name in ("area_x_m", "area_y_m"):
            _in(self, name, 0.0, 1e6, lo_open=True)
        _in(self, "altitude_min_m", 0.0, 10_000.0, lo_open=True)
        _in(self, "altitude_max_m", 0.0, 10_000.0, lo_open=True)
        _ordered(self, "altitude_min_m", "altitude_max_m")
        for name in ("v_max_mps", "a_max_mps2", "j_max_mps3", "u_tip_mps", "v0_mps"):
            _in(self, name, 0.0, 1e4, lo_open=True)
        _in(self, "d_min_m", 0.0, 1e5)
        trajectories = ("velocity", "orbit")  # skyfleet.flight.guidance.TRAJECTORIES
        _check(
            self.trajectory in trajectories,
            "trajectory",
            self.trajectory,
            "one of " + ", ".join(f'"{t}"' for t in trajectories),
        )
        _in(self, "orbit_radius_max_m", 0.0, 1e5)
        for name in ("p0_w", "pi_w", "d0", "rho_kgpm3", "rotor_solidity", "rotor_area_m2"):
            _in(self, name, 0.0, 1e6)
        _in(self, "setpoint_hz", 0.0, 1000.0, lo_open=True)
        _in(self, "origin_lat_deg", -90.0, 90.0)
        _in(self, "origin_lon_deg", -180.0, 180.0)
        _in(self, "origin_alt_m", -500.0, 9000.0)


@dataclass(frozen=True)
class CommsConfig:
    """A2G / A2A channel models (probabilistic LoS, shadowing, Rician fading, Shannon rate)."""

    carrier_hz: float = 2.0e9
    """Carrier frequency f_c, Hz (paper: silent)."""
    bandwidth_hz: float = 20.0e6
    """Channel bandwidth B, Hz."""
    p_device_w: float = 0.1
    """Transmit power of a ground device P_m, W."""
    p_tx_max_w: float = 0.1
    """Maximum UAV transmit power P_n^max, W (constraint C4)."""
    p_tx_min_w: float = 0.01
    """Minimum UAV transmit power the continuous action may choose, W."""
    noise_dbm_per_hz: float = -174.0
    """Noise power spectral density N_0, dBm/Hz (noise power is N_0·B)."""
    los_a: float = 9.61
    """Sigmoid LoS parameter a (urban), dimensionless; elevation angle in degrees."""
    los_b: float = 0.16
    """Sigmoid LoS parameter b (urban), 1/degree."""
    eta_los_db: float = 1.0
    """Mean excess loss η_LoS, dB (Al-Hourani urban; paper: silent)."""
    eta_nlos_db: float = 20.0
    """Mean excess loss η_NLoS, dB (Al-Hourani urban; paper: silent)."""
    shadow_los_db: float = 4.0
    """Log-normal shadowing standard deviation on LoS links σ_LoS, dB."""
    shadow_nlos_db: float = 12.0
    """Log-normal shadowing standard deviation on NLoS links σ_NLoS, dB."""
    k_a2a_db: float = 20.0
    """Rician K-factor of A2A LoS links, dB."""
    k_a2g_0deg_db: float = 1.0
    """Rician K-factor of an A2G LoS link at 0° elevation, dB (K grows exponentially in θ)."""
    k_a2g_90deg_db: float = 15.0
    """Rician K-factor of an A2G LoS link at 90° elevation, dB."""
    itu_alpha: float = 0.3
    """ITU-R P.1410 built-up land ratio α (urban), for the A2A LoS probability."""
    itu_beta_per_km2: float = 500.0
    """ITU-R P.1410 building density β (urban), buildings per km²."""
    itu_gamma_m: float = 15.0
    """ITU-R P.1410 building-height Rayleigh scale γ (urban), metres."""
    neighbor_slots: int = 6
    """K: neighbour slots in each agent's observation and discrete action."""
    a2a_range_m: float = 1500.0
    """Aircraft farther apart than this are not offered as neighbours, metres."""

    def __post_init__(self) -> None:
        for name in ("carrier_hz", "bandwidth_hz", "p_device_w", "p_tx_max_w", "p_tx_min_w"):
            _in(self, name, 0.0, 1e12, lo_open=True)
        _ordered(self, "p_tx_min_w", "p_tx_max_w")
        _in(self, "noise_dbm_per_hz", -250.0, 0.0)
        _in(self, "los_a", 0.0, 100.0, lo_open=True)
        _in(self, "los_b", 0.0, 10.0, lo_open=True)
        for name in ("eta_los_db", "eta_nlos_db", "shadow_los_db", "shadow_nlos_db"):
            _in(self, name, 0.0, 100.0)
        for name in ("k_a2a_db", "k_a2g_0deg_db", "k_a2g_90deg_db"):
            _in(self, name, -50.0, 60.0)
        _in(self, "itu_alpha", 0.0, 1.0)
        _in(self, "itu_beta_per_km2", 0.0, 1e5)
        _in(self, "itu_gamma_m", 0.0, 1000.0, lo_open=True)
        _in(self, "neighbor_slots", 1, 64)
        _in(self, "a2a_range_m", 0.0, 1e6, lo_open=True)


@dataclass(frozen=True)
class TaskConfig:
    """Ground task generators, task tuples (D_k, C_k, T_k^max) and on-board computing."""

    n_devices: int = 50
    """Number of ground task generators M."""
    arrival_rate: float = 0.5
    """Mean task arrival rate λ per device, tasks/slot (Poisson)."""
    arrival_spread: float = 0.8
    """Per-device rates ∝ 1 + spread·u, u uniform in [−1, 1], scaled to mean λ; drawn once."""
    hotspots: int = 4
    """Number of ground hotspots (urban demand clusters); 0 places every device uniformly."""
    hotspot_fraction: float = 0.5
    """Share of the devices placed in hotspots (the rest uniform over the area)."""
    hotspot_std_m: float = 150.0
    """Standard deviation of a device's offset from its hotspot centre, metres."""
    data_min_bits: float = 0.5e6
    """Smallest task data size D_k, bits."""
    data_max_bits: float = 2.0e6
    """Largest task data size D_k, bits."""
    density_min_cycles_per_bit: float = 500.0
    """Smallest computation density C_k, CPU cycles/bit."""
    density_max_cycles_per_bit: float = 2500.0
    """Largest computation density C_k, CPU cycles/bit."""
    deadline_min_s: float = 3.5
    """Smallest maximum tolerable latency T_k^max, s (paper: silent)."""
    deadline_max_s: float = 7.5
    """Largest maximum tolerable latency T_k^max, s (paper: silent)."""
    reliability: float = 0.95
    """Completion reliability ε_k of constraint C5, Pr(T_total ≤ T_k^max) ≥ ε_k; measured per
    requester over the episode (`c5_*` metrics), not enforced on the policy."""
    cpu_min_hz: float = 1.0e9
    """Lowest maximum CPU frequency f_n^max drawn for an aircraft, Hz."""
    cpu_max_hz: float = 2.0e9
    """Highest maximum CPU frequency f_n^max drawn for an aircraft, Hz."""
    f_alloc_min_fraction: float = 0.1
    """Lowest CPU frequency the continuous action may allocate, as a fraction of f_n^max."""
    kappa: float = 1.0e-27
    """Effective switched capacitance κ of E = κ f² D C, J/(Hz²·cycle) (paper: silent)."""

    def __post_init__(self) -> None:
        _in(self, "n_devices", 1, 100_000)
        _in(self, "arrival_rate", 0.0, 100.0)
        _in(self, "arrival_spread", 0.0, 1.0)
        _in(self, "reliability", 0.0, 1.0, lo_open=True)
        _in(self, "hotspots", 0, 10_000)
        _in(self, "hotspot_fraction", 0.0, 1.0)
        _in(self, "hotspot_std_m", 0.0, 1e6)
        _in(self, "data_min_bits", 0.0, 1e12, lo_open=True)
        _in(self, "data_max_bits", 0.0, 1e12, lo_open=True)
        _ordered(self, "data_min_bits", "data_max_bits")
        _in(self, "density_min_cycles_per_bit", 0.0, 1e9, lo_open=True)
        _in(self, "density_max_cycles_per_bit", 0.0, 1e9, lo_open=True)
        _ordered(self, "density_min_cycles_per_bit", "density_max_cycles_per_bit")
        _in(self, "deadline_min_s", 0.0, 1e6, lo_open=True)
        _in(self, "deadline_max_s", 0.0, 1e6, lo_open=True)
        _ordered(self, "deadline_min_s", "deadline_max_s")
        _in(self, "cpu_min_hz", 0.0, 1e12, lo_open=True)
        _in(self, "cpu_max_hz", 0.0, 1e12, lo_open=True)
        _ordered(self, "cpu_min_hz", "cpu_max_hz")
        _in(self, "f_alloc_min_fraction", 0.0, 1.0, lo_open=True)
        _in(self, "kappa", 0.0, 1e-20)


@dataclass(frozen=True)
class TrustConfig:
    """Consortium chain, SS-PBFT and the dual-track reputation contract."""

    enabled: bool = True
    """Run with the chain (False: DRL-noBC / w/o-blockchain; reputation is then only measured)."""
    engine: str = "pbft"
    """How the chain is simulated: "pbft" runs the SS-PBFT replicas and ledger (T_BC, E_BC measured
    from the messages sent); "closed_form" charges the paper's Eqs. 15-16 (fast, for training)."""
    block_interval_s: float = 2.0
    """Block interval, s; must divide the slot or be a whole number of slots."""
    tx_size_bytes: int = 256
    """Transaction size budget, bytes."""
    msg_size_bytes: int = 128
    """Consensus message size S_msg, bytes."""
    r_min_bps: float = 1.0e6
    """Minimum consensus rate R_min; below it a message is in outage, bit/s."""
    e_validation_j: float = 0.002
    """Local validation energy E_comp^BC per transaction, J."""
    p_th_shard: float = 0.8
    """A2A LoS probability threshold for grouping two nodes into one shard."""
    shard_f: int = 1
    """Byzantine replicas tolerated per shard f (a shard has at least 3f+1 nodes)."""
    beta_s: float = 0.3
    """Short-term reputation update factor β_s."""
    beta_l: float = 0.05
    """Long-term reputation update factor β_l."""
    fusion_lambda: float = 0.4
    """Weight λ of the short-term track in the fused reputation."""
    r_init: float = 0.5
    """Initial reputation R_init of a new node (paper: silent)."""
    r_penalty: float = 0.5
    """Penalty coefficient R_penalty of a verified malicious act (paper: silent)."""
    checkpoint_blocks: int = 10
    """Checkpoint interval K, blocks."""
    keys: str = "fresh"
    """Where a run's consortium keys (node identities, CA, link keys) come from: "fresh" — the
    OS CSPRNG, new every run (or a key store given by `--keys DIR`); "deterministic-test-keys"
    — derived from the seed, for reproducible tests only: anyone who knows the seed holds
    them, so the commands warn on stderr."""

    def __post_init__(self) -> None:
        _check(
            self.keys in ("fresh", "deterministic-test-keys"),
            "keys",
            self.keys,
            'one of "fresh", "deterministic-test-keys"',
        )
        _check(
            self.engine in ("pbft", "closed_form"),
            "engine",
            self.engine,
            'one of "pbft", "closed_form"',
        )
        _in(self, "block_interval_s", 0.0, 3600.0, lo_open=True)
        _in(self, "tx_size_bytes", 1, 1 << 20)
        _in(self, "msg_size_bytes", 1, 1 << 20)
        _in(self, "r_min_bps", 0.0, 1e12, lo_open=True)
        _in(self, "e_validation_j", 0.0, 1e3)
        _in(self, "p_th_shard", 0.0, 1.0)
        _in(self, "shard_f", 0, 100)
        _in(self, "beta_s", 0.0, 1.0, lo_open=True)
        _in(self, "beta_l", 0.0, 1.0, lo_open=True)
        _check(
            self.beta_l < self.beta_s, "beta_l", self.beta_l, f"a value < beta_s = {self.beta_s}"
        )
        _in(self, "fusion_lambda", 0.0, 1.0, lo_open=True)
        _check(self.fusion_lambda < 1.0, "fusion_lambda", self.fusion_lambda, "a value in (0, 1)")
        _in(self, "r_init", 0.0, 1.0)
        _in(self, "r_penalty", 0.0, 1.0, lo_open=True)
        _in(self, "checkpoint_blocks", 1, 1_000_000)


@dataclass(frozen=True)
class AdversaryConfig:
    """Malicious aircraft: Byzantine (drop, tamper, DoS, Sybil) and rational selfish (free-ride)."""

    byzantine_fraction: float = 0.1
    """Share of aircraft that are Byzantine (rounded to the nearest whole aircraft)."""
    selfish_fraction: float = 0.0
    """Share of aircraft that are rational selfish free-riders."""
    p_drop: float = 0.9
    """Probability that a Byzantine provider drops an accepted task."""
    p_tamper: float = 0.05
    """Probability that a Byzantine provider returns a tampered result with a forged hash."""
    dos_tasks_per_slot: float = 0.5
    """Fake task requests a Byzantine node floods per slot at its best-reputed neighbour."""
    sybil_identities: int = 2
    """Forged identities each Byzantine node presents to its neighbours (admission control
    rejects them when the chain runs)."""
    selfish_cpu_fraction: float = 0.1
    """CPU share of f_n^max a free-rider spends on tasks offloaded to it."""
    on_slots: int = 0
    """On-off attack: slots of misbehaviour per period (0: always on)."""
    off_slots: int = 0
    """On-off attack: slots of honest behaviour per period."""

    def __post_init__(self) -> None:
        _in(self, "byzantine_fraction", 0.0, 1.0)
        _in(self, "selfish_fraction", 0.0, 1.0)
        _check(
            self.byzantine_fraction + self.selfish_fraction <= 1.0,
            "selfish_fraction",
            self.selfish_fraction,
            f"a value <= 1 - byzantine_fraction = {1.0 - self.byzantine_fraction:g}",
        )
        _in(self, "p_drop", 0.0, 1.0)
        _in(self, "p_tamper", 0.0, 1.0)
        _check(
            self.p_drop + self.p_tamper <= 1.0,
            "p_tamper",
            self.p_tamper,
            f"a value <= 1 - p_drop = {1.0 - self.p_drop:g}",
        )
        _in(self, "dos_tasks_per_slot", 0.0, 1000.0)
        _in(self, "sybil_identities", 0, 100)
        _in(self, "selfish_cpu_fraction", 0.0, 1.0, lo_open=True)
        _in(self, "on_slots", 0, 10_000_000)
        _in(self, "off_slots", 0, 10_000_000)


@dataclass(frozen=True)
class RewardConfig:
    """Weights and normalisation of r_i = −(w_D·T + w_E·E) + w_R·Σ R_j a_ijk."""

    w_d: float = 0.4
    """Delay weight w_D."""
    w_e: float = 0.4
    """Energy weight w_E."""
    w_r: float = 0.2
    """Trust-incentive weight w_R."""
    delay_ref_s: float = 7.5
    """Delay normaliser: T enters the reward as seconds / delay_ref_s."""
    energy_ref_j: float = 421.0
    """Energy normaliser: E enters the reward as joules / energy_ref_j (≈ hover power × slot)."""
    fail_delay_factor: float = 2.0
    """A failed task is charged fail_delay_factor × its T_k^max as delay."""

    def __post_init__(self) -> None:
        for name in ("w_d", "w_e", "w_r"):
            _in(self, name, 0.0, 1e3)
        _in(self, "delay_ref_s", 0.0, 1e6, lo_open=True)
        _in(self, "energy_ref_j", 0.0, 1e9, lo_open=True)
        _in(self, "fail_delay_factor", 0.0, 1e3)


MATMUL_PRECISIONS = ("float32", "bfloat16")
"""`BrainConfig.matmul`'s values."""


@dataclass(frozen=True)
class BrainConfig:
    """Hybrid-action MADDPG: the paper's hyper-parameters (Table defaults), then the training
    loop's knobs (schedules, update frequency, sharing, ablations, stabilisers). Every field is
    settable in a scenario's ``[brain]`` section or with ``--set brain.<field>=…``; a
    checkpoint stores the resolved scenario, so a resumed run keeps them."""

    gamma: float = 0.99
    """Discount factor γ."""
    lr_actor: float = 1.0e-4
    """Actor learning rate."""
    lr_critic: float = 1.0e-3
    """Critic learning rate."""
    hidden: tuple[int, ...] = (256, 256, 128)
    """Hidden layer widths of actor and critic MLPs."""
    batch_size: int = 1024
    """Minibatch size S."""
    replay_size: int = 1_000_000
    """Replay buffer capacity, transitions."""
    tau: float = 0.01
    """Polyak factor τ of the target networks."""
    update_every: int = 1
    """Env steps between update rounds (Algorithm 1: 1)."""
    updates_per: int = 1
    """Gradient steps per update round."""
    warmup_steps: int = 1000
    """Env steps of exploration before the first update (and at least one batch)."""
    critic_warmup: int = 0
    """Updates of the critics alone before the actors start to follow them."""
    temp_start: float = 1.0
    """Gumbel-Softmax temperature at episode 0."""
    temp_end: float = 0.5
    """Temperature after `anneal_episodes` (linear in between)."""
    noise_start: float = 0.3
    """Std of the Gaussian exploration noise on the controls u ∈ [−1, 1] at episode 0."""
    noise_end: float = 0.05
    """Noise std after `anneal_episodes`."""
    anneal_episodes: int = 150
    """Episodes of linear annealing of temperature and noise."""
    share_actor: bool = True
    """One actor with a one-hot agent-id input (false: N actors, the paper's layout)."""
    agent_id: bool = True
    """The shared actor reads a one-hot agent id (false: it is one function of the
    observation for every aircraft, so it runs on any fleet size N with the same K)."""
    share_critic: bool = True
    """One centralised critic with an agent-id input (false: N critics)."""
    discrete_only: bool = False
    """Ablation: offloading head only; hover at full power and full CPU."""
    hover: bool = False
    """Velocities held at 0 (no trajectory control); P_tx and f_alloc still learned."""
    team_reward: float = 0.0
    """c in r'_i = (1 − c)·r_i + c·mean_j r_j, the reward the critics learn (0: the paper's
    per-agent r_i; training logs the env's r_i either way)."""
    rep_obs: bool = True
    """Ablation off: reputation features zeroed in the actor's observation."""
    slot_actor: bool = True
    """The discrete head scores each target slot from its features (false: linear head)."""
    slot_critic: bool = True
    """Critics also read the features of the slot each agent chose."""
    logit_reg: float = 1.0e-3
    """Weight of mean(logit²) in the actor loss."""
    gumbel_estimator: str = "st"
    """Gradient estimator of the discrete head: "st" (straight-through Gumbel-Softmax), "rao"
    (Rao-Blackwellised ST, Paulus et al. 2021) or "soft" (relaxed, no straight-through)."""
    twin_critics: bool = False
    """Two critics per agent, TD targets from the smaller (clipped double Q, TD3/MATD3)."""
    target_noise: float = 0.0
    """Std of the clipped noise on the target actors' controls (target-policy smoothing)."""
    target_noise_clip: float = 0.5
    """|noise| bound of the target-policy smoothing."""
    policy_delay: int = 1
    """Critic updates per actor (and Polyak) update."""
    invert_gradients: bool = False
    """Scale the actor's control gradient by the room left to the bound it pushes towards."""
    matmul: str = "float32"
    """Precision of the hidden layers' matmuls in a learner update: "float32", or "bfloat16"
    (CPU autocast; the weights, the Adam state, the output layers and acting stay float32)."""
    compile: bool = False
    """Run the learner update's forward passes (TD targets, the critics' Q, the actor
    objective) through `torch.compile` (inductor: needs a C++ compiler; the first updates
    compile, later ones run the generated kernels; other float rounding than eager)."""
    num_envs: int = 1
    """Episodes run side by side as one batched env (`VecLacnetEnv`, the closed-form chain or
    none) feeding the one replay: the actor acts on all of them in one call, and an update
    round still comes every `update_every` transitions (1: one `LacnetEnv`, an episode at a
    time)."""

    def __post_init__(self) -> None:
        _in(self, "gamma", 0.0, 1.0)
        _check(self.gamma < 1.0, "gamma", self.gamma, "a value in [0, 1)")
        _in(self, "lr_actor", 0.0, 1.0, lo_open=True)
        _in(self, "lr_critic", 0.0, 1.0, lo_open=True)
        _check(
            len(self.hidden) >= 1 and all(isinstance(h, int) and h >= 1 for h in self.hidden),
            "hidden",
            list(self.hidden),
            "a non-empty list of positive integers",
        )
        _in(self, "batch_size", 1, 1 << 20)
        _in(self, "replay_size", 1, 1 << 30)
        _in(self, "tau", 0.0, 1.0, lo_open=True)
        for name in ("update_every", "updates_per", "policy_delay", "anneal_episodes", "num_envs"):
            _in(self, name, 1, 1 << 30)
        for name in ("warmup_steps", "critic_warmup"):
            _in(self, name, 0, 1 << 40)
        for name in ("temp_start", "temp_end"):
            _in(self, name, 0.0, 1.0e3, lo_open=True)
        for name in ("noise_start", "noise_end", "target_noise", "target_noise_clip"):
            _in(self, name, 0.0, 10.0)
        _in(self, "team_reward", 0.0, 1.0)
        _in(self, "logit_reg", 0.0, 1.0e3)
        _check(
            self.matmul in MATMUL_PRECISIONS,
            "matmul",
            self.matmul,
            "one of " + ", ".join(f'"{p}"' for p in MATMUL_PRECISIONS),
        )
        estimators = ("st", "rao", "soft")
        _check(
            self.gumbel_estimator in estimators,
            "gumbel_estimator",
            self.gumbel_estimator,
            "one of " + ", ".join(f'"{e}"' for e in estimators),
        )


@dataclass(frozen=True)
class Scenario:
    """A whole scenario: the fleet size and one config per subsystem."""

    name: str = "baseline"
    """Scenario name (shipped file stem, or the stem of the file it came from)."""
    n_uav: int = 20
    """Number of aircraft N."""
    seed: int = 0
    """Default seed; every run may override it."""
    sim: SimConfig = field(default_factory=SimConfig)
    flight: FlightConfig = field(default_factory=FlightConfig)
    comms: CommsConfig = field(default_factory=CommsConfig)
    tasks: TaskConfig = field(default_factory=TaskConfig)
    trust: TrustConfig = field(default_factory=TrustConfig)
    adversary: AdversaryConfig = field(default_factory=AdversaryConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    brain: BrainConfig = field(default_factory=BrainConfig)

    def __post_init__(self) -> None:
        _in(self, "n_uav", 1, 10_000)
        _in(self, "seed", 0, 2**63 - 1)
        slot = self.sim.slot_s
        # Blocks are cut on the chain's own clock (every block_interval_s of sim time), so the
        # block interval need not divide the slot; the SIL setpoint stream must.
        _divides("sim.slot_s", slot, "flight.setpoint_hz period", 1.0 / self.flight.setpoint_hz)
        if self.trust.enabled:
            need = 3 * self.trust.shard_f + 1
            _check(
                self.n_uav >= need,
                "n_uav",
                self.n_uav,
                f"at least 3f+1 = {need} aircraft for a shard with trust.shard_f = "
                f"{self.trust.shard_f} (or trust.enabled = false)",
            )
        # d_min separation must be achievable inside the area.
        cell = self.flight.d_min_m
        capacity = (self.flight.area_x_m // max(cell, 1e-9) + 1) * (
            self.flight.area_y_m // max(cell, 1e-9) + 1
        )
        _check(
            cell == 0 or capacity >= self.n_uav,
            "n_uav",
            self.n_uav,
            f"at most {int(capacity)} aircraft in the area at d_min = {cell} m",
        )

    @property
    def n_byzantine(self) -> int:
        """Byzantine aircraft: the fraction of N rounded half up (10 % of 5 is 1)."""
        return int(math.floor(self.adversary.byzantine_fraction * self.n_uav + 0.5 + 1e-9))

    @property
    def n_selfish(self) -> int:
        return int(math.floor(self.adversary.selfish_fraction * self.n_uav + 0.5 + 1e-9))


SECTIONS: dict[str, type] = {
    "sim": SimConfig,
    "flight": FlightConfig,
    "comms": CommsConfig,
    "tasks": TaskConfig,
    "trust": TrustConfig,
    "adversary": AdversaryConfig,
    "reward": RewardConfig,
    "brain": BrainConfig,
}
TOP_KEYS = ("name", "n_uav", "seed")


def field_docs(cls: type) -> dict[str, str]:
    """The docstring line under each field (unit and meaning), read from the source."""
    import ast
    import inspect

    tree = ast.parse(inspect.getsource(cls))
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs: dict[str, str] = {}
    for prev, node in zip(body, body[1:], strict=False):
        if (
            isinstance(prev, ast.AnnAssign)
            and isinstance(prev.target, ast.Name)
            and isinstance(node, ast.Expr)
            and isinstance(node.value, ast.Constant)
            and isinstance(node.value.value, str)
        ):
            docs[prev.target.id] = " ".join(node.value.value.split())
    return docs


def replace(sc: Scenario, **changes: Any) -> Scenario:
    """`dataclasses.replace` that also accepts dotted section keys (``tasks.arrival_rate=0.9``)."""
    top: dict[str, Any] = {}
    per_section: dict[str, dict[str, Any]] = {}
    for key, value in changes.items():
        if "." in key or "__" in key:
            section, name = key.replace("__", ".").split(".", 1)
            per_section.setdefault(section, {})[name] = value
        else:
            top[key] = value
    for section, kv in per_section.items():
        if section not in SECTIONS:
            raise ScenarioError(section, None, f"a section ({', '.join(SECTIONS)})")
        try:
            top[section] = dataclasses.replace(getattr(sc, section), **kv)
        except TypeError as err:
            raise ScenarioError(f"{section}", kv, f"known keys ({err})") from None
        except ScenarioError as err:
            raise err.at("", section) from None
    return dataclasses.replace(sc, **top)


__all__ = [
    "SECTIONS",
    "TOP_KEYS",
    "AdversaryConfig",
    "BrainConfig",
    "CommsConfig",
    "FlightConfig",
    "RewardConfig",
    "Scenario",
    "ScenarioError",
    "SimConfig",
    "TaskConfig",
    "TrustConfig",
    "field_docs",
    "replace",
]
