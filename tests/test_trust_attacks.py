"""The security review's findings, one named test each: a replayed VIEW-CHANGE, signatures
from another chain, ledger rewrites without a quorum's keys, seed-derived keys, a forged
fast-sync block, a whitewash that replay would undo, and smaller integrity holes."""

from __future__ import annotations

import dataclasses
import json
import sqlite3

import numpy as np
import pytest
from ledger_writer import N, extend, make_block, new_ledger, order_sign
from trust_helpers import offload

from skyfleet.config import TrustConfig
from skyfleet.trust.blocks import Batch, Block, vote_bytes
from skyfleet.trust.chain import TrustLayer
from skyfleet.trust.contract import ReputationContract
from skyfleet.trust.genesis import make_genesis
from skyfleet.trust.identity import Consortium
from skyfleet.trust.ledger import Ledger, LedgerError
from skyfleet.trust.network import constant_link
from skyfleet.trust.pbft import NewView, PbftInstance, ViewChange, Vote, nv_bytes, vc_bytes
from skyfleet.trust.sync import ChainView, SyncError
from skyfleet.trust.tx import CommitmentTx, OffloadRecord, TxError, decode_tx

CFG = TrustConfig()
SEED = 11


def _bound(n=4, seed=7, nonce=b"\0" * 16):
    cons = Consortium.deterministic_for_tests(n, seed)
    make_genesis(cons, CFG, n, nonce)
    return cons


# -- PBFT: messages are bound to their instance and chain ---------------------------------


def test_view_changes_replayed_from_an_earlier_round_do_not_make_a_new_view():
    """The review's attack: honest replicas' VIEW-CHANGEs for view 1 of round 0 (signed, no
    prepared certificate), replayed by the Byzantine primary of view 1 inside a NEW-VIEW for
    round 1, took round 1 over with no timeout. They are now refused: a VIEW-CHANGE counts only
    for the instance it was signed for."""
    cons = _bound()
    mem = cons.membership()
    members = (0, 1, 2, 3)  # view 1's primary is node 1 (Byzantine)

    def inst(node, r):
        return PbftInstance(
            cons.identities[node],
            (r, 0),
            members,
            mem,
            Batch(r, 0, 4, 1000 * r + node, ()),
            view_timeout_s=0.05,
        )

    old = {}
    for node in (0, 2, 3):  # round 0: the primary is silent, honest replicas time out
        p = inst(node, 0)
        p.start(0.0)
        outs = p.on_timer(1.0)
        old[node] = next(o.msg for o in outs if isinstance(getattr(o, "msg", None), ViewChange))
    assert all(vc.inst == (0, 0) and vc.new_view == 1 and vc.cert is None for vc in old.values())
    byz = cons.identities[1]
    target = inst(2, 1)
    target.start(0.0)
    batch = Batch(1, 0, 4, 99_999, ())
    own = ViewChange((1, 0), 1, None, 1, byz.sign(vc_bytes((1, 0), 1, None)))
    nv = NewView(
        (1, 0),
        1,
        (old[0], own, old[3]),
        batch,
        1,
        byz.sign(nv_bytes((1, 0), 1, batch.digest)),
        byz.sign(vote_bytes(b"P", 1, 0, 1, batch.digest)),
    )
    before = target.stats.rejected_msgs
    assert target.on_message(nv, 0.01) == []
    assert target.view == 0 and 1 not in target.accepted
    assert target.stats.rejected_msgs == before + 1
    # replayed directly, the old VIEW-CHANGEs are refused too (no f+1 "ahead" evidence)
    for vc in (old[0], old[3]):
        target.on_message(vc, 0.02)
    assert target.view == 0 and not target.in_view_change


def test_a_signature_from_another_chain_never_verifies():
    """Same keys, another genesis (another run): a vote signed for one chain is refused by the
    other's membership."""
    a = _bound(nonce=b"a" * 16)
    b = _bound(nonce=b"b" * 16)
    assert a.chain_id != b.chain_id
    msg = vote_bytes(b"C", 0, 0, 0, bytes(32))
    sig = a.identities[0].sign(msg)
    assert a.membership().verify(0, sig, msg)
    assert not b.membership().verify(0, sig, msg)


