"""Ledger: hash chain, Merkle roots, checkpoints, tamper detection at the exact height,
crash safety under kill -9, and the `skyfleet ledger verify` command."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
from ledger_writer import N, extend, make_block, new_ledger

from skyfleet.cli import main as cli_main
from skyfleet.config import TrustConfig
from skyfleet.trust.blocks import decode_qc, encode_qc
from skyfleet.trust.contract import ReputationContract
from skyfleet.trust.identity import Consortium
from skyfleet.trust.ledger import Ledger, LedgerError
from skyfleet.trust.merkle import merkle_root
from skyfleet.trust.tx import decode_tx

SEED = 11
WRITER = Path(__file__).with_name("ledger_writer.py")


def _ledger(path, blocks=25):
    led, cons = new_ledger(str(path), SEED)
    extend(led, cons, ReputationContract(N, TrustConfig()), blocks)
    return led


def test_merkle_root_distinguishes_order_and_odd_lists():
    a, b, c = b"a", b"b", b"c"
    assert merkle_root([a, b, c]) != merkle_root([a, c, b])
    assert merkle_root([a, b]) != merkle_root([a, b, b])
    assert merkle_root([a, b, c]) != merkle_root([a, b, c, c])


def test_file_ledger_is_wal_and_full_sync(tmp_path):
    led = _ledger(tmp_path / "l.db", 3)
    assert led.conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert led.conn.execute("PRAGMA synchronous").fetchone()[0] == 2  # FULL


def test_clean_ledger_verifies_with_checkpoints(tmp_path):
    led = _ledger(tmp_path / "l.db", 25)
    res = led.verify()
    assert res.ok and res.blocks == 25
    assert led.latest_checkpoint().height == 19
    mem, _ = new_ledger(":memory:", SEED)
    assert mem.verify().ok


def test_append_rejects_a_block_that_does_not_extend_the_head(tmp_path):
    led = _ledger(tmp_path / "l.db", 2)
    cons = Consortium.deterministic_for_tests(N, SEED)
    with pytest.raises(LedgerError):
        led.append(make_block(cons, 5, led.head_hash))


def test_a_batch_of_appends_is_one_transaction(tmp_path):
    """Blocks appended inside `batch()` are on disk together when it ends (another connection
    sees none before), and none of them — the head back where it was — if it raised."""
    path = tmp_path / "l.db"
    led = _ledger(path, 2)
    cons = Consortium.deterministic_for_tests(N, SEED)
    cons.bind(led.chain_id)
    contract = ReputationContract(N, TrustConfig())
    for b in led.blocks_from(0):
        contract.execute([decode_tx(t) for t in b.batch.txs], b.height)
    reader = sqlite3.connect(path)
    with led.batch():
        extend(led, cons, contract, 3)
        assert led.head_height == 4
        assert reader.execute("SELECT COUNT(*) FROM blocks").fetchone()[0] == 2
    assert reader.execute("SELECT COUNT(*) FROM blocks").fetchone()[0] == 5
    head = led.head_height, led.head_hash
    with pytest.raises(LedgerError), led.batch():
        extend(led, cons, contract, 2)
        led.append(make_block(cons, 9, led.head_hash))  # does not extend: the batch fails
    assert (led.head_height, led.head_hash) == head
    assert reader.execute("SELECT MAX(height) FROM blocks").fetchone()[0] == 4
    res = Ledger.open(str(path)).verify()
    assert res.ok and res.blocks == 5


def _tamper(path, sql, params=()):
    c = sqlite3.connect(path)
    c.execute(sql, params)
    c.commit()
    c.close()


def test_edited_transaction_field_detected_at_its_height(tmp_path):
    p = str(tmp_path / "l.db")
    _ledger(p).close()
    c = sqlite3.connect(p)
    body = bytearray(c.execute("SELECT body FROM txs WHERE height=7 AND idx=1").fetchone()[0])
    c.close()
    body[20] ^= 0x01  # inside the task id / price fields
    _tamper(p, "UPDATE txs SET body=? WHERE height=7 AND idx=1", (bytes(body),))
    res = Ledger.open(p).verify()
    assert not res.ok and res.height == 7 and "Merkle" in res.reason


def test_edited_header_detected_at_its_height(tmp_path):
    p = str(tmp_path / "l.db")
    _ledger(p).close()
    c = sqlite3.connect(p)
    hdr = bytearray(c.execute("SELECT header FROM blocks WHERE height=12").fetchone()[0])
    c.close()
    hdr[75] ^= 0x40  # the timestamp
    _tamper(p, "UPDATE blocks SET header=? WHERE height=12", (bytes(hdr),))
    res = Ledger.open(p).verify()
    assert not res.ok and res.height == 12 and "hash" in res.reason


def test_flipped_byte_in_file_detected_at_its_height(tmp_path):
    p = str(tmp_path / "l.db")
    led = _ledger(p)
    target = led.block(16).batch.txs[2]
    led.close()
    raw = bytearray(open(p, "rb").read())
    at = raw.find(target)
    assert at > 0
    raw[at + 130] ^= 0xFF  # inside the signature
    open(p, "wb").write(bytes(raw))
    res = Ledger.open(p).verify()
    assert not res.ok and res.height == 16, res


def test_swapped_checkpoints_detected_at_first_height(tmp_path):
    p = str(tmp_path / "l.db")
    _ledger(p).close()
    c = sqlite3.connect(p)
    a = c.execute(
        "SELECT block_hash, state_digest, sigs FROM checkpoints WHERE height=9"
    ).fetchone()
    b = c.execute(
        "SELECT block_hash, state_digest, sigs FROM checkpoints WHERE height=19"
    ).fetchone()
    c.execute("UPDATE checkpoints SET block_hash=?, state_digest=?, sigs=? WHERE height=9", b)
    c.execute("UPDATE checkpoints SET block_hash=?, state_digest=?, sigs=? WHERE height=19", a)
    c.commit()
    c.close()
    res = Ledger.open(p).verify()
    assert not res.ok and res.height == 9 and "checkpoint" in res.reason


def test_wrong_checkpoint_state_digest_detected(tmp_path):
    p = str(tmp_path / "l.db")
    _ledger(p).close()
    _tamper(p, "UPDATE checkpoints SET state_digest=? WHERE height=19", (b"\x00" * 32,))
    res = Ledger.open(p).verify()
    assert not res.ok and res.height == 19 and "state digest" in res.reason


def test_checkpoint_needs_a_quorum_of_distinct_valid_signatures(tmp_path):
    """A checkpoint is valid only with 2f+1 = 3 of 4 distinct member signatures that verify,
    as a commit QC; the failure names the checkpoint's height."""
    for name, signers in (("one", [0]), ("two", [0, 1]), ("dup", [0, 0, 1])):
        p = str(tmp_path / f"{name}.db")
        led, cons = new_ledger(p, SEED)
        extend(led, cons, ReputationContract(N, TrustConfig()), 12, cp_signers=signers)
        res = led.verify()
        assert not res.ok and res.height == 9, (name, res)
        assert "checkpoint" in res.reason and ("quorum is 3 of 4" in res.reason or name == "dup")
        led.close()
    # a third signature over another message (a forged vote) does not make a quorum
    p = str(tmp_path / "forged.db")
    _ledger(p, 12).close()
    c = sqlite3.connect(p)
    good = decode_qc(c.execute("SELECT sigs FROM checkpoints WHERE height=9").fetchone()[0])
    c.close()
    cons = Consortium.deterministic_for_tests(N, SEED)
    cons.bind(Ledger.open(p).chain_id)
    forged = good[:2] + ((good[2][0], cons.identities[good[2][0]].sign(b"something else")),)
    _tamper(p, "UPDATE checkpoints SET sigs=? WHERE height=9", (encode_qc(forged),))
    res = Ledger.open(p).verify()
    assert not res.ok and res.height == 9 and "does not verify" in res.reason
    _tamper(p, "UPDATE checkpoints SET sigs=? WHERE height=9", (encode_qc(good),))
    assert Ledger.open(p).verify().ok


