"""A2G and A2A channel models of the paper's Sec. III-B and the outage/consensus energy of III-D.

Everything here is plain broadcasting numpy (plus scipy's ncx2 for the Marcum Q-function),
except the per-slot link draws of the A2G and A2A channels, each one loop over the links
compiled by numba (`a2g_links`, `a2a_links`; `SKYFLEET_JIT=0` runs them as Python).
Angles are in degrees where the name says ``_deg``; powers are linear watts (``_w``) unless the
name says ``_db``/``_dbm``; gains ``_lin`` are linear power ratios (|h|², not amplitudes).
Positions are ENU metres (x east, y north, z up). Random numbers come only from the
`numpy.random.Generator` passed in.

Models (and where the paper leaves them open, see docs/paper-deviations.md ("flight" and "comms")):

* A2G LoS probability: the sigmoid of Al-Hourani et al. 2014 / Gapeyenko et al. 2021 (Eq. 2)
  with the elevation angle in degrees.
* Mean path loss: free-space loss plus a per-state excess loss η (Eq. 4); the expected loss is
  the P_LoS-weighted average (Eq. 3). Per slot each link draws its LoS/NLoS state, that state's
  log-normal shadowing (Eq. 6) and small-scale fading (Eq. 8).
* A2G Rician K-factor: K(θ) = k1·exp(k2·θ) (Azari et al., "Ultra reliable UAV communication
  using altitude and cooperation diversity", IEEE Trans. Commun. 2018), pinned by K(0°), K(90°).
* A2A LoS probability: ITU-R P.1410 building model for two elevated terminals.
* Outage: the Rician closed form with the first-order Marcum Q-function (Eq. 15, Goldsmith 2005);
  consensus transmission energy with expected retransmissions (Eq. 16).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import special

from skyfleet.config import CommsConfig
from skyfleet.jit import compiled

SPEED_OF_LIGHT_MPS = 299_792_458.0
"""Speed of light c, m/s."""

_FSPL_CONST_DB = 20.0 * math.log10(4.0 * math.pi / SPEED_OF_LIGHT_MPS)
_NEG_DB_TO_LN = -math.log(10.0) / 10.0  # 10^(-x/10) = exp(_NEG_DB_TO_LN * x)

FloatArray = NDArray[np.float64]


# --------------------------------------------------------------------------- geometry


def elevation_deg(horizontal_m: ArrayLike, height_m: ArrayLike) -> FloatArray:
    """Elevation angle θ = arctan(H / r) of Eq. 1, degrees in [0, 90] for H ≥ 0.

    ``horizontal_m`` is the ground-plane distance r, ``height_m`` the height difference H.
    r = 0 gives 90° (straight above).
    """
    return np.degrees(np.arctan2(np.asarray(height_m, float), np.asarray(horizontal_m, float)))


# --------------------------------------------------------------------------- A2G path loss


def a2g_los_probability(elev_deg: ArrayLike, a: float, b: float) -> FloatArray:
    """Eq. 2: P_LoS(θ) = 1 / (1 + a·exp(−b(θ − a))), θ in degrees (urban: a = 9.61, b = 0.16)."""
    theta = np.asarray(elev_deg, float)
    return 1.0 / (1.0 + a * np.exp(-b * (theta - a)))


def fspl_db(d_m: ArrayLike, fc_hz: float) -> FloatArray:
    """Free-space path loss 20·log10(d) + 20·log10(f_c) + 20·log10(4π/c), dB (d in metres)."""
    return 20.0 * np.log10(np.asarray(d_m, float)) + 20.0 * math.log10(fc_hz) + _FSPL_CONST_DB


def mean_path_loss_db(d_m: ArrayLike, fc_hz: float, eta_db: ArrayLike) -> FloatArray:
    """Eq. 4: mean path loss of one link state, FSPL + η_{LoS/NLoS}, dB."""
    return fspl_db(d_m, fc_hz) + np.asarray(eta_db, float)


def expected_path_loss_db(
    d_m: ArrayLike, fc_hz: float, p_los: ArrayLike, eta_los_db: float, eta_nlos_db: float
) -> FloatArray:
    """Eq. 3: P_LoS·PL_LoS + (1 − P_LoS)·PL_NLoS on the mean losses of Eq. 4, dB."""
    p = np.asarray(p_los, float)
    return fspl_db(d_m, fc_hz) + p * eta_los_db + (1.0 - p) * eta_nlos_db


def db_to_lin(x_db: ArrayLike) -> FloatArray:
    """Power ratio from decibels, 10^(x/10)."""
    return np.power(10.0, np.asarray(x_db, float) / 10.0)


def lin_to_db(x_lin: ArrayLike) -> FloatArray:
    """Decibels from a power ratio, 10·log10(x)."""
    return 10.0 * np.log10(np.asarray(x_lin, float))


# --------------------------------------------------------------------------- fading


def a2g_k_factor_lin(elev_deg: ArrayLike, k0_db: float, k90_db: float) -> FloatArray:
    """Elevation-dependent Rician K of an A2G LoS link, linear.

    K(θ) = k1·exp(k2·θ) with k1 = K(0°) and k2 = ln(K(90°)/K(0°)) / 90°, so that K is exponential
    in θ between the two end points (Azari, Rosas, Chen, Pollin, "Ultra reliable UAV communication
    using altitude and cooperation diversity", IEEE Trans. Commun. 66(1), 2018, Eq. 4; there θ is
    in radians and K(π/2) pins k2 — the same curve). θ is clipped to [0°, 90°].
    """
    k0 = 10.0 ** (k0_db / 10.0)
    k2 = math.log(10.0 ** ((k90_db - k0_db) / 10.0)) / 90.0
    theta = np.minimum(np.maximum(np.asarray(elev_deg, float), 0.0), 90.0)  # (np.clip: slower)
    return k0 * np.exp(k2 * theta)


def rician_from_polar(k_lin: ArrayLike, e: FloatArray, cos_phi: FloatArray) -> FloatArray:
    """|α|² for unit-mean Rician fading, from E ~ Exp(1) and cos φ with φ ~ U(0, 2π).

    With X = √(2E)·cos φ and Y = √(2E)·sin φ (Box–Muller, so X, Y are iid N(0, 1)),
    |√(K/(K+1)) + √(1/(2(K+1)))·(X + jY)|² = (K + E + 2√(K·E)·cos φ) / (K + 1).
    Drawing (E, φ) costs less than two normals and is exact.
    """
    k = np.asarray(k_lin, float)
    return (k + e + 2.0 * np.sqrt(k * e) * cos_phi) / (k + 1.0)


def rician_power_gain(
    k_lin: ArrayLike, rng: np.random.Generator, size: int | tuple[int, ...] | None = None
) -> FloatArray:
    """Samples of the small-scale power gain |α|² with E|α|² = 1 and Rician factor K (linear).

    α = √(K/(K+1)) + √(1/(2(K+1)))·(X + jY), X, Y ~ N(0, 1); K = 0 gives Rayleigh fading
    (|α|² exponential with mean 1). ``k_lin`` broadcasts against ``size`` (default: its shape).
    Drawn in polar form (see `rician_from_polar`).
    """
    k = np.asarray(k_lin, float)
    if np.any(k < 0) or not np.all(np.isfinite(k)):
        raise ValueError(f"Rician K must be finite and >= 0 (linear), got min {k.min()!r}")
    if size is None:
        shape: tuple[int, ...] = k.shape
    else:
        shape = (size,) if isinstance(size, int | np.integer) else tuple(size)
    out_shape = np.broadcast_shapes(shape, k.shape)
    e = rng.standard_exponential(out_shape)
    cos_phi = np.cos((2.0 * math.pi) * rng.random(out_shape))
    return rician_from_polar(k, e, cos_phi)


# --------------------------------------------------------------------------- rate


def noise_power_w(n0_dbm_per_hz: float, bw_hz: float) -> float:
    """Noise power N0·B, W, from the PSD N0 in dBm/Hz (−174 dBm/Hz · 20 MHz ≈ 7.96e−14 W)."""
    return 10.0 ** ((n0_dbm_per_hz - 30.0) / 10.0) * bw_hz


def shannon_rate_bps(
    bw_hz: ArrayLike, p_w: ArrayLike, gain_lin: ArrayLike, noise_w: ArrayLike
) -> FloatArray:
    """Eq. 7: B·log2(1 + P·|h|²/(N0·B)), bit/s."""
    snr = np.asarray(p_w, float) * np.asarray(gain_lin, float) / np.asarray(noise_w, float)
    return np.asarray(bw_hz, float) * np.log2(1.0 + snr)


# --------------------------------------------------------------------------- A2A LoS (ITU-R P.1410)


def a2a_los_probability(
    horizontal_m: ArrayLike,
    h1_m: ArrayLike,
    h2_m: ArrayLike,
    alpha: float,
    beta_per_km2: float,
    gamma_m: float,
) -> FloatArray:
    """LoS probability between two elevated terminals, ITU-R P.1410 building model.

    Buildings cover a fraction α of the land at β buildings/km² with Rayleigh-distributed heights
    (scale γ). A ground path of r km crosses n_b = floor(r·√(αβ)) buildings; building i sits at
    the fraction (i + ½)/n_b of the way, where the ray is at height
    h_i = h1 + (h2 − h1)·(i + ½)/n_b, and it clears the building with probability
    1 − exp(−h_i²/(2γ²)). P_LoS is the product over the buildings (1 when n_b = 0).
    Broadcasts over its array arguments (pairs of terminals).
    """
    r_km = np.asarray(horizontal_m, float) / 1000.0
    h1 = np.asarray(h1_m, float)
    h2 = np.asarray(h2_m, float)
    r_km, h1, h2 = np.broadcast_arrays(r_km, h1, h2)
    n_b = np.floor(r_km * math.sqrt(alpha * beta_per_km2)).astype(np.int64)
    n_max = int(n_b.max()) if n_b.size else 0
    if n_max == 0:
        return np.ones(r_km.shape)
    i = np.arange(n_max, dtype=float)  # building index, last axis
    nb = np.maximum(n_b, 1)[..., None].astype(float)
    frac = (i + 0.5) / nb
    h_ray = h1[..., None] + (h2 - h1)[..., None] * frac
    clear = 1.0 - np.exp(-(h_ray * h_ray) / (2.0 * gamma_m * gamma_m))
    clear = np.where(i < n_b[..., None], clear, 1.0)
    return np.prod(clear, axis=-1)


# --------------------------------------------------------------------------- Doppler


def max_doppler_hz(v_rel_mps: ArrayLike, fc_hz: float) -> FloatArray:
    """Maximum Doppler shift f_d = v_r·f_c/c, Hz."""
    return np.asarray(v_rel_mps, float) * fc_hz / SPEED_OF_LIGHT_MPS


def coherence_time_s(fd_hz: ArrayLike) -> FloatArray:
    """Coherence time T_c ≈ 9/(16π·f_d), s (infinite for f_d = 0)."""
    fd = np.asarray(fd_hz, float)
    with np.errstate(divide="ignore"):
        return 9.0 / (16.0 * math.pi * fd)


# ------------------------------------------------------------------ outage and consensus energy


def snr_threshold(r_min_bps: ArrayLike, bw_hz: ArrayLike) -> FloatArray:
    """γ_th = 2^(R_min/B) − 1, linear."""
    return np.exp2(np.asarray(r_min_bps, float) / np.asarray(bw_hz, float)) - 1.0


def marcum_q1(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """First-order Marcum Q-function Q1(a, b) = P(X > b²), X ~ ncx2(2 dof, nc = a²), exact."""
    from scipy import stats  # here: importing scipy.stats costs every process ≈ 0.5 s of CPU

    a_ = np.asarray(a, float)
    b_ = np.asarray(b, float)
    return np.asarray(stats.ncx2.sf(b_ * b_, 2, a_ * a_), float)


def outage_probability(
    k_lin: ArrayLike, snr_mean_lin: ArrayLike, snr_th_lin: ArrayLike
) -> FloatArray:
    """Eq. 15: P_out = 1 − Q1(√(2K), √(2(K+1)·γ_th/γ̄)) for Rician fading with mean SNR γ̄.

    Evaluated as the ncx2 CDF (= 1 − Q1) so that small outage probabilities keep their precision.
    γ̄ = 0 gives P_out = 1; γ_th = 0 gives 0.
    """
    k = np.asarray(k_lin, float)
    g = np.asarray(snr_mean_lin, float)
    th = np.asarray(snr_th_lin, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        x = 2.0 * (k + 1.0) * th / g  # b²
    x = np.where(g > 0, x, np.inf)
    x = np.where(th > 0, x, 0.0)
    # chndtr is the ncx2 CDF ufunc behind stats.ncx2.cdf, without the distribution overhead.
    out = special.chndtr(np.minimum(x, 1e300), 2.0, 2.0 * k)
    return np.asarray(np.clip(out, 0.0, 1.0), float)


def expected_attempts(p_out: ArrayLike) -> FloatArray:
    """Expected transmission attempts until success, 1/(1 − P_out) (infinite at P_out = 1)."""
    p = np.asarray(p_out, float)
    with np.errstate(divide="ignore"):
        return 1.0 / (1.0 - p)


def consensus_tx_energy_j(
    n_shard: ArrayLike,
    p_tx_w: ArrayLike,
    s_msg_bits: ArrayLike,
    rate_bps: ArrayLike,
    p_out: ArrayLike,
) -> FloatArray:
    """Eq. 16: E_trans^BC = N_s·P·(S_msg/R)/(1 − P_out), J (infinite at R = 0 or P_out = 1)."""
    r = np.asarray(rate_bps, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        airtime = np.asarray(s_msg_bits, float) / r
        e = (
            np.asarray(n_shard, float)
            * np.asarray(p_tx_w, float)
            * airtime
            * expected_attempts(p_out)
        )
    return np.where(r > 0, e, np.inf)


# --------------------------------------------------------------------------- A2G channel


def _a2g_links(
    dist: FloatArray,
    elev: FloatArray,
    u_los: FloatArray,
    u_phase: FloatArray,
    e: FloatArray,
    z: FloatArray,
    model: FloatArray,
    out: FloatArray,
) -> None:
    """Eqs. 2-8 link by link (L,): the LoS state drawn from `u_los` < P_LoS(θ), that state's
    excess loss and shadowing (`z` N(0, 1) scaled by σ, dB), Rician fading of K(θ) in LoS
    (Rayleigh in NLoS) from `e` ~ Exp(1) and the phase 2π·`u_phase` (`rician_from_polar`);
    `out` (4, L): instantaneous gain, LoS (1.0 / 0.0), P_LoS, mean gain (Eq. 3).
    `model`: `A2GChannel._model`. The same formulas as `a2g_los_probability`,
    `a2g_k_factor_lin` and `rician_from_polar`, written per link so that numba makes one loop
    of them (`a2g_links`)."""
    a, b, fs, eta_n, d_eta = model[0], model[1], model[2], model[3], model[4]
    sh_n, d_sig, k0, k2 = model[5], model[6], model[7], model[8]
    for i in range(dist.size):
        th = elev[i]
        p_los = 1.0 / (1.0 + a * math.exp(-b * (th - a)))
        fs_gain = fs / max(dist[i] * dist[i], 1e-6)
        losf = 1.0 if u_los[i] < p_los else 0.0
        excess_db = (eta_n + d_eta * losf) + (sh_n + d_sig * losf) * z[i]
        k = losf * (k0 * math.exp(k2 * min(max(th, 0.0), 90.0)))
        ei = e[i]
        cos_phi = math.cos((2.0 * math.pi) * u_phase[i])
        fading = (k + ei + 2.0 * math.sqrt(k * ei) * cos_phi) / (k + 1.0)
        out[0, i] = fs_gain * math.exp(_NEG_DB_TO_LN * excess_db) * fading
        out[1, i] = losf
        out[2, i] = p_los
        out[3, i] = fs_gain * math.exp(_NEG_DB_TO_LN * (eta_n + d_eta * p_los))


a2g_links = compiled(_a2g_links)
"""`_a2g_links` compiled (numba), or the Python loop itself where `SKYFLEET_JIT=0`."""


def _link_geometry(uav: FloatArray, dev: FloatArray) -> tuple:
    """3-D and horizontal distances and height differences of the L links, aircraft row l with
    device row l (both (L, 3)); the elevation's arctangent is left to numpy (`pair_geometry`)."""
    n = uav.shape[0]
    dist, horiz, dz = np.empty(n), np.empty(n), np.empty(n)
    for i in range(n):
        dx, dy, h = uav[i, 0] - dev[i, 0], uav[i, 1] - dev[i, 1], uav[i, 2] - dev[i, 2]
        r2 = dx * dx + dy * dy
        horiz[i] = math.sqrt(r2)
        dist[i] = math.sqrt(r2 + h * h)
        dz[i] = h
    return dist, horiz, dz


