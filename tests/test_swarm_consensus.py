"""Consensus run by the agents: every node's own SS-PBFT replica, shard map, ORDER and
CHECKPOINT votes, over a link that carries every message as the dialect's MAVLink frames
(encoded, fragmented, reassembled by each node's `Inbox`). The swarm's SIL tests run the same
nodes over real UDP and the medium; here the link is an event queue, so that one test can cut
a node off or silence a primary and still run in a second."""

from __future__ import annotations

import heapq

import numpy as np
import pytest

from skyfleet.comms import dialect
from skyfleet.comms.channel import A2AChannel
from skyfleet.config import load_scenario
from skyfleet.swarm.consensus import LAG_ROUNDS, ConsensusNode, Framed
from skyfleet.swarm.offload import Send, Timer
from skyfleet.swarm.orderer import valid_decision
from skyfleet.swarm.replica import BlockOffer, LedgerReplica, SyncRequest
from skyfleet.swarm.service import AgentChain
from skyfleet.swarm.wire import Inbox, frames
from skyfleet.trust.blocks import quorum
from skyfleet.trust.ledger import Ledger
from skyfleet.trust.pbft import PrePrepare
from skyfleet.trust.tx import CommitmentTx

DELAY_S = 1e-3


class Net:
    """`n` nodes on an event queue; frames between nodes farther apart than the A2A range are
    lost (as on the medium); `cut` nodes neither send nor receive until `heal_s`; `mute` nodes
    send nothing at all."""

    def __init__(
        self,
        tmp_path,
        n,
        *,
        byzantine=(),
        area_m=800.0,
        seed=1,
        mute=(),
        cut=(),
        flown=None,
        pos=None,
    ):
        self.sc = load_scenario("baseline", [f"n_uav={n}"])
        self.mod = dialect.load()
        self.chain = AgentChain(self.sc, seed, lambda t: int(t // 2.5), "deterministic-test-keys")
        rng = np.random.default_rng(seed)
        self.pos = np.c_[rng.uniform(0, area_m, (n, 2)), rng.uniform(50, 100, n)]
        if pos is not None:
            self.pos = np.asarray(pos, float)
        los = A2AChannel(self.sc.comms).los_probability
        self.nodes = [
            ConsensusNode(
                self.chain.consortium.identities[i],
                self.chain.genesis,
                LedgerReplica(i, self.chain.genesis, str(tmp_path / f"n{i}.db"), forge=False),
                self.pos,
                los,
                self.sc.comms.a2a_range_m,
                byzantine=i in byzantine,
            )
            for i in range(n)
        ]
        self.chain.add_nodes(self.nodes)
        self.inbox = [Inbox(i) for i in range(n)]
        self.packers = [self.mod.MAVLink(None, srcSystem=i + 1, srcComponent=191) for i in range(n)]
        self.q: list = []
        self.seq = 0
        self.mute, self.cut, self.heal_s = set(mute), set(cut), float("inf")
        self.flown = flown
        """Positions the nodes report each round (None: they report nothing)."""
        self.frames = 0
        self.lose_first: type | None = None
        """A message type whose first copy from each sender to each receiver is lost."""
        self._lost: set = set()

    def _lost_once(self, i, o) -> bool:
        if self.lose_first is None or not isinstance(o.msg, self.lose_first):
            return False
        key = (i, o.to, getattr(o.msg, "height", None), getattr(o.msg, "inst", None))
        if key in self._lost:
            return False
        self._lost.add(key)
        return True

    def push(self, t, kind, node, item):
        self.seq += 1
        heapq.heappush(self.q, (t, self.seq, kind, node, item))

    def take(self, i, outs, now):
        for o in outs:
            if isinstance(o, Timer):
                self.push(o.at_s, "timer", i, o.key)
            elif isinstance(o, Send) and i not in self.mute:
                off = now < self.heal_s and (i in self.cut or o.to in self.cut)
                d = np.linalg.norm(self.pos[i] - self.pos[o.to])
                off = off or d > self.sc.comms.a2a_range_m  # as the medium: out of range
                off = off or self._lost_once(i, o)
                for m in frames(self.mod, o.msg):
                    self.frames += 1
                    m.pack(self.packers[i])  # the frame's header names its sender, as on the wire
                    if not off:
                        self.push(max(o.at_s, now) + DELAY_S, "frame", o.to, m)

    def run(self, rounds, txs_per_round=3, until_s=None, schedule=True):
        """Rounds and transactions scheduled (unless `schedule` is False: the queue left by an
        earlier call with `until_s` runs on), then the events up to `until_s`."""
        n = len(self.nodes)
        for r in range(rounds if schedule else 0):
            self.push((r + 1) * 2.0, "round", -1, r)
        for k in range(max(rounds - 2, 1) * txs_per_round if schedule else 0):
            self.push(0.5 + k * 2.0 / txs_per_round, "tx", k % n, k)  # before the last round
        end = until_s if until_s is not None else rounds * 2.0 + 30.0
        while self.q and self.q[0][0] <= end:
            t, _, kind, node, item = heapq.heappop(self.q)
            if kind == "round":
                for i, c in enumerate(self.nodes):
                    pos = None if self.flown is None else self.flown[i]
                    self.take(i, c.start_round(item, t, pos, 1.0 + i), t)
            elif kind == "timer":
                c = self.nodes[node]
                self.take(node, c.on_timer(item, t) + c.appended(t), t)
            elif kind == "tx":
                tx = CommitmentTx(0, (node + 1) % n, node, item, 1, bytes([item % 256]) * 32)
                self.nodes[node].sign(tx)
            elif kind == "beacon":
                for i, c in enumerate(self.nodes):
                    for j, d in enumerate(self.nodes):
                        near = (
                            np.linalg.norm(self.pos[i] - self.pos[j]) <= self.sc.comms.a2a_range_m
                        )
                        if i != j and near:  # a beacon reaches the nodes in range
                            self.take(j, d.replica.heard(i, c.replica.height, t), t)
            else:
                msg = self.inbox[node].take(item, t)
                if msg is None:
                    continue
                c = self.nodes[node]
                if isinstance(msg, BlockOffer):
                    outs = c.replica.on_block(msg, t)
                elif isinstance(msg, SyncRequest):
                    outs = c.replica.on_request(msg, t)
                else:
                    outs = c.on_message(msg, t)
                self.take(node, outs + c.appended(t), t)

    def heads(self):
        return {c.replica.head_hash for c in self.nodes}

    def close(self):
        for c in self.nodes:
            c.replica.close()


def _shards_per_round(net, rounds):
    return sum(len(net.nodes[0].plan(r).shards) for r in range(rounds))


def test_twenty_nodes_with_byzantine_voters_agree_on_one_chain_that_verifies(tmp_path) -> None:
    """20 nodes over 2 km, two of them double voters: every node derives the same shards for
    every round, every round places one block per shard, and every ledger file holds the same
    head and verifies, checkpoints included."""
    net = Net(tmp_path, 20, byzantine=(3, 11), area_m=2000.0)
    rounds = 12
    net.run(rounds)
    plans = [tuple(net.nodes[i].plan(r).shards for r in range(rounds)) for i in range(20)]
    assert len(set(plans)) == 1
    for r in range(rounds):
        shards = plans[0][r]
        assert sorted(m for s in shards for m in s) == list(range(20))
        for s in shards:  # no two members out of range of each other
            d = np.linalg.norm(net.pos[list(s)][:, None] - net.pos[list(s)][None], axis=-1)
            assert d.max() <= net.sc.comms.a2a_range_m
    height = _shards_per_round(net, rounds)
    assert {c.replica.height for c in net.nodes} == {height}
    assert len(net.heads()) == 1
    net.close()
    for i in range(20):
        v = Ledger.open(str(tmp_path / f"n{i}.db")).verify()
        assert v.ok and v.blocks == height and v.confirmed_height >= 9, (i, v)


def test_every_transaction_signed_is_committed_once(tmp_path) -> None:
    """Each node sends its own transactions to its shard until they are decided: every one
    is in the chain, none twice."""
    net = Net(tmp_path, 8)
    net.run(6, txs_per_round=4)
    led = net.nodes[5].replica.ledger
    txs = [raw for b in led.blocks_from(0) for raw in b.batch.txs]
    assert len(txs) == len(set(txs)) == 4 * 4  # signed in the first 4 rounds' time
    assert all(not c.mempool.own for c in net.nodes)
    net.close()


def test_a_mute_primary_is_replaced_by_a_view_change(tmp_path) -> None:
    """The first round's primary sends nothing; the shard changes view and decides anyway."""
    (tmp_path / "probe").mkdir()
    probe = Net(tmp_path / "probe", 8)
    primary = probe.nodes[0].plan(0).shards[0][0]
    probe.close()
    net = Net(tmp_path, 8, mute=(primary,))
    net.run(4)
    honest = [c for c in net.nodes if c.node != primary]
    assert {c.replica.height for c in honest} == {4}
    assert len({c.replica.head_hash for c in honest}) == 1
    assert sum(c.stats.view_changes for c in honest) > 0
    first = next(iter(honest[0].replica.ledger.blocks_from(0)))
    assert first.view >= 1 and first.proposer != primary
    net.close()


def test_a_node_cut_off_catches_up_and_rejoins_consensus(tmp_path) -> None:
    """Node 2 hears nothing for 10 s (five rounds): the others keep placing blocks without it;
    once it hears them again it pulls the missing heights, derives the shard maps from them,
    takes part again, and ends on the same head."""
    n = 8
    net = Net(tmp_path, n, cut=(2,))
    net.heal_s = 10.0
    for k in range(12):
        net.push(11.0 + k, "beacon", -1, k)
    net.run(10)
    assert len(net.heads()) == 1
    assert {c.replica.height for c in net.nodes} == {_shards_per_round(net, 10)}
    late = net.nodes[2]
    assert late.replica.stats["from_peer"] > 0 and late.replica.stats["from_consensus"] > 0
    net.close()


def test_a_node_restarted_from_its_ledger_file_rejoins(tmp_path) -> None:
    """Node 2 stops at 7 s (its process gone: nothing of it but its ledger file) and comes back
    at 12 s from that file alone: the blocks it held replay to the state it had — height,
    head, reputations, shard maps, position reports — it pulls the heights it missed from its
    peers, takes part in consensus again, and every ledger ends on one head and verifies."""
    n, rounds = 8, 10
    net = Net(tmp_path, n, flown=None)
    for k in range(rounds * 2):
        net.push(1.0 + k, "beacon", -1, k)
    net.run(rounds, until_s=7.0)
    old = net.nodes[2]
    held = old.replica.height
    assert held == _shards_per_round(net, 3)  # rounds 0-2 placed (at 2, 4 and 6 s)
    was = (old.replica.head_hash, old.replica.score.copy(), dict(old.first), old.tip)
    reported = tuple(x.copy() for x in old.planner.reported)
    plans = {r: old.plan(r).shards for r in range(3 + LAG_ROUNDS)}
    old.replica.close()
    net.cut, net.heal_s = {2}, 12.0  # down: nothing to or from it until it is back
    replica = LedgerReplica(2, net.chain.genesis, str(tmp_path / "n2.db"), resume=True)
    back = ConsensusNode(
        net.chain.consortium.identities[2], net.chain.genesis, replica, net.pos,
        A2AChannel(net.sc.comms).los_probability, net.sc.comms.a2a_range_m,
    )  # fmt: skip
    assert replica.stats["restored"] == held and replica.height == held
    assert replica.head_hash == was[0] and np.array_equal(replica.score, was[1])
    # the next height and the hash it follows (its (round, shard) may name the shard past the
    # last of a round: the first of the next, as `advance` reads it)
    assert back.first == was[2]
    assert (back.tip.height, back.tip.prev_hash) == (was[3].height, was[3].prev_hash)
    assert back.placed.next_tip().height == back.tip.height == held
    assert all(np.array_equal(a, b) for a, b in zip(back.planner.reported, reported, strict=True))
    assert {r: back.plan(r).shards for r in plans} == plans
    net.nodes[2], net.inbox[2] = back, Inbox(2)
    net.chain.add_nodes(net.nodes)
    net.run(rounds, schedule=False)
    assert len(net.heads()) == 1
    assert {c.replica.height for c in net.nodes} == {_shards_per_round(net, rounds)}
    assert replica.stats["from_peer"] > 0 and replica.stats["from_consensus"] > 0
    net.close()
    v = Ledger.open(str(tmp_path / "n2.db")).verify()
    assert v.ok and v.blocks == _shards_per_round(net, rounds), v


@pytest.mark.parametrize("kind", ["checkpoint", "order"])
def test_votes_lost_on_the_way_are_sent_again_until_the_block_is_placed(tmp_path, kind) -> None:
    """Every member's first CHECKPOINT (or ORDER) vote to every other member is lost: a vote
    sent once would leave no member with a quorum and the chain stalled at the first
    checkpoint (or block) for good. Each member sends its vote again to those whose vote it
    lacks while its height waits, so every round still places its blocks and every ledger
    verifies, checkpoints included."""
    from skyfleet.swarm.consensus_types import CheckpointVote, OrderVote

    net = Net(tmp_path, 8)
    net.lose_first = CheckpointVote if kind == "checkpoint" else OrderVote
    rounds = 12
    net.run(rounds)
    height = _shards_per_round(net, rounds)
    assert height >= 10  # past the first checkpoint (every 10 blocks)
    assert {c.replica.height for c in net.nodes} == {height} and len(net.heads()) == 1
    assert net._lost  # the first votes were lost
    net.close()
    for i in range(8):
        v = Ledger.open(str(tmp_path / f"n{i}.db")).verify()
        assert v.ok and v.blocks == height and v.confirmed_height >= 9, (i, v)


def test_a_ledger_of_another_chain_is_not_resumed(tmp_path) -> None:
    from skyfleet.trust.ledger import LedgerError

    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    a = Net(tmp_path / "a", 4, seed=1)
    b = Net(tmp_path / "b", 4, seed=2)
    a.close()
    with pytest.raises(LedgerError, match="the ledger of another chain"):
        LedgerReplica(0, b.chain.genesis, str(tmp_path / "a" / "n0.db"), resume=True)
    b.close()


def test_a_decision_needs_a_quorum_of_valid_commit_signatures(tmp_path) -> None:
    """A node outside the shard refuses a decision whose QC is short, or signed by a node
    outside the shard, and takes the genuine one."""
    net = Net(tmp_path, 8, area_m=300.0)
    net.run(1, until_s=2.5)
    members = net.nodes[0].plan(0).shards[0]
    assert len(members) == 8  # one shard: use a decision of it against a ninth view
    dec = net.nodes[0].inst[0].decided
    q = quorum(len(members))
    assert len(dec.qc) >= q
    sh = net.nodes[1].plans[0]
    short = type(dec)(dec.inst, dec.view, dec.batch, dec.qc[: q - 1], dec.sender)
    mem = net.nodes[1].membership
    assert not valid_decision(short, sh, mem)
    assert valid_decision(dec, sh, mem)
    forged = [(nid, bytes(64)) for nid, _ in dec.qc]
    assert not valid_decision(
        type(dec)(dec.inst, dec.view, dec.batch, tuple(forged), dec.sender), sh, mem
    )
    net.close()


@pytest.mark.parametrize("lag", [LAG_ROUNDS])
def test_the_shard_map_follows_committed_reputations_only(tmp_path, lag) -> None:
    """Round r's shards come from the reputations after round r - LAG_ROUNDS: nodes with
    different mempools but the same ledger derive the same map; a node without those blocks
    derives none."""
    net = Net(tmp_path, 8)
    assert net.nodes[0].plan(lag - 1) is not None  # rounds < LAG from the genesis
    assert net.nodes[0].plan(lag) is None  # needs round 0's blocks
    net.run(3)
    assert net.nodes[0].plan(lag) == net.nodes[7].plan(lag)
    net.close()


def test_consensus_messages_ride_the_dialect(tmp_path) -> None:
    """A pre-prepare with a batch of several transactions crosses as a header and chunks,
    and comes back equal."""
    net = Net(tmp_path, 4, area_m=300.0)
    primary = net.nodes[0].plan(0).shards[0][0]
    node = net.nodes[primary]
    for k in range(5):
        node.sign(CommitmentTx(0, 1, primary, k, 1, bytes([k]) * 32))
    out = node.start_round(0, 2.0) + node.on_timer(("propose", 0), 2.05)
    sent = [o.msg for o in out if isinstance(o, Send)]
    pps = [m for m in sent if isinstance(m, Framed) and isinstance(m.msg, PrePrepare)]
    framed = pps[0]
    fs = frames(net.mod, framed)
    assert len(fs) > 2  # header + several chunks
    inbox = Inbox(9)
    got = [inbox.take(f, 0.0) for f in fs]
    assert got[-1] == framed.msg and all(g is None for g in got[:-1])
    net.close()


def test_the_shard_map_follows_the_positions_reported_on_chain(tmp_path) -> None:
    """Launched together, the nodes report positions that put them in two groups 3 km apart:
    from the round after those reports are on chain, every node derives two shards, one per
    group, and none across; the primaries' order uses the reported speeds (slowest first)."""
    n = 10
    rng = np.random.default_rng(4)
    flown = np.c_[rng.uniform(0, 200, (n, 2)), np.full(n, 80.0)]
    flown[n // 2 :, 0] += 3000.0
    net = Net(tmp_path, n, area_m=300.0, flown=flown)
    net.run(6)
    before, after = net.nodes[0].plan(1), net.nodes[0].plan(LAG_ROUNDS + 1)
    assert len(before.shards) == 1  # the launch positions: one group
    groups = {tuple(sorted(s)) for s in after.shards}
    assert groups == {tuple(range(n // 2)), tuple(range(n // 2, n))}
    for s in after.shards:  # equal reputations: the reported speed 1 + i orders the primaries
        assert list(s) == sorted(s)
    assert len({tuple(c.plan(LAG_ROUNDS + 1).shards) for c in net.nodes}) == 1
    assert len(net.heads()) == 1
    net.close()


def test_a_long_strip_beyond_radio_range_still_agrees(tmp_path) -> None:
    """20 nodes along a 4 km strip: no node hears every other, so decisions and blocks reach
    the far end only through the nodes between (members forward the decisions a co-member
    lacks; replicas pull gaps from whoever sent them a later block). Every round still places
    every shard's block, at every node, and no shard holds two nodes out of range."""
    strip = np.c_[np.linspace(0.0, 4000.0, 20), np.zeros(20), np.full(20, 80.0)]
    net = Net(tmp_path, 20, pos=strip)
    for k in range(30):
        net.push(2.5 * (k + 1), "beacon", -1, k)
    rounds = 10
    net.run(rounds)
    assert len(net.heads()) == 1
    height = _shards_per_round(net, rounds)
    assert {c.replica.height for c in net.nodes} == {height}
    for r in range(rounds):
        for s in net.nodes[0].plan(r).shards:
            d = np.linalg.norm(net.pos[list(s)][:, None] - net.pos[list(s)][None], axis=-1)
            assert d.max() <= net.sc.comms.a2a_range_m
