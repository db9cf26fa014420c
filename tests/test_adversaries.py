"""Adversary behaviours (paper Sec. III-F): the on-off schedule, the tamper path, the DoS flood,
and an offloaded task's end-to-end latency, each against what the model says by hand."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.stats import ncx2

import skyfleet
from skyfleet.config import AdversaryConfig
from skyfleet.lacnet.adversaries import BYZANTINE, HONEST, SELFISH, Adversaries

FAST = {"trust.engine": "closed_form"}


def _adv(**kw):
    cfg = dataclasses.replace(AdversaryConfig(), **kw)
    return Adversaries(cfg, 10, 2, 2, np.random.default_rng(0))


def test_on_off_schedule_alternates_misbehaviour():
    adv = _adv(on_slots=3, off_slots=2, p_drop=1.0, p_tamper=0.0, dos_tasks_per_slot=5.0)
    assert [adv.attacking(s) for s in range(10)] == [1, 1, 1, 0, 0, 1, 1, 1, 0, 0]
    byz = np.flatnonzero(adv.role == BYZANTINE)
    selfish = np.flatnonzero(adv.role == SELFISH)
    rng = np.random.default_rng(1)
    on = adv.provider_behaviour(np.r_[byz, selfish], 2, rng)
    off = adv.provider_behaviour(np.r_[byz, selfish], 3, rng)
    assert on.dropped[:2].all() and np.allclose(on.cpu_fraction[2:], 0.1)
    assert not off.dropped.any() and not off.tampered.any() and np.all(off.cpu_fraction == 1.0)
    assert adv.dos_counts(3, rng).sum() == 0 and adv.dos_counts(2, rng)[byz].sum() > 0
    assert (adv.role == HONEST).sum() == 6 and _adv().attacking(3)  # 0/0: always on


def test_tamper_path_returns_at_once_with_a_forged_hash():
    adv = _adv(p_drop=0.0, p_tamper=1.0)
    prov = np.r_[np.flatnonzero(adv.role == BYZANTINE), np.flatnonzero(adv.role == HONEST)]
    beh = adv.provider_behaviour(prov, 0, np.random.default_rng(2))
    assert beh.tampered[:2].all() and not beh.dropped.any() and not beh.tampered[2:].any()
    # in the env every task sent to a tampering provider fails, and its requester learns it
    # when the forged result returns (detect = arrival), then recomputes at its f^max
    env = skyfleet.make_env(
        "baseline",
        seed=0,
        **FAST,
        **{"adversary.p_drop": 0.0, "adversary.p_tamper": 1.0, "adversary.dos_tasks_per_slot": 0},
    )
    env.reset_arrays(0)
    sent = ok = 0
    for _ in range(30):
        mal = env.adv.malicious[env.adv.identity_owner[np.maximum(env.neighbor_ids, 0)]]
        first = np.where(((env.neighbor_ids >= 0) & mal).any(axis=1), mal.argmax(axis=1) + 1, 0)
        env.step_arrays(first, np.column_stack([np.zeros((env.n, 2)), env.control_high[:, 2:]]))
        to_mal = env.adv.malicious[env.last.offload_to]
        sent += int(to_mal.sum())
        ok += int((env.last.offload_ok & to_mal).sum())
    assert sent > 50 and ok == 0


def test_dos_flood_is_poisson_at_the_mean_rate_and_only_from_byzantine_nodes():
    adv = _adv(dos_tasks_per_slot=0.5)
    rng = np.random.default_rng(3)
    counts = np.array([adv.dos_counts(s, rng) for s in range(4000)])
    byz = adv.role == BYZANTINE
    assert counts[:, ~byz].sum() == 0
    per = counts[:, byz].ravel()  # 8000 Poisson(0.5) draws: mean 0.5 ± 4·√(0.5/8000)
    assert abs(per.mean() - 0.5) < 4 * math.sqrt(0.5 / per.size)
    assert abs(per.var() - 0.5) < 0.05
    env = skyfleet.make_env("baseline", seed=1, **FAST, **{"adversary.dos_tasks_per_slot": 3.0})
    env.reset_arrays(1)
    for _ in range(20):
        env.step_arrays(
            np.zeros(env.n, np.int64),
            np.column_stack([np.zeros((env.n, 2)), env.control_high[:, 2:]]),
        )
    # two Byzantine nodes × 3 per slot × 20 slots, wherever they have a neighbour
    fake = env.summary()["dos_fake_jobs"]
    assert abs(fake - 120) < 4 * math.sqrt(120)


def test_offloaded_task_latency_is_upload_forward_queue_compute_and_t_bc():
    """One task, offloaded to the home aircraft's first neighbour: its end-to-end latency is
    D/R_mn (upload) + D/R_ij (forwarding, Eq. 7) + the wait for the provider's CPU +
    D·C/f_alloc + T_BC, with T_BC = 8·S_tx/R_ij/(1 − P_out) (closed form, Eq. 15)."""
    env = skyfleet.make_env(
        "baseline",
        seed=0,
        **FAST,
        **{
            "tasks.n_devices": 1,
            "adversary.byzantine_fraction": 0.0,
            "adversary.dos_tasks_per_slot": 0.0,
        },
    )
    env.reset_arrays(0)
    ctrl = np.column_stack([np.zeros((env.n, 2)), env.control_high[:, 2:]])
    for _ in range(200):
        if len(env.arrivals.tasks) == 1 and env.action_mask[env.arrivals.home[0], 1] == 1:
            break
        env.step_arrays(np.zeros(env.n, np.int64), ctrl)
    else:
        pytest.fail("no slot with a single offloadable task")
    sc = env.scenario
    t0 = env.slot * env.dt
    home = int(env.arrivals.home[0])
    prov = int(env.neighbor_ids[home, 0])
    d_bits, cycles = float(env.arrivals.tasks.data_bits[0]), float(env.arrivals.tasks.cycles[0])
    p = float(ctrl[home, 2])
    gain = float(env.a2a_sample.gain_lin[home, prov])
    n0 = env.noise_w
    r_ij = sc.comms.bandwidth_hz * math.log2(1 + p * gain / n0)
    upload = float(env.arrivals.upload_s[0])
    arrival = t0 + upload + d_bits / r_ij
    start = max(arrival, float(env.busy_until[prov]))
    compute = cycles / float(ctrl[prov, 3])
    # Eq. 15: P_out of a Rician link, = the non-central χ² CDF at the threshold
    k = 10 ** (sc.comms.k_a2a_db / 10)
    snr = p * float(env.a2a_sample.mean_gain_lin[home, prov]) / n0
    g_th = 2 ** (sc.trust.r_min_bps / sc.comms.bandwidth_hz) - 1
    p_out = float(ncx2.cdf(2 * (k + 1) * g_th / snr, 2, 2 * k))
    t_bc = 8 * sc.trust.tx_size_bytes / r_ij / (1 - min(p_out, 0.999))
    target = np.zeros(env.n, np.int64)
    target[home] = 1
    before = env.metrics.delay_sum
    env.step_arrays(target, ctrl)
    assert env.last.n_ok == 1 and env.last.offload_to.tolist() == [prov]
    expect = start - t0 + compute + t_bc
    assert env.metrics.delay_sum - before == pytest.approx(expect, rel=1e-9)
