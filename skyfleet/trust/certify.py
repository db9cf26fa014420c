"""The one quorum-signing path of the chain: which honest members sign, the order certificate
of a placed block, the checkpoint every K blocks, and the vote messages (ORDER, CHECKPOINT)
that stand for those signatures on the simulated network. The ledger append, the partition
heal and the side chains all certify through here."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

from skyfleet.config import TrustConfig
from skyfleet.trust.blocks import Block, Checkpoint, checkpoint_bytes, quorum
from skyfleet.trust.identity import Consortium
from skyfleet.trust.network import SimNetwork
from skyfleet.trust.pbft import VOTE_WIRE_BYTES

Sigs = tuple[tuple[int, bytes], ...]


def checkpoint_due(cfg: TrustConfig, height: int) -> bool:
    """Every K-th block (heights K-1, 2K-1, …) carries a checkpoint."""
    k = cfg.checkpoint_blocks
    return height % k == k - 1


def quorum_signers(members: Sequence[int], honest: Callable[[int], bool]) -> list[int]:
    """The first quorum of `members` (in primary order) that are honest."""
    return [m for m in members if honest(m)][: quorum(len(members))]


class CertVote:
    """Accounting stand-in for a CHECKPOINT or ORDER message (round, height, digest, sig)."""

    inst = None

    @staticmethod
    def wire_bytes() -> int:
        return VOTE_WIRE_BYTES + 8


def vote_messages(members: Sequence[int], net: SimNetwork, t: float) -> None:
    """One vote-sized message from every member to every other (CHECKPOINT or ORDER), sent
    after the round's replicas stopped: accounted and timed, not delivered."""
    vote, size = CertVote(), CertVote.wire_bytes()
    for a in members:
        net.send_many(a, [b for b in members if b != a], vote, t, size, deliver=False)


@dataclasses.dataclass(frozen=True)
class Certifier:
    """Signs with the node keys the layer holds for the consortium."""

    consortium: Consortium

    def sign(self, signers: Sequence[int], msg: bytes) -> Sigs:
        return tuple((m, self.consortium.identities[m].sign(msg)) for m in signers)

    def certify(
        self, block: Block, signers: Sequence[int], state_digest: bytes | None
    ) -> tuple[Block, Checkpoint | None]:
        """`block` with its order certificate and, given the state digest after it (a
        checkpoint is due there), its checkpoint: both signed by `signers`."""
        signed = dataclasses.replace(block, order_sigs=self.sign(signers, block.order_bytes()))
        if state_digest is None:
            return signed, None
        h, bh = block.height, block.hash
        msg = checkpoint_bytes(h, bh, state_digest)
        return signed, Checkpoint(h, bh, state_digest, self.sign(signers, msg))
