"""Identities, membership, transactions, the reputation contract and the commitment audit."""

from __future__ import annotations

import dataclasses

import pytest

from skyfleet.config import TrustConfig
from skyfleet.trust.audit import CommittedParams, audit, commitment, infer_cpu_hz
from skyfleet.trust.contract import RATING_WAIT_BLOCKS, ReputationContract
from skyfleet.trust.identity import Consortium, ConsortiumCA, Identity
from skyfleet.trust.tx import (
    CommitmentTx,
    OffloadRecord,
    decode_tx,
    verify_tx,
)

CFG = TrustConfig()
SALT = bytes(range(16))
P = CommittedParams(1.5e9, 0.1)


def test_keys_are_deterministic_per_seed():
    a, b, c = (
        Consortium.deterministic_for_tests(3, 1),
        Consortium.deterministic_for_tests(3, 1),
        Consortium.deterministic_for_tests(3, 2),
    )
    assert a.identities[2].public_bytes == b.identities[2].public_bytes
    assert a.identities[2].public_bytes != c.identities[2].public_bytes
    assert a.record.check()


def test_membership_record_must_be_signed_by_the_ca():
    cons = Consortium.deterministic_for_tests(3, 1)
    rogue = ConsortiumCA.from_seed(b"x" * 32).issue(5, list(cons.identities.values()))
    mem = cons.membership()
    try:
        mem.admit(rogue)
        raise AssertionError("rogue record admitted")
    except ValueError:
        pass


def _commit(cons, req, prov, task, params=P):
    return CommitmentTx(3, req, prov, task, 1_500_000, commitment(params, SALT)).signed(
        cons.identities[prov]
    )


def _record(cons, req, prov, task, *, ok=True, f=P.f_alloc_hz, t=1.0, cycles=1.5e9):
    return OffloadRecord(
        3, req, prov, task, 1_500_000, b"\x11" * 32, ok, ok, ok, f, P.p_tx_w, SALT, cycles, t
    ).signed(cons.identities[req])


def test_tx_encoding_is_deterministic_round_trips_and_fits_budget():
    cons = Consortium.deterministic_for_tests(4, 1)
    c, r = _commit(cons, 0, 1, 42), _record(cons, 0, 1, 42)
    for tx in (c, r):
        raw = tx.to_bytes()
        assert decode_tx(raw) == tx and decode_tx(raw).to_bytes() == raw
        assert len(raw) <= CFG.tx_size_bytes
    assert (CommitmentTx.SIZE, OffloadRecord.SIZE) == (121, 172)


def test_sybil_identities_and_forged_signatures_are_rejected_and_counted():
    cons = Consortium.deterministic_for_tests(4, 1)
    mem = cons.membership()
    sybil = Identity.from_seed(9, b"s" * 32)  # an outsider's self-made identity
    forged = CommitmentTx(3, 0, 9, 1, 1, commitment(P, SALT)).signed(sybil)
    assert not verify_tx(forged, mem)
    # an insider's id with a key the CA never admitted
    impostor = Identity.from_seed(1, b"i" * 32)
    fake = CommitmentTx(3, 0, 1, 1, 1, commitment(P, SALT)).signed(impostor)
    assert not verify_tx(fake, mem)
    tampered = dataclasses.replace(_commit(cons, 0, 1, 1), price_micro=9)
    assert not verify_tx(tampered, mem)
    assert verify_tx(_commit(cons, 0, 1, 1), mem)
    assert mem.rejected == 3
    assert mem.rejected_by_reason == {"unknown-identity": 1, "bad-signature": 2}


