"""A test-only ledger writer: signed blocks with commit QCs, order certificates and
quorum-signed checkpoints, under a CA-signed genesis.

Run as a child process by the crash-safety test, it appends blocks to a file ledger forever,
printing `ack H` after each `append` returns (i.e. after COMMIT). Usage:
`python tests/ledger_writer.py FILE SEED`."""

from __future__ import annotations

import dataclasses
import os
import sys

from skyfleet.config import TrustConfig
from skyfleet.trust.audit import CommittedParams, commitment
from skyfleet.trust.blocks import Batch, Block, Checkpoint, quorum, vote_bytes
from skyfleet.trust.contract import ReputationContract
from skyfleet.trust.genesis import make_genesis
from skyfleet.trust.identity import Consortium
from skyfleet.trust.ledger import Ledger
from skyfleet.trust.tx import CommitmentTx, decode_tx

N = 4


def make_block(cons: Consortium, height: int, prev: bytes, n_tx: int = 3) -> Block:
    txs = []
    for i in range(n_tx):
        prov = (height + i) % N
        tx = CommitmentTx(
            height,
            (prov + 1) % N,
            prov,
            height * 100 + i,
            5,
            commitment(CommittedParams(1e9, 0.1), bytes(16)),
        )
        txs.append(tx.signed(cons.identities[prov]).to_bytes())
    batch = Batch(height, 0, N, height * 2000, tuple(txs))
    msg = vote_bytes(b"C", batch.round, 0, 0, batch.digest)
    qc = tuple((m, cons.identities[m].sign(msg)) for m in range(quorum(N)))
    return order_sign(cons, Block(height, prev, batch, 0, 0, qc))


def order_sign(cons: Consortium, block: Block, signers=None) -> Block:
    """`block` with an order certificate over its (height, prev_hash, hash)."""
    signers = range(quorum(N)) if signers is None else signers
    sigs = tuple((m, cons.identities[m].sign(block.order_bytes())) for m in signers)
    return dataclasses.replace(block, order_sigs=sigs)


def new_ledger(path: str, seed: int, cfg: TrustConfig | None = None, *, weighted: bool = True):
    """A fresh ledger and its (test-key) consortium, bound to the ledger's chain."""
    cons = Consortium.deterministic_for_tests(N, seed)
    g = make_genesis(cons, cfg or TrustConfig(), N, bytes(16), weighted_feedback=weighted)
    return Ledger.create(path, g), cons


def extend(
    ledger: Ledger,
    cons: Consortium,
    contract: ReputationContract,
    count: int,
    ack=None,
    cp_signers=None,
) -> None:
    """Append `count` blocks (with checkpoints every K, signed by a quorum of the N members or
    by `cp_signers`), replaying `contract` alongside."""
    k = ledger.cfg.checkpoint_blocks
    for _ in range(count):
        h = ledger.head_height + 1
        block = make_block(cons, h, ledger.head_hash)
        contract.execute([decode_tx(t) for t in block.batch.txs], h)
        cp = None
        if h % k == k - 1:
            c0 = Checkpoint(h, block.hash, contract.state_digest(), ())
            signers = range(quorum(N)) if cp_signers is None else cp_signers
            cp = Checkpoint(
                h,
                block.hash,
                c0.state_digest,
                tuple((m, cons.identities[m].sign(c0.sign_bytes())) for m in signers),
            )
        ledger.append(block, cp)
        if ack:
            ack(h)


def main() -> None:
    path, seed = sys.argv[1], int(sys.argv[2])
    if os.path.exists(path):
        ledger = Ledger.open(path)
        cons = Consortium.deterministic_for_tests(N, seed)
        cons.bind(ledger.chain_id)
    else:
        ledger, cons = new_ledger(path, seed)
    contract = ReputationContract(N, ledger.cfg)
    for b in ledger.blocks_from(0):
        contract.execute([decode_tx(t) for t in b.batch.txs], b.height)
    out = sys.stdout
    extend(ledger, cons, contract, 10**9, ack=lambda h: (out.write(f"ack {h}\n"), out.flush()))


if __name__ == "__main__":
    main()