link_geometry = compiled(_link_geometry)
"""`_link_geometry` compiled (numba), or the Python loop itself where `SKYFLEET_JIT=0`."""


class A2GSample(NamedTuple):
    """One slot's A2G channel between N aircraft and M ground devices (all arrays (N, M))."""

    gain_lin: FloatArray
    """Instantaneous power gain |h|² = 10^(−PL/10)·|α|² (Eq. 8), with shadowing and fading."""
    los: NDArray[np.bool_]
    """Link state drawn this slot (True: LoS)."""
    elev_deg: FloatArray
    """Elevation angle θ of Eq. 1, degrees."""
    p_los: FloatArray
    """LoS probability of Eq. 2."""
    dist_m: FloatArray
    """3-D distance d of Eq. 5, metres."""
    mean_gain_lin: FloatArray
    """10^(−PL/10) with PL the expected path loss of Eq. 3 (no shadowing, no fading)."""


class A2GChannel:
    """Probabilistic LoS/NLoS A2G channel of Sec. III-B, sampled once per slot. It calls the
    module's own formula functions (P_LoS, K(θ), the Shannon rate), so the functions the tests
    check are the ones the simulator runs."""

    def __init__(self, cfg: CommsConfig) -> None:
        self.cfg = cfg
        self.noise_w = noise_power_w(cfg.noise_dbm_per_hz, cfg.bandwidth_hz)
        """Noise power N0·B, W."""
        self._fs_gain = 10.0 ** (-(20.0 * math.log10(cfg.carrier_hz) + _FSPL_CONST_DB) / 10.0)
        self._d_eta = cfg.eta_los_db - cfg.eta_nlos_db
        self._d_sigma = cfg.shadow_los_db - cfg.shadow_nlos_db
        k0 = 10.0 ** (cfg.k_a2g_0deg_db / 10.0)
        k2 = math.log(10.0 ** ((cfg.k_a2g_90deg_db - cfg.k_a2g_0deg_db) / 10.0)) / 90.0
        self._model = np.array(
            [
                *(cfg.los_a, cfg.los_b, self._fs_gain, cfg.eta_nlos_db, self._d_eta),
                *(cfg.shadow_nlos_db, self._d_sigma, k0, k2),
            ]
        )
        """`a2g_links`' constants: Eq. 2's a, b; the free-space gain at 1 m; η_NLoS, η_LoS −
        η_NLoS, σ_NLoS, σ_LoS − σ_NLoS (dB); K(θ) = k0·exp(k2·θ) (`a2g_k_factor_lin`)."""

    def geometry(
        self, uav_pos_enu_m: ArrayLike, dev_pos_enu_m: ArrayLike
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(horizontal distance, 3-D distance, elevation in degrees), each (N, M)."""
        uav = np.asarray(uav_pos_enu_m, float)
        dev = np.asarray(dev_pos_enu_m, float)
        if uav.ndim != 2 or uav.shape[1] != 3:
            raise ValueError(f"uav_pos_enu_m must be (N, 3), got {uav.shape}")
        if dev.ndim != 2 or dev.shape[1] not in (2, 3):
            raise ValueError(f"dev_pos_enu_m must be (M, 2) or (M, 3), got {dev.shape}")
        dx = uav[:, None, 0] - dev[None, :, 0]
        dy = uav[:, None, 1] - dev[None, :, 1]
        dz = uav[:, None, 2] - (dev[None, :, 2] if dev.shape[1] == 3 else 0.0)
        r2 = dx * dx + dy * dy
        horiz = np.sqrt(r2)
        dist = np.sqrt(r2 + dz * dz)
        elev = np.degrees(np.arctan2(dz, horiz))
        return horiz, dist, elev

    def sample(
        self, uav_pos_enu_m: ArrayLike, dev_pos_enu_m: ArrayLike, rng: np.random.Generator
    ) -> A2GSample:
        """Draw one slot: LoS state, shadowing and fading for every (aircraft, device) link."""
        _, dist, elev = self.geometry(uav_pos_enu_m, dev_pos_enu_m)
        return self._draw(dist, elev, rng)

    def sample_pairs(
        self, uav_pos_enu_m: ArrayLike, dev_pos_enu_m: ArrayLike, rng: np.random.Generator
    ) -> A2GSample:
        """Draw one slot for L given links: aircraft row l with device row l (both (L, 3));
        every field of the result has shape (L,). Same model as `sample`."""
        uav = np.asarray(uav_pos_enu_m, float)
        dev = np.asarray(dev_pos_enu_m, float)
        if uav.shape != dev.shape or uav.ndim != 2 or uav.shape[1] != 3:
            raise ValueError(f"expected two (L, 3) arrays, got {uav.shape} and {dev.shape}")
        return self._draw(*self.pair_geometry(uav, dev), rng)

    def mean_gain_lin(self, uav_pos_enu_m: ArrayLike, dev_pos_enu_m: ArrayLike) -> FloatArray:
        """10^(−PL/10) with PL the expected path loss of Eq. 3, (N, M); no randomness."""
        _, dist, elev = self.geometry(uav_pos_enu_m, dev_pos_enu_m)
        return self.mean_gain_at(dist, elev)

    def mean_gain_fleets(self, uav_pos_enu_m: ArrayLike, dev_pos_enu_m: ArrayLike) -> FloatArray:
        """`mean_gain_lin` of L fleets (L, N, 3), each to one device (L, 3): (L, N)."""
        uav = np.asarray(uav_pos_enu_m, float)
        dev = np.asarray(dev_pos_enu_m, float)
        dx = uav[:, :, 0] - dev[:, None, 0]
        dy = uav[:, :, 1] - dev[:, None, 1]
        dz = uav[:, :, 2] - dev[:, None, 2]
        r2 = dx * dx + dy * dy
        horiz = np.sqrt(r2)
        dist = np.sqrt(r2 + dz * dz)
        return self.mean_gain_at(dist, np.degrees(np.arctan2(dz, horiz)))

    def mean_gain_at(self, dist_m: FloatArray, elev_deg: FloatArray) -> FloatArray:
        """10^(−PL/10) of Eq. 3 at 3-D distances and elevations of any shape."""
        cfg = self.cfg
        p_los = a2g_los_probability(elev_deg, cfg.los_a, cfg.los_b)
        fs_gain = self._fs_gain / np.maximum(dist_m * dist_m, 1e-6)
        return fs_gain * np.exp(_NEG_DB_TO_LN * (cfg.eta_nlos_db + self._d_eta * p_los))

    @staticmethod
    def pair_geometry(
        uav_pos_enu_m: FloatArray, dev_pos_enu_m: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """(3-D distance, elevation in degrees) of L links, aircraft row l with device row l
        (both (L, 3))."""
        dist, horiz, dz = link_geometry(uav_pos_enu_m, dev_pos_enu_m)
        return dist, np.degrees(np.arctan2(dz, horiz))

    def _draw(self, dist: FloatArray, elev: FloatArray, rng: np.random.Generator) -> A2GSample:
        shape = dist.shape
        uni = rng.random((2, *shape))
        e = rng.standard_exponential(shape)
        z = rng.standard_normal(shape)
        return self.sample_from_draws(dist, elev, uni, e, z)

    def sample_from_draws(
        self, dist: FloatArray, elev: FloatArray, uni: FloatArray, e: FloatArray, z: FloatArray
    ) -> A2GSample:
        """The links at 3-D distances `dist` and elevations `elev` (any shape S) from given
        draws: uniforms (2, *S) (LoS state, fading phase), Exp(1) and N(0, 1) (S) — what
        `sample` draws from its generator, in that order; for callers that draw them
        elsewhere (several episodes' streams at once). One compiled loop over the links
        (`a2g_links`)."""
        shape = dist.shape
        out = np.empty((4, dist.size))
        a2g_links(
            dist.ravel(), elev.ravel(), uni[0].ravel(), uni[1].ravel(), e.ravel(), z.ravel(),
            self._model, out,
        )  # fmt: skip
        if len(shape) != 1:
            out = out.reshape(4, *shape)
        return A2GSample(out[0], out[1] > 0.5, elev, out[2], dist, out[3])

    def rate_bps(self, sample: A2GSample, p_tx_w: ArrayLike | None = None) -> FloatArray:
        """Shannon rate (Eq. 7) of every link, bit/s, (N, M).

        ``p_tx_w`` broadcasts against (N, M) (e.g. (M,) device powers, or a scalar); default is
        the ground-device power P_m of the config.
        """
        p = self.cfg.p_device_w if p_tx_w is None else np.asarray(p_tx_w, float)
        return shannon_rate_bps(self.cfg.bandwidth_hz, p, sample.gain_lin, self.noise_w)


# --------------------------------------------------------------------------- A2A channel


def _a2a_links(
    pos: FloatArray,
    iu: NDArray[np.intp],
    ju: NDArray[np.intp],
    e: FloatArray,
    cos_phi: FloatArray,
    k: float,
    mean_gain_1m: float,
    range_m: float,
    sq: FloatArray,
    out: FloatArray,
) -> None:
    """`A2AChannel.pair_links` pair by pair: squared distance, mean gain (free space + η_LoS
    at 1 m over d², `A2AChannel.mean_gain_lin`), Rician(K) fading from (`e`, `cos_phi`)
    (`rician_from_polar`), the distance within `range_m`; written per pair so that numba makes
    one loop of them (`a2a_links`)."""
    for f in range(pos.shape[0]):
        out[0, f, 0] = 0.0
        out[1, f, 0] = 0.0
        out[2, f, 0] = math.inf
        for p in range(iu.size):
            i, j = iu[p], ju[p]
            dx = pos[f, i, 0] - pos[f, j, 0]
            dy = pos[f, i, 1] - pos[f, j, 1]
            dz = pos[f, i, 2] - pos[f, j, 2]
            s = dx * dx + dy * dy + dz * dz
            d = math.sqrt(s)
            mean = mean_gain_1m / max(d * d, 1e-6)
            ep = e[f, p]
            fading = (k + ep + 2.0 * math.sqrt(k * ep) * cos_phi[f, p]) / (k + 1.0)
            sq[f, p] = s
            out[0, f, p + 1] = mean * fading
            out[1, f, p + 1] = mean
            out[2, f, p + 1] = math.inf if d > range_m else d


a2a_links = compiled(_a2a_links)
"""`_a2a_links` compiled (numba), or the Python loop itself where `SKYFLEET_JIT=0`."""


class A2ASample(NamedTuple):
    """One slot's A2A channel between N aircraft (all arrays (N, N), symmetric, diagonal 0)."""

    gain_lin: FloatArray
    """Instantaneous power gain: free-space mean loss + η_LoS, times Rician(K_A2A) fading."""
    mean_gain_lin: FloatArray
    """10^(−(FSPL + η_LoS)/10), no fading."""
    dist_m: FloatArray
    """3-D distance between aircraft, metres (diagonal 0)."""


class A2AChannel:
    """Rician A2A channel between aircraft (Sec. III-B), LoS mean loss, reciprocal per slot."""

    def __init__(self, cfg: CommsConfig) -> None:
        self.cfg = cfg
        self.noise_w = noise_power_w(cfg.noise_dbm_per_hz, cfg.bandwidth_hz)
        """Noise power N0·B, W."""
        self.k_lin = 10.0 ** (cfg.k_a2a_db / 10.0)
        """Rician K-factor of A2A links, linear."""
        pl_1m_db = 20.0 * math.log10(cfg.carrier_hz) + _FSPL_CONST_DB + cfg.eta_los_db
        self._mean_gain_1m = 10.0 ** (-pl_1m_db / 10.0)
        self._cache_n = -1
        self._iu: tuple[NDArray[np.intp], NDArray[np.intp]] = (
            np.empty(0, np.intp),
            np.empty(0, np.intp),
        )
        self._gather: NDArray[np.intp] = np.empty((0, 0), np.intp)

    def _upper(self, n: int) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        if n != self._cache_n:
            self._iu = iu, ju = np.triu_indices(n, 1)
            # (N, N) index into [0, pair 0, pair 1, …]: 0 on the diagonal, 1 + p at both
            # (i, j) and (j, i) of pair p, so one gather fills a symmetric matrix
            g = np.zeros((n, n), np.intp)
            g[iu, ju] = g[ju, iu] = np.arange(1, iu.size + 1)
            self._gather = g
            self._cache_n = n
        return self._iu

    def sample(self, pos_enu_m: ArrayLike, rng: np.random.Generator) -> A2ASample:
        """Draw one slot's fading for every unordered pair; gains are symmetric (reciprocity)."""
        pos = np.asarray(pos_enu_m, float)
        if pos.ndim != 2 or pos.shape[1] != 3:
            raise ValueError(f"pos_enu_m must be (N, 3), got {pos.shape}")
        iu, _ = self._upper(pos.shape[0])
        e = rng.standard_exponential(iu.size)
        cos_phi = np.cos((2.0 * math.pi) * rng.random(iu.size))
        _, per_pair = self.pair_links(pos[None], e[None], cos_phi[None], math.inf)
        per_pair[2, :, 0] = 0.0  # an aircraft's distance to itself
        gain, mean, dist = np.take(per_pair[:, 0], self._gather, axis=1)
        return A2ASample(gain, mean, dist)

    def pair_links(
        self, pos_enu_m: FloatArray, e: FloatArray, cos_phi: FloatArray, range_m: float
    ) -> tuple[FloatArray, FloatArray]:
        """The A2A links of the unordered pairs i < j (`np.triu_indices` order, P of them) of E
        fleets (E, N, 3), from Exp(1) draws `e` and the cosines of U(0, 2π) phases `cos_phi`
        (E, P): the squared distances (E, P) and (3, E, P+1) [instantaneous gain, mean gain,
        distance cut at `range_m` (inf beyond)], column 0 the diagonal's (0, 0, inf), so that
        `upper`'s gather index reads them as (N, N) matrices. One compiled loop (`a2a_links`)."""
        e_, n = pos_enu_m.shape[:2]
        iu, ju = self._upper(n)
        sq = np.empty((e_, iu.size))
        out = np.empty((3, e_, iu.size + 1))
        a2a_links(
            np.ascontiguousarray(pos_enu_m, float), iu, ju, np.ascontiguousarray(e, float),
            np.ascontiguousarray(cos_phi, float), self.k_lin, self._mean_gain_1m, range_m,
            sq, out,
        )  # fmt: skip
        return sq, out

    def upper(self, n: int) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.intp]]:
        """The unordered pairs of n aircraft (i < j, `np.triu_indices`) and the (N, N) index of
        each ordered pair into [diagonal, pair 0, pair 1, …] (0 on the diagonal)."""
        iu, ju = self._upper(n)
        return iu, ju, self._gather

    def mean_gain_lin(self, dist_m: ArrayLike) -> FloatArray:
        """Mean A2A power gain 10^(−(FSPL + η_LoS)/10) at distance `dist_m` (no fading) — what
        an aircraft can predict of a link from a neighbour's reported position."""
        d = np.asarray(dist_m, float)
        return self._mean_gain_1m / np.maximum(d * d, 1e-6)

    def rate_bps(self, sample: A2ASample, p_tx_w: ArrayLike) -> FloatArray:
        """Shannon rate from i to j with i's power, (N, N), bit/s; diagonal 0.

        ``p_tx_w`` is (N,) (one power per transmitter) or a scalar.
        """
        p = np.asarray(p_tx_w, float)
        if p.ndim == 1:
            p = p[:, None]
        return shannon_rate_bps(self.cfg.bandwidth_hz, p, sample.gain_lin, self.noise_w)

    def mean_snr_lin(self, sample: A2ASample, p_tx_w: ArrayLike) -> FloatArray:
        """Mean received SNR γ̄ from i to j (path loss only), (N, N) — the γ of Eq. 15."""
        p = np.asarray(p_tx_w, float)
        if p.ndim == 1:
            p = p[:, None]
        return p * sample.mean_gain_lin / self.noise_w

    def outage_probability(
        self, sample: A2ASample, p_tx_w: ArrayLike, r_min_bps: float
    ) -> FloatArray:
        """Eq. 15 for every ordered pair (i → j), (N, N); diagonal 1 (no link to itself).

        With one power for every transmitter (a scalar ``p_tx_w``) the matrix is symmetric, as
        the sample is: Eq. 15 (its Marcum-Q term is the cost) runs on the pairs i < j and one
        gather fills both halves, the same numbers as on every pair.
        """
        th = snr_threshold(r_min_bps, self.cfg.bandwidth_hz)
        p = np.asarray(p_tx_w, float)
        n = sample.mean_gain_lin.shape[0]
        if p.ndim == 0 and n > 1:
            iu, ju = self._upper(n)
            per_pair = np.ones(iu.size + 1)  # index 0: the diagonal
            snr_u = p * sample.mean_gain_lin[iu, ju] / self.noise_w
            per_pair[1:] = outage_probability(self.k_lin, snr_u, th)
            return np.take(per_pair, self._gather)
        return outage_probability(self.k_lin, self.mean_snr_lin(sample, p_tx_w), th)

    def los_probability(self, pos_enu_m: ArrayLike) -> FloatArray:
        """ITU-R P.1410 LoS probability of every pair, (N, N), symmetric, diagonal 1.

        The trust layer groups two aircraft into one shard when this exceeds P_th (0.8).
        """
        pos = np.asarray(pos_enu_m, float)
        if pos.ndim != 2 or pos.shape[1] != 3:
            raise ValueError(f"pos_enu_m must be (N, 3), got {pos.shape}")
        n = pos.shape[0]
        iu, ju = self._upper(n)
        d = pos[iu, :2] - pos[ju, :2]
        horiz = np.sqrt(np.einsum("ij,ij->i", d, d))
        p_u = a2a_los_probability(
            horiz,
            pos[iu, 2],
            pos[ju, 2],
            self.cfg.itu_alpha,
            self.cfg.itu_beta_per_km2,
            self.cfg.itu_gamma_m,
        )
        out = np.ones((n, n))
        out[iu, ju] = p_u
        out[ju, iu] = p_u
        return out


__all__ = [
    "SPEED_OF_LIGHT_MPS",
    "A2AChannel",
    "A2ASample",
    "A2GChannel",
    "A2GSample",
    "a2a_los_probability",
    "a2g_k_factor_lin",
    "a2g_los_probability",
    "coherence_time_s",
    "consensus_tx_energy_j",
    "db_to_lin",
    "elevation_deg",
    "expected_attempts",
    "expected_path_loss_db",
    "fspl_db",
    "lin_to_db",
    "marcum_q1",
    "max_doppler_hz",
    "mean_path_loss_db",
    "noise_power_w",
    "outage_probability",
    "rician_power_gain",
    "shannon_rate_bps",
    "snr_threshold",
]