def test_bounded_state_and_valid_phases_only():
    cons = _bound()
    mem = cons.membership()
    p = PbftInstance(
        cons.identities[0], (0, 0), (0, 1, 2, 3), mem, Batch(0, 0, 4, 0, ()), view_timeout_s=1
    )
    byz = cons.identities[3]
    for k in range(500):  # one member floods votes for arbitrary digests
        d = k.to_bytes(32, "big")
        p.on_message(Vote(b"P", (0, 0), 0, d, 3, byz.sign(vote_bytes(b"P", 0, 0, 0, d))), 0.0)
    assert sum(3 in box for box in p.votes.values()) == 64
    d = bytes(32)
    for phase, view in ((b"X", 0), (b"P", 10_000)):
        sig = byz.sign(vote_bytes(phase, 0, 0, view, d))
        p.on_message(Vote(phase, (0, 0), view, d, 3, sig), 0.0)
    assert not any(k[0] == b"X" or k[1] == 10_000 for k in p.votes)


# -- the ledger: no rewrite without a quorum's keys ----------------------------------------


def _relinked(src: str, dst: str, order: list[int]) -> Ledger:
    """The attacker's rewrite: the blocks of `src` in `order`, re-linked at new heights (fresh
    headers and hashes, the original commit QCs and order certificates kept — it holds no
    quorum's keys), under the same genesis, with no checkpoints."""
    led = Ledger.open(src)
    out = Ledger.create(dst, led.genesis)
    for b in (led.block(h) for h in order):
        out.append(dataclasses.replace(b, height=out.head_height + 1, prev_hash=out.head_hash))
    return out


@pytest.mark.parametrize(
    "name, order, bad_at",
    [
        ("removal", [0, 1, 2, 4, 5], 3),
        ("reorder", [0, 1, 3, 2, 4], 2),
        ("duplicate", [0, 1, 2, 2, 3], 3),
    ],
)
def test_removed_reordered_or_duplicated_blocks_fail_at_the_exact_height(
    tmp_path, name, order, bad_at
):
    src = str(tmp_path / "src.db")
    led, cons = new_ledger(src, SEED)
    extend(led, cons, ReputationContract(N, CFG), 6)
    led.close()
    res = _relinked(src, str(tmp_path / f"{name}.db"), order).verify()
    assert not res.ok and res.height == bad_at, res
    assert "order certificate" in res.reason


def test_a_duplicated_batch_with_a_fresh_order_certificate_is_still_refused(tmp_path):
    """Even a quorum that re-signs the order cannot put one batch in the chain twice."""
    led, cons = new_ledger(str(tmp_path / "d.db"), SEED)
    extend(led, cons, ReputationContract(N, CFG), 3)
    dup = led.block(1)
    led.append(
        order_sign(cons, dataclasses.replace(dup, height=3, prev_hash=led.head_hash, order_sigs=()))
    )
    res = led.verify()
    assert not res.ok and res.height == 3 and "(round, shard) = (1, 0)" in res.reason


def test_tail_truncation_is_reported_as_unconfirmed_heights(tmp_path, capsys):
    from skyfleet.cli import main as cli_main

    p = str(tmp_path / "t.db")
    led, cons = new_ledger(p, SEED)
    extend(led, cons, ReputationContract(N, CFG), 25)
    led.close()
    res = Ledger.open(p).verify()
    assert res.ok and res.confirmed_height == 19 and list(res.unconfirmed) == list(range(20, 25))
    assert cli_main(["ledger", "verify", p]) == 0
    out = capsys.readouterr().out
    assert "checkpointed through height 19" in out and "heights 20-24 unconfirmed" in out
    # cutting below the last checkpoint leaves its checkpoint without a block: refused
    c = sqlite3.connect(p)
    c.execute("DELETE FROM blocks WHERE height >= 15")
    c.execute("DELETE FROM txs WHERE height >= 15")
    c.commit()
    c.close()
    res = Ledger.open(p).verify()
    assert not res.ok and res.height == 19 and "checkpoint without a matching block" in res.reason


