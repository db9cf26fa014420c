"""Dual-track reputation (paper Eqs. 17-19), hand-computed."""

import numpy as np
import pytest

from skyfleet.config import TrustConfig
from skyfleet.trust.reputation import ReputationTable


def test_normal_feedback_updates_both_tracks():
    cfg = TrustConfig(r_init=0.5, beta_s=0.3, beta_l=0.05, fusion_lambda=0.4)
    t = ReputationTable(2, cfg)
    t.update(np.array([0]), np.array([1.0]), np.array([False]))
    assert t.short[0] == pytest.approx(0.7 * 0.5 + 0.3)  # 0.65
    assert t.long[0] == pytest.approx(0.95 * 0.5 + 0.05)  # 0.525
    assert t.score[0] == pytest.approx(0.4 * 0.65 + 0.6 * 0.525)
    assert t.score[1] == pytest.approx(0.5)


def test_malicious_penalty_and_clip():
    cfg = TrustConfig(r_init=0.5, r_penalty=0.5)
    t = ReputationTable(1, cfg)
    t.update(np.array([0, 0, 0, 0]), np.zeros(4), np.ones(4, dtype=bool))
    # short: 0.5 - 4 * 0.3 * 0.5 -> clipped at 0; long: 0.5 * 0.95^4
    assert t.short[0] == 0.0
    assert t.long[0] == pytest.approx(0.5 * 0.95**4)


def test_events_on_one_node_apply_in_order_and_batch_equals_sequence():
    cfg = TrustConfig()
    rng = np.random.default_rng(0)
    prov = rng.integers(0, 5, 200)
    fb = rng.integers(0, 2, 200).astype(float)
    mal = rng.random(200) < 0.1
    a = ReputationTable(5, cfg)
    a.update(prov, fb, mal)
    b = ReputationTable(5, cfg)
    for p, f, m in zip(prov, fb, mal, strict=True):
        b.update(np.array([p]), np.array([f]), np.array([m]))
    np.testing.assert_allclose(a.short, b.short)
    np.testing.assert_allclose(a.long, b.long)


def test_new_identity_starts_at_r_init():
    t = ReputationTable(1, TrustConfig(r_init=0.3))
    t.update(np.array([0] * 20), np.ones(20), np.zeros(20, dtype=bool))
    assert t.score[0] > 0.6
    t.reset_node(0)
    assert t.score[0] == pytest.approx(0.3)


def test_the_cached_maximum_is_the_score_maximum():
    """`max_score` stays equal to score.max() through weighted updates that raise, lower and
    topple the leader, a batch update, a reset and growth."""
    t = ReputationTable(6, TrustConfig())
    rng = np.random.default_rng(0)
    for step in range(400):
        j = int(rng.integers(6))
        t.update_weighted(j, float(rng.random() < 0.7), bool(rng.random() < 0.05), rng.random())
        if step % 97 == 0:
            t.update(np.array([j]), np.array([1.0]), np.array([False]))
        if step == 150:
            t.reset_node(int(np.argmax(t.score)))
        if step == 300:
            t.grow(8)
        assert t.max_score() == t.score.max()
        assert t.fused(j) == t.score[j]
