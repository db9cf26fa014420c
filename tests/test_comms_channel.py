"""Channel models of Sec. III-B / III-D against hand values and the cited closed forms."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy import integrate, special

from skyfleet.comms import channel as ch
from skyfleet.config import CommsConfig

C = 299_792_458.0
EULER_GAMMA = 0.5772156649015329


def rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)


# ----------------------------------------------------------------------------- geometry, path loss


def test_elevation_hand_values() -> None:
    got = ch.elevation_deg([100.0, 100.0 * math.sqrt(3.0), 0.0, 100.0], [100.0, 100.0, 50.0, 0.0])
    np.testing.assert_allclose(got, [45.0, 30.0, 90.0, 0.0], atol=1e-12)


def test_los_probability_at_theta_equal_a() -> None:
    a, b = 9.61, 0.16
    assert ch.a2g_los_probability(a, a, b) == pytest.approx(1.0 / (1.0 + a), rel=1e-12)
    # Monotone increasing in elevation, towards 1 at 90°.
    p = ch.a2g_los_probability(np.linspace(0, 90, 91), a, b)
    assert np.all(np.diff(p) > 0) and p[-1] > 0.99 and p[0] < 0.2


def test_fspl_matches_km_mhz_formula() -> None:
    # FSPL(dB) = 20 log10(d_km) + 20 log10(f_MHz) + 32.4478 (the textbook form).
    for d, f in [(1000.0, 2.0e9), (250.0, 5.8e9), (3.0, 900e6)]:
        expected = 20 * math.log10(d / 1e3) + 20 * math.log10(f / 1e6) + 32.44778
        assert ch.fspl_db(d, f) == pytest.approx(expected, abs=1e-4)
    assert ch.fspl_db(1000.0, 2.0e9) == pytest.approx(98.4684, abs=1e-3)


def test_mean_and_expected_path_loss() -> None:
    d, f = 800.0, 2.0e9
    assert ch.mean_path_loss_db(d, f, 20.0) == pytest.approx(ch.fspl_db(d, f) + 20.0)
    got = ch.expected_path_loss_db(d, f, 0.25, 1.0, 20.0)
    assert got == pytest.approx(ch.fspl_db(d, f) + 0.25 * 1.0 + 0.75 * 20.0)


def test_db_conversions_round_trip() -> None:
    x = np.array([1e-12, 0.5, 3.0])
    np.testing.assert_allclose(ch.db_to_lin(ch.lin_to_db(x)), x, rtol=1e-12)


# ----------------------------------------------------------------------------- rate


def test_noise_power_hand_value() -> None:
    # -174 dBm/Hz = 10^(-20.4) W/Hz; times 20 MHz.
    assert ch.noise_power_w(-174.0, 20e6) == pytest.approx(10**-20.4 * 20e6, rel=1e-12)
    assert ch.noise_power_w(-174.0, 20e6) == pytest.approx(7.962e-14, rel=1e-3)


def test_shannon_rate_at_hand_snr() -> None:
    noise = 1e-13
    gain = 3.0 * noise / 0.1  # SNR = 3 -> log2(4) = 2
    assert ch.shannon_rate_bps(20e6, 0.1, gain, noise) == pytest.approx(40e6, rel=1e-12)
    assert ch.shannon_rate_bps(20e6, 0.1, 0.0, noise) == 0.0


# ----------------------------------------------------------------------------- fading


def test_k_factor_end_points_and_exponential_shape() -> None:
    k = ch.a2g_k_factor_lin(np.array([0.0, 45.0, 90.0, 120.0, -5.0]), 1.0, 15.0)
    np.testing.assert_allclose(k[[0, 2]], [10**0.1, 10**1.5], rtol=1e-12)
    # Exponential in θ: K(45°) is the geometric mean of the ends (8 dB); clipped outside.
    assert k[1] == pytest.approx(10**0.8, rel=1e-12)
    assert k[3] == pytest.approx(k[2]) and k[4] == pytest.approx(k[0])


@pytest.mark.parametrize("k_lin", [0.0, 1.0, 10.0, 100.0])
def test_rician_unit_mean_and_k_recovered_from_moments(k_lin: float) -> None:
    n = 400_000
    g = ch.rician_power_gain(k_lin, rng(1), n)
    # Var |α|² = (1 + 2K)/(1 + K)²; 5σ bound on the sample mean.
    var = (1 + 2 * k_lin) / (1 + k_lin) ** 2
    assert abs(g.mean() - 1.0) < 5 * math.sqrt(var / n)
    assert g.var() == pytest.approx(var, rel=0.03)
    if k_lin > 0:
        # Moment estimator: with γ = Var/mean², K = √(1−γ)/(1 − √(1−γ)).
        gam = g.var() / g.mean() ** 2
        r = math.sqrt(1 - gam)
        assert r / (1 - r) == pytest.approx(k_lin, rel=0.1)
    else:
        # Rayleigh: |α|² ~ Exp(1), P(|α|² > 1) = 1/e.
        assert abs((g > 1.0).mean() - math.exp(-1)) < 5 * math.sqrt(0.25 / n)


def test_rician_vectorised_over_k_and_rejects_negative() -> None:
    k = np.array([[0.0, 100.0]] * 50_000)
    g = ch.rician_power_gain(k, rng(2))
    assert g.shape == k.shape
    # High K concentrates the gain near 1; Rayleigh does not.
    assert g[:, 1].std() < 0.2 < g[:, 0].std()
    with pytest.raises(ValueError, match="K"):
        ch.rician_power_gain(-1.0, rng(), 3)


def test_rician_sampler_determinism() -> None:
    a = ch.rician_power_gain(5.0, rng(7), 100)
    b = ch.rician_power_gain(5.0, rng(7), 100)
    c = ch.rician_power_gain(5.0, rng(8), 100)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


# ----------------------------------------------------------------------------- Marcum Q and outage


def _q1_integral(a: float, b: float) -> float:
    # Q1(a, b) = ∫_b^∞ x exp(−(x² + a²)/2) I0(a x) dx, with I0 written through i0e for stability.
    def f(x: float) -> float:
        return x * math.exp(-0.5 * (x - a) ** 2) * special.i0e(a * x)

    val, _ = integrate.quad(f, b, math.inf, epsabs=1e-13, epsrel=1e-11)
    return val


def test_marcum_q1_special_values_and_integral() -> None:
    b = np.array([0.0, 0.5, 1.0, 3.0])
    np.testing.assert_allclose(ch.marcum_q1(0.0, b), np.exp(-(b**2) / 2), rtol=1e-12)
    assert ch.marcum_q1(2.0, 0.0) == pytest.approx(1.0)
    for a, bb in [(1.0, 1.0), (2.0, 3.0), (4.5, 2.0), (14.1, 13.0)]:
        assert ch.marcum_q1(a, bb) == pytest.approx(_q1_integral(a, bb), rel=1e-7)


def test_snr_threshold_hand_value() -> None:
    assert ch.snr_threshold(1e6, 20e6) == pytest.approx(2**0.05 - 1, rel=1e-12)
    assert ch.snr_threshold(20e6, 20e6) == pytest.approx(1.0)


@pytest.mark.parametrize(("k_lin", "snr_mean", "snr_th"), [(10.0, 5.0, 3.0), (0.0, 2.0, 1.0)])
def test_outage_matches_monte_carlo(k_lin: float, snr_mean: float, snr_th: float) -> None:
    p = float(ch.outage_probability(k_lin, snr_mean, snr_th))
    n = 400_000
    g = ch.rician_power_gain(k_lin, rng(3), n)
    mc = float((snr_mean * g < snr_th).mean())
    assert abs(p - mc) < 5 * math.sqrt(p * (1 - p) / n) + 1e-9
    # And it is 1 − Q1 of Eq. 15.
    q = ch.marcum_q1(math.sqrt(2 * k_lin), math.sqrt(2 * (k_lin + 1) * snr_th / snr_mean))
    assert p == pytest.approx(1 - q, abs=1e-12)
    if k_lin == 0.0:
        assert p == pytest.approx(1 - math.exp(-snr_th / snr_mean), rel=1e-12)


def test_outage_edges_and_monotonicity() -> None:
    assert ch.outage_probability(100.0, 0.0, 0.1) == 1.0
    assert ch.outage_probability(100.0, 10.0, 0.0) == 0.0
    p = ch.outage_probability(100.0, np.logspace(-2, 2, 50), 0.0353)
    assert np.all(np.diff(p) <= 0) and p[0] > 0.99 and p[-1] < 1e-12


def test_consensus_energy_hand_value() -> None:
    # N_s·P·S/R/(1 − P_out) = 4 · 0.1 W · 1024 bit / 1 Mbit/s / 0.8.
    assert ch.consensus_tx_energy_j(4, 0.1, 1024, 1e6, 0.2) == pytest.approx(5.12e-4, rel=1e-12)
    assert ch.expected_attempts(0.2) == pytest.approx(1.25)
    assert ch.consensus_tx_energy_j(4, 0.1, 1024, 0.0, 0.0) == math.inf
    assert ch.consensus_tx_energy_j(4, 0.1, 1024, 1e6, 1.0) == math.inf


def test_doppler_and_coherence_hand_values() -> None:
    fd = ch.max_doppler_hz(50.0, 2.0e9)
    assert fd == pytest.approx(50.0 * 2.0e9 / C, rel=1e-12)
    assert fd == pytest.approx(333.564, abs=1e-3)
    assert ch.coherence_time_s(fd) == pytest.approx(9 / (16 * math.pi * fd), rel=1e-12)
    assert ch.coherence_time_s(fd) == pytest.approx(5.368e-4, rel=1e-3)
    assert ch.coherence_time_s(0.0) == math.inf


# ----------------------------------------------------------------------------- ITU-R P.1410


ALPHA, BETA, GAMMA = 0.3, 500.0, 15.0


def test_itu_zero_buildings_is_one() -> None:
    # floor(r·√(αβ)) = 0 for r < 1000/√150 ≈ 81.6 m, and always when β = 0.
    assert ch.a2a_los_probability(80.0, 10.0, 10.0, ALPHA, BETA, GAMMA) == 1.0
    assert ch.a2a_los_probability(5000.0, 10.0, 10.0, ALPHA, 0.0, GAMMA) == 1.0


def test_itu_hand_value() -> None:
    # r = 200 m -> 2 buildings; both terminals at 30 m: each clears with 1 − e^{−2}.
    p = ch.a2a_los_probability(200.0, 30.0, 30.0, ALPHA, BETA, GAMMA)
    assert p == pytest.approx((1 - math.exp(-2.0)) ** 2, rel=1e-12)
    # r = 100 m -> 1 building at mid-path, ray height (10 + 50)/2 = 30 m.
    p1 = ch.a2a_los_probability(100.0, 10.0, 50.0, ALPHA, BETA, GAMMA)
    assert p1 == pytest.approx(1 - math.exp(-2.0), rel=1e-12)


def test_itu_limits_and_monotone_in_distance() -> None:
    r = np.linspace(0.0, 3000.0, 301)
    p = ch.a2a_los_probability(r, 60.0, 80.0, ALPHA, BETA, GAMMA)
    assert np.all(np.diff(p) <= 1e-15) and p[0] == 1.0 and p[-1] < p[0]
    # Buildings far shorter than the terminals -> LoS almost surely; far taller -> almost never.
    assert ch.a2a_los_probability(2000.0, 60.0, 80.0, ALPHA, BETA, 0.5) > 0.999999
    assert ch.a2a_los_probability(2000.0, 60.0, 80.0, ALPHA, BETA, 1e4) < 1e-6
    # Higher terminals see more sky.
    lo = ch.a2a_los_probability(1500.0, 20.0, 20.0, ALPHA, BETA, GAMMA)
    hi = ch.a2a_los_probability(1500.0, 40.0, 40.0, ALPHA, BETA, GAMMA)
    assert lo < hi
    # Symmetric in the two terminals.
    assert ch.a2a_los_probability(700.0, 20.0, 90.0, ALPHA, BETA, GAMMA) == pytest.approx(
        ch.a2a_los_probability(700.0, 90.0, 20.0, ALPHA, BETA, GAMMA), rel=1e-12
    )


# ----------------------------------------------------------------------------- A2G channel


def _uav_and_ring(m: int, horiz: float, h: float) -> tuple[np.ndarray, np.ndarray]:
    uav = np.array([[1000.0, 1000.0, h]])
    ang = np.linspace(0, 2 * math.pi, m, endpoint=False)
    dev = np.c_[1000.0 + horiz * np.cos(ang), 1000.0 + horiz * np.sin(ang)]
    return uav, dev


def test_a2g_sample_shapes_and_deterministic_parts() -> None:
    cfg = CommsConfig()
    chan = ch.A2GChannel(cfg)
    r = rng(0)
    uav = np.c_[r.uniform(0, 2000, (20, 2)), r.uniform(50, 100, 20)]
    dev = r.uniform(0, 2000, (50, 2))
    s = chan.sample(uav, dev, rng(1))
    for arr in s:
        assert arr.shape == (20, 50)
    assert s.los.dtype == bool
    horiz = np.linalg.norm(uav[:, None, :2] - dev[None], axis=-1)
    np.testing.assert_allclose(s.elev_deg, ch.elevation_deg(horiz, uav[:, None, 2]), atol=1e-12)
    np.testing.assert_allclose(s.dist_m, np.hypot(horiz, uav[:, None, 2]), rtol=1e-12)
    np.testing.assert_allclose(
        s.p_los, ch.a2g_los_probability(s.elev_deg, cfg.los_a, cfg.los_b), rtol=1e-12
    )
    pl = ch.expected_path_loss_db(s.dist_m, cfg.carrier_hz, s.p_los, 1.0, 20.0)
    np.testing.assert_allclose(s.mean_gain_lin, 10 ** (-pl / 10), rtol=1e-10)
    # Devices given with z = 0 explicitly give the same draw.
    s3 = chan.sample(uav, np.c_[dev, np.zeros(50)], rng(1))
    np.testing.assert_array_equal(s.gain_lin, s3.gain_lin)
    # Rates are Eq. 7 on the sampled gain.
    noise = ch.noise_power_w(-174.0, 20e6)
    np.testing.assert_allclose(
        chan.rate_bps(s), 20e6 * np.log2(1 + 0.1 * s.gain_lin / noise), rtol=1e-12
    )
    np.testing.assert_allclose(
        chan.rate_bps(s, 0.05), 20e6 * np.log2(1 + 0.05 * s.gain_lin / noise), rtol=1e-12
    )


def test_a2g_determinism() -> None:
    chan = ch.A2GChannel(CommsConfig())
    uav, dev = _uav_and_ring(30, 300.0, 80.0)
    a, b, c = (chan.sample(uav, dev, rng(s)) for s in (5, 5, 6))
    np.testing.assert_array_equal(a.gain_lin, b.gain_lin)
    np.testing.assert_array_equal(a.los, b.los)
    assert not np.array_equal(a.gain_lin, c.gain_lin)


def test_a2g_los_fraction_and_fading_without_shadowing() -> None:
    cfg = dataclasses.replace(CommsConfig(), shadow_los_db=0.0, shadow_nlos_db=0.0)
    chan = ch.A2GChannel(cfg)
    m = 200_000
    uav, dev = _uav_and_ring(m, 500.0, 100.0)  # θ ≈ 11.3°, P_LoS ≈ 0.12
    s = chan.sample(uav, dev, rng(11))
    p = float(s.p_los[0, 0])
    # Al-Hourani's sigmoid by hand: θ = atan(100/500) = 11.31°, a = 9.61, b = 0.16
    theta = math.degrees(math.atan2(100.0, 500.0))
    assert p == pytest.approx(1 / (1 + 9.61 * math.exp(-0.16 * (theta - 9.61))), rel=1e-9)
    assert p == pytest.approx(0.1202, abs=1e-4)
    assert abs(s.los.mean() - p) < 5 * math.sqrt(p * (1 - p) / m)
    fs = 10 ** (-ch.fspl_db(s.dist_m[0, 0], cfg.carrier_hz) / 10)
    fad_los = s.gain_lin[s.los] / (fs * 10 ** (-cfg.eta_los_db / 10))
    fad_nlos = s.gain_lin[~s.los] / (fs * 10 ** (-cfg.eta_nlos_db / 10))
    # NLoS: Rayleigh, unit mean, variance 1.
    assert abs(fad_nlos.mean() - 1) < 5 / math.sqrt(fad_nlos.size)
    assert fad_nlos.var() == pytest.approx(1.0, rel=0.05)
    # LoS: Rician with K(θ), recovered from moments.
    k_true = float(ch.a2g_k_factor_lin(s.elev_deg[0, 0], cfg.k_a2g_0deg_db, cfg.k_a2g_90deg_db))
    gam = fad_los.var() / fad_los.mean() ** 2
    r = math.sqrt(1 - gam)
    assert r / (1 - r) == pytest.approx(k_true, rel=0.15)
    assert abs(fad_los.mean() - 1) < 5 * math.sqrt(gam / fad_los.size)


def test_a2g_shadowing_statistics_on_nlos_links() -> None:
    cfg = CommsConfig()
    chan = ch.A2GChannel(cfg)
    m = 200_000
    uav, dev = _uav_and_ring(m, 1500.0, 60.0)  # low elevation: mostly NLoS
    s = chan.sample(uav, dev, rng(12))
    g_db = 10 * np.log10(s.gain_lin[~s.los])
    mean_db = -(ch.fspl_db(s.dist_m[0, 0], cfg.carrier_hz) + cfg.eta_nlos_db)
    # 10 log10 of Exp(1) has mean −10 γ_E / ln 10 and variance (10/ln 10)² π²/6.
    fading_mean_db = -10 * EULER_GAMMA / math.log(10)
    var_db = cfg.shadow_nlos_db**2 + (10 / math.log(10)) ** 2 * math.pi**2 / 6
    assert abs(g_db.mean() - (mean_db + fading_mean_db)) < 5 * math.sqrt(var_db / g_db.size)
    assert g_db.var() == pytest.approx(var_db, rel=0.03)


def test_a2g_rejects_bad_shapes() -> None:
    chan = ch.A2GChannel(CommsConfig())
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        chan.sample(np.zeros((3, 2)), np.zeros((4, 2)), rng())
    with pytest.raises(ValueError, match=r"\(M, 2\)"):
        chan.sample(np.zeros((3, 3)), np.zeros((4, 4)), rng())


# ----------------------------------------------------------------------------- A2A channel


def test_a2a_symmetry_diagonal_and_mean() -> None:
    cfg = CommsConfig()
    chan = ch.A2AChannel(cfg)
    pos = np.array([[0.0, 0.0, 60.0], [1000.0, 0.0, 60.0], [0.0, 600.0, 140.0]])
    s = chan.sample(pos, rng(0))
    for arr in s:
        np.testing.assert_array_equal(arr, arr.T)
        np.testing.assert_array_equal(np.diag(arr), 0.0)
    # Mean loss at 1 km: FSPL (98.4684 dB at 2 GHz) + η_LoS (1 dB).
    assert 10 * math.log10(1 / s.mean_gain_lin[0, 1]) == pytest.approx(99.4684, abs=1e-3)
    assert 10 * math.log10(1 / chan.mean_gain_lin(1000.0)) == pytest.approx(99.4684, abs=1e-3)
    assert chan.mean_gain_lin(500.0) == pytest.approx(4 * chan.mean_gain_lin(1000.0))  # 1/d²
    assert s.dist_m[0, 2] == pytest.approx(math.hypot(600.0, 80.0))
    # Fading averages to the mean gain; K = 20 dB keeps it tight.
    draws = np.array([chan.sample(pos, rng(100 + i)).gain_lin[0, 1] for i in range(4000)])
    ratio = draws / s.mean_gain_lin[0, 1]
    var = (1 + 2 * 100) / 101**2
    assert abs(ratio.mean() - 1) < 5 * math.sqrt(var / ratio.size)
    assert ratio.var() == pytest.approx(var, rel=0.15)


def test_a2a_rates_snr_and_outage() -> None:
    cfg = CommsConfig()
    chan = ch.A2AChannel(cfg)
    pos = np.array([[0.0, 0.0, 60.0], [1000.0, 0.0, 60.0], [0.0, 600.0, 140.0]])
    s = chan.sample(pos, rng(1))
    p = np.array([0.1, 0.05, 0.02])
    noise = ch.noise_power_w(-174.0, 20e6)
    rate = chan.rate_bps(s, p)
    np.testing.assert_allclose(rate, 20e6 * np.log2(1 + p[:, None] * s.gain_lin / noise))
    assert np.all(np.diag(rate) == 0) and rate[0, 1] > rate[1, 0]  # i's power sets i → j
    snr = chan.mean_snr_lin(s, p)
    np.testing.assert_allclose(snr, p[:, None] * s.mean_gain_lin / noise)
    out = chan.outage_probability(s, p, 1e6)
    np.testing.assert_allclose(np.diag(out), 1.0)
    th = ch.snr_threshold(1e6, 20e6)
    expect = 1 - ch.marcum_q1(math.sqrt(2 * 100), math.sqrt(2 * 101 * th / snr[0, 1]))
    assert out[0, 1] == pytest.approx(expect, abs=1e-15)


def test_a2a_outage_with_one_power_is_eq15_on_every_pair() -> None:
    """A scalar power takes Eq. 15 on the pairs i < j and mirrors it: the same numbers as the
    module function on every ordered pair's mean SNR, diagonal 1."""
    chan = ch.A2AChannel(CommsConfig())
    g = rng(7)
    pos = np.column_stack([g.uniform(0, 9e3, 9), g.uniform(0, 9e3, 9), g.uniform(60, 140, 9)])
    s = chan.sample(pos, g)
    out = chan.outage_probability(s, 0.1, 1e6)
    th = ch.snr_threshold(1e6, CommsConfig().bandwidth_hz)
    full = ch.outage_probability(chan.k_lin, chan.mean_snr_lin(s, 0.1), th)
    np.testing.assert_array_equal(out, full)
    np.testing.assert_array_equal(out, out.T)
    assert np.all(np.diag(out) == 1.0) and ((out > 0.0) & (out < 1.0)).any()