def test_editing_the_trust_parameters_breaks_the_genesis_signature(tmp_path, capsys):
    """The review's meta edit: set checkpoint_blocks to 10⁶ and delete the checkpoints. The
    parameters are in the CA-signed genesis now: the edited ledger does not open."""
    from skyfleet.cli import main as cli_main
    from skyfleet.trust.genesis import Genesis

    p = str(tmp_path / "m.db")
    led, cons = new_ledger(p, SEED)
    extend(led, cons, ReputationContract(N, CFG), 12)
    g = led.genesis
    led.close()
    doc = json.loads(g.params)
    doc["trust"]["checkpoint_blocks"] = 10**6
    forged = dataclasses.replace(g, params=json.dumps(doc, sort_keys=True).encode())
    c = sqlite3.connect(p)
    c.execute("UPDATE meta SET value=? WHERE key='genesis'", (forged.encode(),))
    c.execute("DELETE FROM checkpoints")
    c.commit()
    c.close()
    assert not Genesis.decode(forged.encode()).check()
    with pytest.raises(LedgerError, match="genesis record not signed"):
        Ledger.open(p)
    assert cli_main(["ledger", "verify", p]) == 1
    assert "genesis" in capsys.readouterr().out


def test_an_honest_unweighted_ledger_verifies(tmp_path):
    """The contract's weighting setting is in the signed genesis, and verify replays with it."""

    def link(pos, rng):
        return constant_link(2e6, 1e-4, 0.0, 0.1), np.ones((5, 5))

    layer = TrustLayer(
        5, CFG, seed=3, link_fn=link, weighted_feedback=False, ledger_path=str(tmp_path / "u.db")
    )
    pos = np.c_[np.zeros((5, 2)), np.full(5, 60.0)]
    for r in range(12):
        offload(layer, r, r % 5, (r + 1) % 5, r, ok=r % 3 != 0)
        offload(layer, r, (r + 2) % 5, (r + 1) % 5, 100 + r)
        layer.step(2.0 * r, pos)
    assert layer.ledger.weighted_feedback is False
    res = layer.verify()
    assert res.ok and res.confirmed_height >= 9, res


def test_canonical_decoding_refuses_other_flag_bytes():
    cons = _bound()
    rec = OffloadRecord(
        1, 0, 1, 5, 1, bytes(32), True, True, True, 1e9, 0.1, bytes(16), 1e9, 1.0
    ).signed(cons.identities[0])
    raw = bytearray(rec.to_bytes())
    assert decode_tx(bytes(raw)) == rec
    flag = 1 + 4 + 2 + 2 + 8 + 8 + 32  # kind slot req prov task price hash → success byte
    assert raw[flag] == 1
    raw[flag] = 2
    with pytest.raises(TxError, match="flag bytes"):
        decode_tx(bytes(raw))


def test_a_commitment_naming_a_huge_node_id_does_not_grow_the_tables():
    c = ReputationContract(4, CFG)
    rep = c.execute([CommitmentTx(0, 65535, 1, 1, 1, bytes(32))], 0)
    assert rep.ignored == {"unknown-node": 1} and c.table.n == 4


# -- keys ------------------------------------------------------------------------------


def test_the_ca_key_of_a_run_is_not_derivable_from_its_seed(tmp_path):
    layer = TrustLayer(4, CFG, seed=0, ledger_path=str(tmp_path / "k.db"))
    ca = Ledger.open(str(tmp_path / "k.db")).ca_public
    assert not layer.consortium.deterministic
    derived = {Consortium.deterministic_for_tests(4, s).ca.public for s in range(2000)}
    assert ca not in derived
    again = TrustLayer(4, CFG, seed=0)
    assert again.genesis.ca_public != ca and again.genesis.chain_id != layer.genesis.chain_id


def test_a_key_store_round_trips_and_test_keys_are_refused_by_it(tmp_path):
    layer = TrustLayer(4, CFG, seed=0, keys=str(tmp_path / "keys"))
    again = TrustLayer(4, CFG, seed=5, keys=str(tmp_path / "keys"))
    assert again.genesis.ca_public == layer.genesis.ca_public
    assert again.genesis.chain_id != layer.genesis.chain_id  # another run: another chain
    assert (tmp_path / "keys" / "ca.key").stat().st_mode & 0o077 == 0
    with pytest.raises(ValueError, match="not written to a key store"):
        Consortium.deterministic_for_tests(4, 0).save(tmp_path / "nope")


