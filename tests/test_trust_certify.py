"""The one quorum-signing path (`trust.certify`) and the size rules of the trust layer's
block-interval modules."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from skyfleet.config import TrustConfig
from skyfleet.trust.blocks import GENESIS_PREV, Batch, Block, check_order, check_quorum, quorum
from skyfleet.trust.certify import Certifier, checkpoint_due, quorum_signers
from skyfleet.trust.identity import Consortium

TRUST = Path(__file__).resolve().parents[1] / "skyfleet" / "trust"


def _block(n: int) -> Block:
    return Block(0, GENESIS_PREV, Batch(0, 0, n, 0, ()), 0, 0, ())


def test_quorum_signers_are_the_first_quorum_of_honest_members_in_primary_order():
    members = (4, 0, 3, 1, 2, 5, 6)
    assert quorum(7) == 5
    assert quorum_signers(members, lambda m: m != 3) == [4, 0, 1, 2, 5]


def test_checkpoint_every_k_blocks():
    cfg = TrustConfig()
    k = cfg.checkpoint_blocks
    assert [h for h in range(3 * k) if checkpoint_due(cfg, h)] == [k - 1, 2 * k - 1, 3 * k - 1]


@pytest.mark.parametrize("digest", [None, b"\x07" * 32])
def test_certify_signs_an_order_certificate_and_a_checkpoint_that_verify(digest):
    cons = Consortium.deterministic_for_tests(4, 3)
    mem = cons.membership()
    signers = quorum_signers(sorted(cons.identities), lambda m: True)
    block, cp = Certifier(cons).certify(_block(4), signers, digest)
    assert check_order(block, mem) is None
    assert block.hash == _block(4).hash  # the certificate is not part of the header
    if digest is None:
        assert cp is None
        return
    assert cp is not None and (cp.height, cp.block_hash, cp.state_digest) == (0, block.hash, digest)
    assert check_quorum(cp.sigs, cp.sign_bytes(), 4, mem, "checkpoint") is None


def _too_long(path: Path) -> list[str]:
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            lines = (node.end_lineno or node.lineno) - node.lineno + 1
            limit = 300 if isinstance(node, ast.ClassDef) else 60
            if lines > limit:
                out.append(f"{path.name}:{node.lineno} {node.name} {lines} lines")
    return out


@pytest.mark.parametrize(
    "module",
    ["chain", "certify", "commit", "keys", "partition", "plan", "report", "rounds"],
)
def test_block_interval_modules_keep_classes_and_functions_small(module):
    assert _too_long(TRUST / f"{module}.py") == []
