"""One block interval's consensus: the mempool routed to each shard's proposal, one PBFT
replica per member (honest, or the behaviour the adversary gave that node), all of them driven
over one simulated network until every honest replica decided or the interval ended, and each
shard's honest decisions."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from skyfleet.trust.blocks import Batch, Block
from skyfleet.trust.driver import Colluder, DoubleVoter, Handler, ShardRun, Silent
from skyfleet.trust.identity import Consortium, Membership
from skyfleet.trust.network import SimNetwork
from skyfleet.trust.pbft import Decided, PbftInstance
from skyfleet.trust.sharding import Sharding
from skyfleet.trust.tx import Tx, decode_tx, tx_hash

BEHAVIOURS: dict[str, type[Handler]] = {
    "silent": Silent,
    "double": DoubleVoter,
    "collude": Colluder,
}
"""`TrustLayer.adversary` values; any other node runs an honest `Handler`."""

Done = tuple[Handler, Decided, float]
"""An honest member's handler, its decision and the decision time."""
DecisionLog = list[tuple[int, object, bytes]]
"""(node, (round, shard), batch digest) of every honest decision, for the safety checker."""


def proposals(mempool: Mapping[bytes, Tx], sharding: Sharding, r: int, time_ms: int) -> list[Batch]:
    """Each shard's proposal holds the mempool's transactions of its signers, ordered by
    content (not hash: no number may depend on key bytes)."""
    shard_of = sharding.shard_of()
    per_shard: list[list[bytes]] = [[] for _ in sharding.shards]
    for tx in sorted(mempool.values(), key=lambda t: t.encode()):
        s = shard_of.get(tx.signer)
        if s is not None:
            per_shard[s].append(tx.to_bytes())
    return [
        Batch(r, s, len(members), time_ms, tuple(per_shard[s]))
        for s, members in enumerate(sharding.shards)
    ]


def drop_committed(mempool: dict[bytes, Tx], blocks: Iterable[Block]) -> None:
    """Committed transactions leave the mempool."""
    for blk in blocks:
        for raw in blk.batch.txs:
            mempool.pop(tx_hash(decode_tx(raw)), None)


@dataclass(frozen=True)
class Replicas:
    """Builds the replicas of a round from the node keys the layer holds."""

    consortium: Consortium
    membership: Membership
    adversary: Mapping[int, str]
    view_timeout_s: float

    def build(self, r: int, sharding: Sharding, batches: list[Batch]) -> dict[int, list[Handler]]:
        """One PBFT replica per member and shard, proposing its shard's batch."""
        handlers: dict[int, list[Handler]] = {}
        for s, members in enumerate(sharding.shards):
            for m in members:
                inst = PbftInstance(
                    self.consortium.identities[m],
                    (r, s),
                    members,
                    self.membership,
                    batches[s],
                    view_timeout_s=self.view_timeout_s,
                )
                handlers[m] = [BEHAVIOURS.get(self.adversary.get(m, ""), Handler)(inst)]
        return handlers


@dataclass
class BlockRound:
    """The replicas of round `r` on their network."""

    r: int
    net: SimNetwork
    handlers: dict[int, list[Handler]]

    def run(self, t_end: float) -> None:
        """From t = 0 until every honest replica decided, or `t_end`."""
        run = ShardRun(self.net, self.handlers)
        run.start(0.0)
        run.run(t_end)

    def honest(self, m: int) -> bool:
        return not self.handlers[m][0].byzantine

    def decided(self, s: int, members: tuple[int, ...], log: DecisionLog) -> list[Done]:
        """(handler, decision, decision time) of each honest member of shard `s` that decided;
        every decision goes to `log`."""
        done: list[Done] = []
        for h in (h for m in members for h in self.handlers[m] if not h.byzantine):
            if h.decided is None:
                continue
            if h.pbft.decided_at is None:
                what = f"node {h.node_id} decided {(self.r, s)}"
                raise RuntimeError(f"{what} without a decision time")
            done.append((h, h.decided, h.pbft.decided_at))
        for h, h_dec, _ in done:
            log.append((h.node_id, (self.r, s), h_dec.batch.digest))
        return done

    def view_changes(self) -> int:
        return sum(h.pbft.stats.view_changes for hs in self.handlers.values() for h in hs)