def test_two_ledger_runs_with_one_seed_have_other_keys_and_the_same_metrics(cli_here, tmp_path):
    outs = []
    for k in range(2):
        r = cli_here(
            "run", "--slots", "8", "--seed", "4", "--json", "--ledger", str(tmp_path / f"{k}.db")
        )
        assert r.returncode == 0, r.stderr
        d = json.loads(r.stdout)
        d.pop("wall_s"), d.pop("ledger")
        outs.append(d)
    cas = [Ledger.open(str(tmp_path / f"{k}.db")).ca_public for k in range(2)]
    assert cas[0] != cas[1]
    heads = [d.pop("ledger_head") for d in outs]
    assert heads[0]["height"] == heads[1]["height"] == outs[0]["blocks"] - 1
    assert heads[0]["hash"] != heads[1]["hash"]  # other keys: another chain
    assert outs[0] == outs[1]


def test_a_ledger_cut_back_past_its_checkpoint_verifies_alone_but_not_against_its_head(
    cli_here, tmp_path
):
    """Every prefix of a ledger verifies; the head a run reports pins where it ended."""
    db, other = tmp_path / "a.db", tmp_path / "b.db"
    heads = []
    for path in (db, other):
        r = cli_here("run", "--slots", "30", "--seed", "2", "--ledger", str(path), "--json")
        assert r.returncode == 0, r.stderr
        heads.append(json.loads(r.stdout)["ledger_head"])
    head = f"{heads[0]['height']}:{heads[0]['hash']}"
    r = cli_here("ledger", "verify", str(db), "--head", head)
    assert r.returncode == 0 and "as pinned" in r.stdout, r.stdout
    led = Ledger.open(str(db))
    assert (led.head_height, led.head_hash.hex()) == (heads[0]["height"], heads[0]["hash"])
    cp = led.latest_checkpoint()
    led.close()
    assert cp is not None and cp.height < heads[0]["height"]
    cut = cp.height - 2  # back past the last checkpoint
    with sqlite3.connect(db) as c:
        for table in ("blocks", "txs", "checkpoints"):
            c.execute(f"DELETE FROM {table} WHERE height > ?", (cut,))
    alone = cli_here("ledger", "verify", str(db))
    assert alone.returncode == 0, alone.stdout  # the prefix is a valid chain on its own
    r = cli_here("ledger", "verify", str(db), "--head", head)
    assert r.returncode == 1 and len(r.stdout.strip().splitlines()) == 1
    assert f"ends at height {cut}:" in r.stdout and "short of the pinned head" in r.stdout
    r = cli_here("ledger", "verify", str(other), "--head", f"{cut}:{heads[0]['hash']}")
    assert r.returncode == 1 and f"block {cut} is" in r.stdout  # another chain
    for bad in ("12", "x:ab", f"3:{'0' * 62}"):
        r = cli_here("ledger", "verify", str(db), "--head", bad)
        assert r.returncode == 2 and "--head" in r.stderr and "Traceback" not in r.stderr


# -- fast sync and replay --------------------------------------------------------------


def test_fast_sync_refuses_a_forged_block_from_one_byzantine_peer():
    """The review's attack: one Byzantine peer serves a block whose header claims a shard of 1
    (so its lone signature is a "quorum") carrying 20 records with no valid signature; it
    drove an honest node's reputation from 0.5 to 0.064. Now the block is refused."""
    cons = _bound(n=4, seed=SEED)
    view = ChainView(cons.membership(), CFG, 4)
    good = make_block(cons, 0, view.head_hash)
    view.append(good)
    recs = tuple(
        OffloadRecord(
            1, 0, 2, 1000 + i, 1, bytes(32), False, False, False, 1e9, 0.1, bytes(16), 1e9, 1.0,
            bytes(64),
        ).to_bytes()
        for i in range(20)
    )  # fmt: skip
    for shard_n, signed_records in ((1, False), (4, False), (1, True)):
        txs = recs
        if signed_records:
            txs = tuple(decode_tx(t).signed(cons.identities[0]).to_bytes() for t in recs)
        batch = Batch(1, 0, shard_n, 2000, txs)
        qc = ((3, cons.identities[3].sign(vote_bytes(b"C", 1, 0, 0, batch.digest))),)
        forged = Block(1, view.head_hash, batch, 0, 3, qc)
        with pytest.raises(SyncError):
            view.append(forged)
    assert view.height == 1 and view.contract.score[2] == pytest.approx(CFG.r_init)


