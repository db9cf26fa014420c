"""The reputation contract driven through `execute`, with hand-computed Eq. 17-19 values."""

from __future__ import annotations

import dataclasses

import pytest

from skyfleet.config import TrustConfig
from skyfleet.trust.audit import CommittedParams, commitment
from skyfleet.trust.contract import ReputationContract
from skyfleet.trust.tx import CommitmentTx, OffloadRecord

P = CommittedParams(1.5e9, 0.1)
SALT = bytes(16)
CFG = TrustConfig()


def _commit(req, prov, task, params=P, salt=SALT):
    return CommitmentTx(0, req, prov, task, 5, commitment(params, salt))


def _record(req, prov, task, ok, params=P, salt=SALT, t_compute_s=1.0):
    return OffloadRecord(
        1,
        req,
        prov,
        task,
        5,
        b"\x01" * 32,
        ok,
        ok,
        ok,
        params.f_alloc_hz,
        params.p_tx_w,
        salt,
        1.5e9,
        t_compute_s,
    )


def _fused_after_failure(r):
    """One ordinary failure (F = 0, weight 1) on a node at R_s = R_l = r: Eqs. 17-19."""
    s = (1 - CFG.beta_s) * r
    l = (1 - CFG.beta_l) * r
    return CFG.fusion_lambda * s + (1 - CFG.fusion_lambda) * l


def test_bad_opening_record_is_ignored_and_changes_nothing():
    c = ReputationContract(3, CFG)
    c.execute([_commit(0, 1, 7)], 0)
    before = (c.table.short.tolist(), c.table.long.tolist())
    wrong = dataclasses.replace(_record(0, 1, 7, ok=False), salt=b"\x02" * 16)
    rep = c.execute([wrong], 1)
    assert rep.ignored == {"bad-opening": 1} and rep.applied == 0 and rep.lies == 0
    assert (c.table.short.tolist(), c.table.long.tolist()) == before
    assert c.table.score[1] == pytest.approx(CFG.r_init)
    # the task is still unrated: the genuine record that follows is applied, once
    rep = c.execute([_record(0, 1, 7, ok=False)], 2)
    assert rep.applied == 1 and not rep.ignored
    assert c.table.score[1] == pytest.approx(_fused_after_failure(CFG.r_init), abs=1e-12)


def test_ordinary_failure_and_success_follow_eq17_to_19_by_hand():
    c = ReputationContract(3, CFG)
    c.execute([_commit(0, 1, 1), _commit(0, 2, 2)], 0)
    c.execute([_record(0, 1, 1, ok=False), _record(0, 2, 2, ok=True)], 1)
    r = CFG.r_init  # 0.5; success: R_s = 0.7·0.5 + 0.3 = 0.65, R_l = 0.95·0.5 + 0.05 = 0.525
    assert c.table.score[1] == pytest.approx(0.4 * 0.35 + 0.6 * 0.475, abs=1e-12)
    assert c.table.score[1] == pytest.approx(_fused_after_failure(r), abs=1e-12)
    assert c.table.score[2] == pytest.approx(0.4 * 0.65 + 0.6 * 0.525, abs=1e-12)


def test_verified_lie_takes_the_severe_branch():
    """Committed 1.5 GHz, but 1.5e9 cycles took 2 s (0.75 GHz): a lie, applied AUDIT_SEVERITY=3
    times as the malicious branch: R_s = 0.5 − 3·0.3·0.5 = 0.05, R_l = 0.95³·0.5."""
    c = ReputationContract(3, CFG)
    c.execute([_commit(0, 1, 1)], 0)
    rep = c.execute([_record(0, 1, 1, ok=False, t_compute_s=2.0)], 1)
    assert rep.lies == 1 and rep.applied == 1
    assert c.table.short[1] == pytest.approx(0.05, abs=1e-12)
    assert c.table.long[1] == pytest.approx(0.95**3 * 0.5, abs=1e-12)


def test_copy_is_a_deepcopy_of_every_attribute_and_independent():
    import copy

    c = ReputationContract(4, CFG)
    c.execute([_commit(0, 1, 7), _record(0, 1, 7, True), _record(2, 3, 8, False)], 0)
    d = copy.deepcopy(c)  # goes through ReputationContract.copy
    assert set(vars(d)) == set(vars(c)) and set(vars(d.table)) == set(vars(c.table))
    assert d.state_digest() == c.state_digest() and d.totals == c.totals
    d.execute([_commit(2, 3, 8)], 1)
    d.admit_new(4)
    assert d.state_digest() != c.state_digest()
    assert c.table.n == 4 and (2, 3, 8) in c.waiting and 4 not in c.known
    assert c.totals.applied == 1 and d.totals.applied == 2


def test_state_digest_encodes_the_sorted_tables():
    """The incrementally kept encoding equals the defining one: every (key ‖ commitment) and
    rated key in sorted key order."""
    import hashlib
    import struct

    c = ReputationContract(4, CFG)
    c.execute([_commit(2, 1, 9), _commit(0, 3, 300), _commit(0, 1, 7), _record(0, 1, 7, True)], 0)
    c.execute([_record(2, 1, 9, False), _commit(1, 2, 5)], 1)
    parts = [
        struct.pack(">q", c.height),
        c.table.short.astype(">f8").tobytes(),
        c.table.long.astype(">f8").tobytes(),
    ]
    parts += [struct.pack(">HHQ", *k) + c.commitments[k] for k in sorted(c.commitments)]
    parts += [struct.pack(">HHQ", *k) for k in sorted(c.rated)]
    parts.append(struct.pack(">Q", c.blocks_executed))
    parts += [struct.pack(">I", j) for j in sorted(c.known)]  # nothing is waiting
    assert not c.waiting and len(c.rated) == 2
    assert c.state_digest() == hashlib.sha256(b"".join(parts)).digest()
