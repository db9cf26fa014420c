"""SS-PBFT inside one shard, sans-IO: a replica is a pure state machine.

One `PbftInstance` agrees on one `Batch` for one (round, shard): each block interval the
sharding forms shards afresh, so an instance is single-decree PBFT — pre-prepare, prepare,
commit with quorum q = ⌈(n+f+1)/2⌉ (2f+1 at n = 3f+1) — with PBFT's view change: on a silent
or slow primary (timeout, doubling per view) or an equivocating one (two signed proposals for
one view), replicas send VIEW-CHANGE carrying their highest prepared certificate; the next
primary (the next in the shard's reputation/mobility order) collects q of them and sends
NEW-VIEW re-proposing the highest-view prepared batch, or a fresh one if none was prepared.

`on_message(msg, now)` / `on_timer(now)` return a list of `Send` and `Timer` outputs; no
clocks, sockets or randomness inside. A `Decided` message (batch + commit QC) lets a replica
that missed the votes, or a node of another shard, learn the decision and verify it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from skyfleet.trust.blocks import Batch, fault_bound, quorum, vote_bytes
from skyfleet.trust.identity import SIG_BYTES, Identity, Membership
from skyfleet.trust.tx import TxError, decode_tx, verify_tx

Inst = tuple[int, int]  # (round, shard)
MAX_VIEWS_AHEAD = 16
"""Votes, VIEW-CHANGEs and NEW-VIEWs more than this many views from the replica's own are
dropped (the timeout doubles per view: 16 views is far beyond any block interval)."""
MAX_VOTES_PER_SENDER = 64
"""Distinct (phase, view, digest) votes buffered per sender: an honest member casts at most
two per view it takes part in; the cap bounds what one Byzantine member can make us store."""
VOTE_WIRE_BYTES = (
    1 + 4 + 2 + 4 + 2 + 32 + SIG_BYTES
)  # type, round, shard, view, sender, digest, sig


@dataclass(frozen=True)
class PrePrepare:
    inst: Inst
    view: int
    batch: Batch
    sender: int
    sig: bytes  # sender's PREPARE-phase vote on the digest (the primary's own prepare)

    def wire_bytes(self) -> int:
        return VOTE_WIRE_BYTES + self.batch.wire_bytes()


@dataclass(frozen=True)
class Vote:
    """PREPARE (phase b"P") or COMMIT (phase b"C")."""

    phase: bytes
    inst: Inst
    view: int
    digest: bytes
    sender: int
    sig: bytes

    def wire_bytes(self) -> int:
        return VOTE_WIRE_BYTES


@dataclass(frozen=True)
class PreparedCert:
    view: int
    batch: Batch
    sigs: tuple[tuple[int, bytes], ...]

    def wire_bytes(self) -> int:
        return 4 + self.batch.wire_bytes() + 66 * len(self.sigs)


@dataclass(frozen=True)
class ViewChange:
    inst: Inst
    new_view: int
    cert: PreparedCert | None
    sender: int
    sig: bytes

    def wire_bytes(self) -> int:
        return VOTE_WIRE_BYTES + (self.cert.wire_bytes() if self.cert else 0)


@dataclass(frozen=True)
class NewView:
    inst: Inst
    view: int
    vcs: tuple[ViewChange, ...]
    batch: Batch
    sender: int
    sig: bytes
    psig: bytes  # the new primary's PREPARE vote on the batch in this view

    def wire_bytes(self) -> int:
        return (
            VOTE_WIRE_BYTES
            + SIG_BYTES
            + self.batch.wire_bytes()
            + sum(v.wire_bytes() for v in self.vcs)
        )


@dataclass(frozen=True)
class Decided:
    inst: Inst
    view: int
    batch: Batch
    qc: tuple[tuple[int, bytes], ...]
    sender: int

    def wire_bytes(self) -> int:
        return 1 + 4 + 2 + 4 + 2 + self.batch.wire_bytes() + 66 * len(self.qc)


Message = PrePrepare | Vote | ViewChange | NewView | Decided


@dataclass(frozen=True)
class Send:
    to: tuple[int, ...]
    msg: Message


@dataclass(frozen=True)
class Timer:
    at: float
    inst: Inst


def vc_bytes(inst: Inst, new_view: int, cert: PreparedCert | None) -> bytes:
    tail = b"" if cert is None else cert.batch.digest + cert.view.to_bytes(4, "big")
    return vote_bytes(b"V", inst[0], inst[1], new_view, tail)


def nv_bytes(inst: Inst, view: int, digest: bytes) -> bytes:
    return vote_bytes(b"N", inst[0], inst[1], view, digest)


@dataclass
class InstanceStats:
    view_changes: int = 0
    equivocations_seen: int = 0
    rejected_msgs: int = 0


class PbftInstance:
    """One replica's state for one (round, shard) decision.

    `members` is the shard in primary order (view v's primary is members[v % n]); `proposal`
    is the batch this replica would propose as primary. `view_timeout_s` is the first view's
    timeout (doubled in each later view).
    """

    def __init__(
        self,
        me: Identity,
        inst: Inst,
        members: tuple[int, ...],
        membership: Membership,
        proposal: Batch,
        *,
        view_timeout_s: float,
    ) -> None:
        if me.node_id not in members:
            raise ValueError(f"node {me.node_id} is not in shard {members}")
        self.me = me
        self.inst = inst
        self.members = members
        self.n = len(members)
        self.f = fault_bound(self.n)
        self.q = quorum(self.n, self.f)
        self.membership = membership
        self.proposal = proposal
        self.timeout = view_timeout_s
        self.view = 0
        self.in_view_change = False
        self.accepted: dict[int, Batch] = {}  # view -> batch I prepared-voted for
        self.batches: dict[bytes, Batch] = {proposal.digest: proposal}
        self.votes: dict[tuple[bytes, int, bytes], dict[int, bytes]] = {}
        self.cert: PreparedCert | None = None
        self.sent_commit: set[int] = set()
        self.vcs: dict[int, dict[int, ViewChange]] = {}
        self.new_view_sent: set[int] = set()
        self.deadline = 0.0
        self.decided: Decided | None = None
        self.decided_at: float | None = None
        self.stats = InstanceStats()
        self._vote_count: dict[int, int] = {}
        """Distinct (phase, view, digest) votes buffered per sender (capped)."""
        self.answered: set[int] = set()
        """Members a decided replica has already sent its decision to."""

    # -- helpers ---------------------------------------------------------------------------

    def primary(self, view: int) -> int:
        return self.members[view % self.n]

    def _others(self) -> tuple[int, ...]:
        others = self.__dict__.get("_others_t")
        if others is None:
            others = self._others_t = tuple(m for m in self.members if m != self.me.node_id)
        return others

    def _sign_vote(self, phase: bytes, view: int, digest: bytes) -> bytes:
        return self.me.sign(vote_bytes(phase, self.inst[0], self.inst[1], view, digest))

    def _check_vote(self, phase: bytes, view: int, digest: bytes, sender: int, sig: bytes) -> bool:
        if sender not in self.members:
            self.stats.rejected_msgs += 1
            return False
        ok = self.membership.verify(
            sender, sig, vote_bytes(phase, self.inst[0], self.inst[1], view, digest)
        )
        self.stats.rejected_msgs += int(not ok)
        return ok

    def _valid_batch(self, batch: Batch) -> bool:
        if (batch.round, batch.shard, batch.shard_n) != (*self.inst, self.n):
            return False
        mem = self.membership
        if mem.verified_set(batch.digest):  # another replica sharing this verifier checked it
            return True
        for raw in batch.txs:
            try:
                tx = decode_tx(raw)
            except TxError:
                return False
            if not verify_tx(tx, mem):
                return False
        mem.remember_verified_set(batch.digest)
        return True

    def _arm(self, now: float) -> list:
        self.deadline = now + self.timeout * (2 ** min(self.view, 16))
        return [Timer(self.deadline, self.inst)]

    # -- inputs ----------------------------------------------------------------------------

    def start(self, now: float) -> list:
        out = self._arm(now)
        if self.primary(0) == self.me.node_id:
            out += self._propose(0, self.proposal, now)
        return out

    def _propose(self, view: int, batch: Batch, now: float) -> list:
        sig = self._sign_vote(b"P", view, batch.digest)
        pp = PrePrepare(self.inst, view, batch, self.me.node_id, sig)
        return [Send(self._others(), pp)] + self._accept(view, batch, now, self.me.node_id, sig)

    def _accept(self, view: int, batch: Batch, now: float, primary: int, psig: bytes) -> list:
        """Prepare-vote for `batch` in `view` (once per view)."""
        if view in self.accepted:
            if self.accepted[view].digest != batch.digest:
                self.stats.equivocations_seen += 1
                return self._start_view_change(view + 1, now)
            return []
        self.accepted[view] = batch
        self.batches[batch.digest] = batch
        out: list = []
        self._record(b"P", view, batch.digest, primary, psig)
        if primary != self.me.node_id:
            sig = self._sign_vote(b"P", view, batch.digest)
            self._record(b"P", view, batch.digest, self.me.node_id, sig)
            out.append(
                Send(
                    self._others(), Vote(b"P", self.inst, view, batch.digest, self.me.node_id, sig)
                )
            )
        return out + self._progress(view, batch.digest, now)

    def _record(self, phase: bytes, view: int, digest: bytes, sender: int, sig: bytes) -> None:
        box = self.votes.setdefault((phase, view, digest), {})
        if sender not in box:
            self._vote_count[sender] = self._vote_count.get(sender, 0) + 1
        box[sender] = sig

    def _progress(self, view: int, digest: bytes, now: float) -> list:
        out: list = []
        if self.decided is not None:
            return out
        prep = self.votes.get((b"P", view, digest), {})
        mine = self.accepted.get(view)
        if (
            view == self.view
            and not self.in_view_change
            and mine is not None
            and mine.digest == digest
            and len(prep) >= self.q
            and view not in self.sent_commit
        ):
            self.cert = PreparedCert(view, mine, tuple(sorted(prep.items())))
            self.sent_commit.add(view)
            sig = self._sign_vote(b"C", view, digest)
            self._record(b"C", view, digest, self.me.node_id, sig)
            out.append(
                Send(self._others(), Vote(b"C", self.inst, view, digest, self.me.node_id, sig))
            )
        com = self.votes.get((b"C", view, digest), {})
        if len(com) >= self.q and digest in self.batches:
            qc = tuple(sorted(com.items()))[: self.q]
            self.decided = Decided(self.inst, view, self.batches[digest], qc, self.me.node_id)
            self.decided_at = now
        return out

    def on_message(self, msg: Message, now: float) -> list:
        if isinstance(msg, Vote):  # the most frequent message first
            if self.decided is not None:
                return []
            if (
                msg.inst != self.inst
                or msg.phase not in (b"P", b"C")
                or not self.view - MAX_VIEWS_AHEAD <= msg.view <= self.view + MAX_VIEWS_AHEAD
                or self._vote_count.get(msg.sender, 0) >= MAX_VOTES_PER_SENDER
            ):
                self.stats.rejected_msgs += 1
                return []
            if not self._check_vote(msg.phase, msg.view, msg.digest, msg.sender, msg.sig):
                return []
            self._record(msg.phase, msg.view, msg.digest, msg.sender, msg.sig)
            return self._progress(msg.view, msg.digest, now)
        if self.decided is not None and not isinstance(msg, ViewChange):
            return []
        if isinstance(msg, PrePrepare):
            return self._on_preprepare(msg, now)
        if isinstance(msg, ViewChange):
            return self._on_view_change(msg, now)
        if isinstance(msg, NewView):
            return self._on_new_view(msg, now)
        if isinstance(msg, Decided):
            return self._on_decided(msg, now)
        return []

    def _on_preprepare(self, m: PrePrepare, now: float) -> list:
        if m.sender != self.primary(m.view) or m.view < self.view:
            self.stats.rejected_msgs += 1
            return []
        if not self._check_vote(b"P", m.view, m.batch.digest, m.sender, m.sig):
            return []
        if not self._valid_batch(m.batch):
            self.stats.rejected_msgs += 1
            return self._start_view_change(m.view + 1, now) if m.view == self.view else []
        if m.view > self.view or (self.in_view_change and m.view == self.view):
            return []  # a view-v proposal only counts after NEW-VIEW(v)
        return self._accept(m.view, m.batch, now, m.sender, m.sig)

    def on_timer(self, now: float) -> list:
        if self.decided is not None or now < self.deadline:
            return []
        return self._start_view_change(self.view + 1, now)

    def _start_view_change(self, new_view: int, now: float) -> list:
        if new_view <= self.view:
            return []
        self.view = new_view
        self.in_view_change = True
        self.stats.view_changes += 1
        vc = ViewChange(
            self.inst,
            new_view,
            self.cert,
            self.me.node_id,
            self.me.sign(vc_bytes(self.inst, new_view, self.cert)),
        )
        out = self._arm(now) + [Send(self._others(), vc)]
        return out + self._on_view_change(vc, now, own=True)

    def _valid_cert(self, cert: PreparedCert) -> bool:
        if len({s for s, _ in cert.sigs}) < self.q or not self._valid_batch(cert.batch):
            return False
        return all(
            self._check_vote(b"P", cert.view, cert.batch.digest, s, sig) for s, sig in cert.sigs
        )

    def _valid_vc(self, vc: ViewChange) -> bool:
        """A VIEW-CHANGE of this very instance, signed (over this instance) by a member."""
        if vc.inst != self.inst or vc.sender not in self.members:
            return False
        if not self.membership.verify(vc.sender, vc.sig, vc_bytes(self.inst, vc.new_view, vc.cert)):
            return False
        return vc.cert is None or (vc.cert.view < vc.new_view and self._valid_cert(vc.cert))

    def _on_view_change(self, vc: ViewChange, now: float, own: bool = False) -> list:
        if not own and (vc.new_view > self.view + MAX_VIEWS_AHEAD or not self._valid_vc(vc)):
            self.stats.rejected_msgs += 1
            return []
        if self.decided is not None:
            # Help a lagging member: answer its (verified) VIEW-CHANGE with the decision, which
            # carries its own proof — once per member, so spoofed or repeated requests cannot
            # make a decided replica an amplifier.
            if own or vc.sender in self.answered:
                return []
            self.answered.add(vc.sender)
            return [Send((vc.sender,), self.decided)]
        box = self.vcs.setdefault(vc.new_view, {})
        box[vc.sender] = vc
        out: list = []
        # PBFT's liveness rule: f+1 replicas ahead of me prove a view change is under way.
        ahead = [v for v, b in self.vcs.items() if v > self.view and len(b) >= self.f + 1]
        if ahead:
            out += self._start_view_change(min(ahead), now)
        v = self.view
        if (
            self.in_view_change
            and self.primary(v) == self.me.node_id
            and v not in self.new_view_sent
            and len(self.vcs.get(v, {})) >= self.q
        ):
            self.new_view_sent.add(v)
            vcs = tuple(sorted(self.vcs[v].values(), key=lambda x: x.sender))[: self.q]
            batch = self._choose(vcs)
            sig = self.me.sign(nv_bytes(self.inst, v, batch.digest))
            psig = self._sign_vote(b"P", v, batch.digest)
            nv = NewView(self.inst, v, vcs, batch, self.me.node_id, sig, psig)
            out.append(Send(self._others(), nv))
            self.in_view_change = False
            out += self._accept(v, batch, now, self.me.node_id, psig)
        return out

    def _choose(self, vcs: tuple[ViewChange, ...]) -> Batch:
        certs = [vc.cert for vc in vcs if vc.cert is not None]
        if certs:
            return max(certs, key=lambda c: c.view).batch
        return self.proposal

    def _on_new_view(self, nv: NewView, now: float) -> list:
        if (
            nv.inst != self.inst
            or nv.view < self.view
            or nv.view > self.view + MAX_VIEWS_AHEAD
            or nv.sender != self.primary(nv.view)
        ):
            self.stats.rejected_msgs += 1
            return []
        if not self.membership.verify(
            nv.sender, nv.sig, nv_bytes(self.inst, nv.view, nv.batch.digest)
        ):
            self.stats.rejected_msgs += 1
            return []
        senders = {vc.sender for vc in nv.vcs}
        if (
            len(senders) < self.q
            or any(vc.new_view != nv.view for vc in nv.vcs)
            or not all(self._valid_vc(vc) for vc in nv.vcs)
            or self._choose(nv.vcs).digest != nv.batch.digest
            and any(vc.cert is not None for vc in nv.vcs)
            or not self._valid_batch(nv.batch)
        ):
            self.stats.rejected_msgs += 1
            return []
        out: list = []
        if nv.view > self.view:
            self.view = nv.view
            self.stats.view_changes += 1
            out += self._arm(now)
        self.in_view_change = False
        if not self._check_vote(b"P", nv.view, nv.batch.digest, nv.sender, nv.psig):
            return out
        self._record(b"P", nv.view, nv.batch.digest, nv.sender, nv.psig)
        self.batches[nv.batch.digest] = nv.batch
        out += self._accept_nv(nv, now)
        return out

    def _accept_nv(self, nv: NewView, now: float) -> list:
        if nv.view in self.accepted:
            return self._progress(nv.view, nv.batch.digest, now)
        self.accepted[nv.view] = nv.batch
        sig = self._sign_vote(b"P", nv.view, nv.batch.digest)
        self._record(b"P", nv.view, nv.batch.digest, self.me.node_id, sig)
        out = [
            Send(
                self._others(),
                Vote(b"P", self.inst, nv.view, nv.batch.digest, self.me.node_id, sig),
            )
        ]
        return out + self._progress(nv.view, nv.batch.digest, now)

    def _on_decided(self, d: Decided, now: float) -> list:
        if d.inst != self.inst or not self._valid_batch(d.batch):
            return []
        need = self.q
        msg = vote_bytes(b"C", d.inst[0], d.inst[1], d.view, d.batch.digest)
        signers = {s for s, _ in d.qc}
        if len(signers) < need or any(
            s not in self.members or not self.membership.verify(s, sig, msg) for s, sig in d.qc
        ):
            self.stats.rejected_msgs += 1
            return []
        self.batches[d.batch.digest] = d.batch
        self.decided = Decided(d.inst, d.view, d.batch, d.qc, self.me.node_id)
        self.decided_at = now
        return []


@dataclass
class ReplicaBehaviour:
    """How a (possibly Byzantine) replica deviates; the honest default changes nothing."""

    silent: bool = False
    delay_s: float = 0.0
    double_vote: bool = False
    extra: dict = field(default_factory=dict)