def test_a2a_los_probability_matrix() -> None:
    cfg = CommsConfig()
    chan = ch.A2AChannel(cfg)
    pos = np.array([[0.0, 0.0, 30.0], [200.0, 0.0, 30.0], [0.0, 50.0, 80.0]])
    p = chan.los_probability(pos)
    np.testing.assert_array_equal(p, p.T)
    np.testing.assert_array_equal(np.diag(p), 1.0)
    assert p[0, 1] == pytest.approx((1 - math.exp(-2.0)) ** 2)  # the ITU hand value
    assert p[0, 2] == 1.0  # 50 m: no building crossed


def test_a2a_determinism_and_no_global_rng() -> None:
    chan = ch.A2AChannel(CommsConfig())
    pos = np.c_[rng(0).uniform(0, 2000, (10, 2)), rng(1).uniform(50, 100, 10)]
    state = np.random.get_state()[1].copy()
    a = chan.sample(pos, rng(3)).gain_lin
    b = chan.sample(pos, rng(3)).gain_lin
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(np.random.get_state()[1], state)


def test_a2g_pairs_and_mean_gain_agree_with_the_full_sample():
    from skyfleet.comms.channel import A2GChannel
    from skyfleet.config import CommsConfig

    ch = A2GChannel(CommsConfig())
    rng = np.random.default_rng(0)
    uav = np.column_stack([rng.uniform(0, 2000, (6, 2)), rng.uniform(50, 100, 6)])
    dev = np.column_stack([rng.uniform(0, 2000, (9, 2)), np.zeros(9)])
    full = ch.sample(uav, dev, np.random.default_rng(1))
    np.testing.assert_allclose(ch.mean_gain_lin(uav, dev), full.mean_gain_lin, rtol=1e-12)
    i = np.array([0, 3, 5, 5])
    j = np.array([1, 2, 8, 0])
    pairs = ch.sample_pairs(uav[i], dev[j], np.random.default_rng(1))
    np.testing.assert_allclose(pairs.mean_gain_lin, full.mean_gain_lin[i, j], rtol=1e-12)
    np.testing.assert_allclose(pairs.elev_deg, full.elev_deg[i, j], rtol=1e-12)
    np.testing.assert_allclose(pairs.dist_m, full.dist_m[i, j], rtol=1e-12)
    # the gain's spread around its mean follows the same model (many draws of one link)
    many = ch.sample_pairs(np.repeat(uav[:1], 20000, 0), np.repeat(dev[:1], 20000, 0), rng)
    ref = ch.sample(uav[:1], np.repeat(dev[:1], 20000, 0), np.random.default_rng(2))
    a, b = np.log(many.gain_lin), np.log(ref.gain_lin[0])
    assert abs(a.mean() - b.mean()) < 0.1 and abs(a.std() - b.std()) < 0.1


@pytest.mark.parametrize(
    "elev_deg, expect",
    # 1 / (1 + 9.61 exp(-0.16 (θ - 9.61))), worked by hand for the urban (a, b) of the table
    [(5.0, 0.047408), (15.0, 0.197752), (30.0, 0.730979), (60.0, 0.996980), (89.0, 0.999971)],
)
def test_a2g_p_los_at_several_elevations(elev_deg, expect) -> None:
    chan = ch.A2GChannel(CommsConfig())
    h = 80.0
    uav = np.array([[1000.0, 1000.0, h]])
    dev = np.array([[1000.0 + h / math.tan(math.radians(elev_deg)), 1000.0]])
    p = float(chan.sample(uav, dev, rng(0)).p_los[0, 0])
    assert p == pytest.approx(expect, abs=1e-5)