def test_whitewashing_rejoin_starts_at_r_init_and_old_id_is_revoked():
    cons = Consortium.deterministic_for_tests(4, 1)
    mem = cons.membership()
    k = ReputationContract(4, CFG)
    for t in range(10):  # node 3 is bad: it collects failure feedback
        k.execute([_commit(cons, 0, 3, t), _record(cons, 0, 3, t, ok=False)])
    assert k.score[3] < CFG.r_init
    new = cons.rejoin(3, 4, seed=1)
    mem.admit(cons.record)
    k.admit_new(4, rejoin_of=3)
    assert k.score[4] == pytest.approx(k.score[3])  # the sunk score follows the rejoin
    k.admit_new(5)
    assert k.score[5] == CFG.r_init  # a genuinely new node starts at R_init
    good = ReputationContract(4, CFG)
    for t in range(10):
        good.execute([_commit(cons, 0, 2, t), _record(cons, 0, 2, t)])
    good.admit_new(4, rejoin_of=2)
    assert good.score[2] > CFG.r_init and good.score[4] == CFG.r_init  # good history is lost
    assert not mem.is_member(3)
    assert not verify_tx(_commit(Consortium.deterministic_for_tests(4, 1), 0, 3, 99), mem)
    assert verify_tx(CommitmentTx(3, 0, 4, 1, 1, commitment(P, SALT)).signed(new), mem)


def test_contract_is_deterministic_and_needs_a_commitment():
    cons = Consortium.deterministic_for_tests(4, 1)
    txs = [_commit(cons, 0, 1, 1), _record(cons, 0, 1, 1), _record(cons, 2, 1, 7, ok=False)]
    a, b = ReputationContract(4, CFG), ReputationContract(4, CFG)
    ra = a.execute(txs, 0)
    b.execute(txs, 0)
    assert a.state_digest() == b.state_digest()
    # the record without a commitment waits (it moves nothing) ...
    assert ra.applied == 1 and ra.ignored == {} and set(a.waiting) == {(2, 1, 7)}
    assert a.execute([_record(cons, 0, 1, 1)]).ignored == {"duplicate-rating": 1}
    # ... and expires, counted, after RATING_WAIT_BLOCKS blocks with no commitment
    reports = [a.execute([], h) for h in range(2, 2 + RATING_WAIT_BLOCKS)]
    assert sum(r.ignored.get("no-commitment", 0) for r in reports) == 1 and not a.waiting
    assert a.totals.ignored["no-commitment"] == 1


def test_a_record_ordered_before_its_commitment_waits_for_it():
    """Same round, provider's commitment in a higher-numbered shard: the record's block comes
    first. It waits, and is applied when the commitment executes (within the bound)."""
    cons = Consortium.deterministic_for_tests(4, 1)
    c = ReputationContract(4, CFG)
    c.execute([_record(cons, 2, 1, 7, ok=False)], 0)
    assert c.score[1] == pytest.approx(CFG.r_init)
    for h in range(1, RATING_WAIT_BLOCKS - 1):
        c.execute([], h)
    rep = c.execute([_commit(cons, 2, 1, 7)], RATING_WAIT_BLOCKS - 1)
    assert rep.applied == 1 and not c.waiting
    assert c.score[1] == pytest.approx(0.4 * 0.7 * 0.5 + 0.6 * 0.95 * 0.5)


def test_audit_detects_a_lie_about_cpu_frequency():
    cmt = commitment(P, SALT)
    cycles = 3e9
    assert infer_cpu_hz(cycles, 2.0) == 1.5e9
    assert audit(cmt, P, SALT, cycles, 2.0) == "ok"
    assert audit(cmt, P, SALT, cycles, 4.0) == "lie"  # ran at 0.75 GHz, committed 1.5 GHz
    assert audit(cmt, CommittedParams(0.7e9, 0.1), SALT, cycles, 4.0) == "bad-opening"


def test_verified_lie_gets_the_severe_deduction():
    cons = Consortium.deterministic_for_tests(4, 1)
    k = ReputationContract(4, CFG)
    rep = k.execute([_commit(cons, 0, 1, 1), _record(cons, 0, 1, 1, t=4.0, cycles=3e9)])
    assert rep.lies == 1
    honest_fail = ReputationContract(4, CFG)
    honest_fail.execute([_commit(cons, 0, 2, 1), _record(cons, 0, 2, 1, ok=False)])
    # the severe deduction (β_s·R_penalty) exceeds a plain failure feedback (β_s·R_s)
    assert k.score[1] < honest_fail.score[2] < CFG.r_init