def test_deleted_block_detected(tmp_path):
    p = str(tmp_path / "l.db")
    _ledger(p).close()
    _tamper(p, "DELETE FROM blocks WHERE height=4")
    res = Ledger.open(p).verify()
    assert not res.ok and res.height == 4 and "missing" in res.reason


def test_truncated_file_is_detected(tmp_path):
    p = str(tmp_path / "l.db")
    _ledger(p, 40).close()
    size = os.path.getsize(p)
    with open(p, "r+b") as fh:
        fh.truncate(size // 2)
    try:
        res = Ledger.open(p).verify()
        assert not res.ok
    except LedgerError:
        pass  # the header pages themselves were cut: unopenable is also a detection
    assert cli_main(["ledger", "verify", p]) == 1


def test_cli_verify_ok_bad_and_missing(tmp_path, capsys):
    p = str(tmp_path / "l.db")
    _ledger(p, 12).close()
    assert cli_main(["ledger", "verify", p]) == 0
    assert "12 blocks verified" in capsys.readouterr().out
    _tamper(p, "DELETE FROM checkpoints WHERE height=9")
    assert cli_main(["ledger", "verify", p]) == 1
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1 and "height 9" in out[0] and "checkpoint missing" in out[0]
    assert cli_main(["ledger", "verify", str(tmp_path / "nope.db")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no such ledger file" in err[0]
    junk = tmp_path / "junk.db"
    junk.write_bytes(b"not a database at all" * 100)
    assert cli_main(["ledger", "verify", str(junk)]) == 1
    assert len(capsys.readouterr().out.strip().splitlines()) == 1


def _kill_cycles(path, kills, seed=0):
    import random

    rnd = random.Random(seed)
    acked = -1
    for _ in range(kills):
        proc = subprocess.Popen(
            [sys.executable, str(WRITER), path, str(SEED)],
            stdout=subprocess.PIPE,
            text=True,
        )
        # wait for the first ack of this run, then let it write a little more
        line = proc.stdout.readline()
        assert line.startswith("ack"), line
        time.sleep(rnd.uniform(0.01, 0.15))
        os.kill(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate()
        lines = [line] + [x for x in out.splitlines() if x.startswith("ack ")]
        acked = max(acked, int(lines[-1].split()[1]))
        led = Ledger.open(path)
        try:
            assert led.head_height >= acked, (led.head_height, acked)
            res = led.verify()
            assert res.ok, res
        finally:
            led.close()
    return acked


def test_kill9_writer_three_times_loses_no_acked_block(tmp_path):
    assert _kill_cycles(str(tmp_path / "crash.db"), 3) > 0


@pytest.mark.slow
def test_kill9_writer_twenty_times_loses_no_acked_block(tmp_path):
    assert _kill_cycles(str(tmp_path / "crash.db"), 20, seed=1) > 0