def test_a_whitewash_is_on_the_ledger_and_replay_equals_the_live_state(tmp_path):
    """A rejoined identity starts live at min(R_init, old); the membership change is on the
    ledger with its height, so a replay gives the same, the ledger verifies past the next
    checkpoint, and a view rebuilt from the ledger accepts history signed by the revoked id."""

    def link(pos, rng):
        return constant_link(2e6, 1e-4, 0.0, 0.1), np.ones((pos.shape[0],) * 2)

    layer = TrustLayer(5, CFG, seed=4, link_fn=link, ledger_path=str(tmp_path / "w.db"))
    pos = np.c_[np.zeros((6, 2)), np.full(6, 60.0)]
    for r in range(8):
        offload(layer, r, 0, 4, r, ok=False)
        layer.step(2.0 * r, pos[:5])
    sunk = float(layer.reputation[4])
    assert sunk < CFG.r_init - 0.1
    new = layer.whitewash(4)
    for r in range(8, 16):
        offload(layer, r, 1, new, r)
        layer.step(2.0 * r, pos)
    res = layer.verify()
    assert res.ok and res.confirmed_height >= 9, res
    replay = layer.chain_view()
    np.testing.assert_allclose(replay.contract.score, layer.contract.score, rtol=0, atol=0)
    assert replay.contract.state_digest() == layer.contract.state_digest()
    again = Ledger.open(str(tmp_path / "w.db"))
    assert [c.old_id for c in again.changes] == [4] and again.changes[0].new_id == new


def test_run_keys_reuses_a_key_store_and_refuses_a_bad_one(cli_here, tmp_path):
    keys = tmp_path / "keys"
    cas = []
    for k in range(2):
        db = str(tmp_path / f"k{k}.db")
        r = cli_here("run", "--slots", "3", "--ledger", db, "--keys", str(keys), "--json")
        assert r.returncode == 0, r.stderr
        cas.append(Ledger.open(db).ca_public)
    assert cas[0] == cas[1] and (keys / "ca.key").is_file()
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "notes.txt").write_text("x")
    r = cli_here("run", "--slots", "3", "--keys", str(junk))
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert "not a skyfleet key store" in r.stderr
    r = cli_here("run", "--slots", "3", "--no-chain", "--keys", str(keys))
    assert r.returncode == 2 and "--keys needs the chain on" in r.stderr


def test_a_ledger_re_signed_under_another_ca_is_refused_when_the_ca_is_pinned(tmp_path, capsys):
    from skyfleet.cli import main as cli_main

    real, cons = new_ledger(str(tmp_path / "real.db"), SEED)
    extend(real, cons, ReputationContract(N, CFG), 4)
    ca = real.ca_public.hex()
    real.close()
    fake, fcons = new_ledger(str(tmp_path / "fake.db"), SEED + 1)  # everything re-signed
    extend(fake, fcons, ReputationContract(N, CFG), 4)
    fake.close()
    assert cli_main(["ledger", "verify", str(tmp_path / "real.db"), "--ca", ca]) == 0
    assert f"(CA {ca})" in capsys.readouterr().out
    assert cli_main(["ledger", "verify", str(tmp_path / "fake.db")]) == 0  # self-consistent
    capsys.readouterr()
    assert cli_main(["ledger", "verify", str(tmp_path / "fake.db"), "--ca", ca]) == 1
    assert "is not the pinned --ca" in capsys.readouterr().out
    assert cli_main(["ledger", "verify", str(tmp_path / "fake.db"), "--ca", "zz"]) == 2


@pytest.mark.parametrize("byzantine,placed", [((3,), True), ((2, 3), False)])
def test_a_shard_with_more_than_f_byzantine_places_no_block_that_fails_verify(
    byzantine, placed
) -> None:
    """Four nodes in one shard (f = 1, quorum 3). With one double-voter the honest three
    certify every block. With two, PBFT still decides (their votes complete the QC), but only
    two honest members could sign the order certificate: the block is not placed, the ledger
    stays valid, and the round's 8 transactions (4 commitments + 4 records) stay queued."""
    layer = TrustLayer(4, CFG, seed=3, adversary={j: "double" for j in byzantine}, flat=True)
    pos = np.c_[np.arange(4) * 50.0, np.zeros(4), np.full(4, 80.0)]
    for req in range(4):
        offload(layer, 0, req, (req + 1) % 4, req + 1)
    rep = layer.step(0.0, pos)
    assert layer.verify().ok
    assert (len(rep.blocks) == 1) is placed
    assert rep.failed_shards == (0 if placed else 1)
    assert len(layer.mempool) == (0 if placed else 8)