def test_bad_mouthing_colluders_cannot_sink_an_honest_node():
    """3 colluders (6, 7, 8) who are themselves caught dropping tasks rate honest node 0 as
    failed after every task it serves them; 5 honest requesters rate it truthfully."""
    n = 9
    cons = Consortium.deterministic_for_tests(n, 1)
    results = {}
    for weighted in (True, False):
        k = ReputationContract(n, CFG, weighted=weighted)
        task = 0
        for _ in range(30):
            txs = []
            for col in (6, 7, 8):  # colluders misbehave as providers for honest requesters
                task += 1
                txs += [_commit(cons, 1, col, task), _record(cons, 1, col, task, ok=False)]
            for req in (1, 2, 3, 4, 5):
                task += 1
                txs += [_commit(cons, req, 0, task), _record(cons, req, 0, task)]
            for col in (6, 7, 8):
                task += 1
                txs += [_commit(cons, col, 0, task), _record(cons, col, 0, task, ok=False)]
            k.execute(txs)
        results[weighted] = k.score.copy()
    s = results[True]
    assert s[0] > CFG.r_init and s[0] > s[[6, 7, 8]].max()
    assert results[False][0] < s[0]  # the weighting is what protects it


def test_memoised_verification_answers_only_the_exact_triple():
    from skyfleet.trust.identity import clear_verified_cache, verify_sig

    cons = Consortium.deterministic_for_tests(3, 5)
    cons.bind(b"chain-a")
    mem = cons.membership()
    sig = cons.identities[1].sign(b"vote")  # made here: remembered as verified
    assert mem.verify(1, sig, b"vote")
    assert not mem.verify(2, sig, b"vote")  # another signer's key
    assert not mem.verify(1, sig, b"vote!")  # other bytes
    assert not mem.verify(1, bytes([sig[0] ^ 1]) + sig[1:], b"vote")
    other = Consortium.deterministic_for_tests(3, 5)
    other.bind(b"chain-b")
    om = other.membership()
    assert not om.verify(1, sig, b"vote")  # another chain
    assert mem.rejected == 3 and om.rejected == 1
    clear_verified_cache()  # a fresh process verifies for real, and agrees
    assert mem.verify(1, sig, b"vote")
    pub = cons.identities[1].public_bytes
    assert verify_sig(pub, sig, b"SKYSIG1" + bytes([7]) + b"chain-a" + b"vote")


def test_both_signing_backends_give_the_rfc8032_signature():
    """RFC 8032 section 7.1, TEST 1 (empty message) and TEST 2 (one byte 0x72): libsodium (where
    the system has it) and the `cryptography` package sign each to the published bytes, and
    `Identity.sign` gives the same signature whichever backend it uses."""
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    from skyfleet.trust import identity

    vectors = [
        (
            "9d61b19deffd5a60ba844af492ec2cc44449c5697b326919703bac031cae7f60",
            "d75a980182b10ab7d54bfed3c964073a0ee172f3daa62325af021a68f707511a",
            b"",
            "e5564300c360ac729086e2cc806e828a84877f1eb8e5d974d873e06522490155"
            "5fb8821590a33bacc61e39701cf9b46bd25bf5f0595bbe24655141438e7a100b",
        ),
        (
            "4ccd089b28ff96da9db6c346ec114e0f5b8a319f35aba624da8cf6ed4fb8a6fb",
            "3d4017c3e843895a92b70aa74d1b7ebc9c982ccf2ec4968cc0cd55f12af4660c",
            b"\x72",
            "92a009a9f0d4cab8720e820b5f642540a2b27b5416503f8fb3762223ebdb69da"
            "085ac1e43e15996e458f3613d0f11d8c387b2eaeb4302aeeb00d291612bb0c00",
        ),
    ]
    for seed, pub, msg, sig in vectors:
        key = Ed25519PrivateKey.from_private_bytes(bytes.fromhex(seed))
        assert key.sign(msg).hex() == sig
        if identity._sodium_sign is not None:
            assert identity._sodium_sign(bytes.fromhex(seed + pub), msg).hex() == sig
    ident = Identity.from_seed(4, bytes(32))
    ident.chain_id = b"chain-a"
    with_default = ident.sign(b"vote")
    saved, identity._sodium_sign = identity._sodium_sign, None
    try:
        assert ident.sign(b"vote") == with_default  # through `cryptography`
    finally:
        identity._sodium_sign = saved
    identity.clear_verified_cache()  # verified for real under the key's public half
    assert identity.verify_sig(
        ident.public_bytes, with_default, identity.signed_bytes(b"chain-a", b"vote")
    )
