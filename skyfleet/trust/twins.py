"""An adversarial schedule checker for the SS-PBFT replica (the Twins approach).

One schedule runs a shard of n replicas for a few rounds (one `PbftInstance` per honest
replica and round) under an adversary that owns the network and the Byzantine replicas' keys.
Seeded, it decides every step: deliver a pending message (or a copy of it, so duplicates and
reordering come free), drop one, fire timeouts, cut the honest replicas into two sides for a
while (messages across the cut wait until it heals), or act as a Byzantine replica. A
Byzantine replica is a pair of twins: each honest replica is on one side, and every message a
Byzantine replica makes for it — a pre-prepare, prepare and commit votes, a view change, a
forged NEW-VIEW, a decision — is for that side's batch, so the twins equivocate
systematically. It may also replay any message it has ever seen, from any round, shard or
view, and it builds certificates and NEW-VIEWs out of every honest signature it has
collected. Everything it sends is signed with keys it holds; it cannot forge honest
signatures.

The safety check: no two honest replicas decide different batches for one (round, shard),
every honest decision carries a valid commit QC, and the decided blocks, appended in order
with an honest quorum's order certificates, form a ledger that `verify()` accepts. With
n_byz ≤ f no schedule may break it; with f + 1 the checker is expected to find violations
(the negative control that shows it can).
"""

from __future__ import annotations

import dataclasses
import random
from dataclasses import dataclass
from functools import lru_cache

from skyfleet.config import TrustConfig
from skyfleet.trust.blocks import Batch, Block, check_qc, fault_bound, quorum, vote_bytes
from skyfleet.trust.genesis import Genesis, make_genesis
from skyfleet.trust.identity import Consortium
from skyfleet.trust.ledger import Ledger
from skyfleet.trust.pbft import (
    Decided,
    NewView,
    PbftInstance,
    PreparedCert,
    PrePrepare,
    Send,
    Timer,
    ViewChange,
    Vote,
    nv_bytes,
    vc_bytes,
)
from skyfleet.trust.safety import Violation, check_agreement

TIMEOUT_S = 0.05


@dataclass
class ScheduleResult:
    seed: int
    n: int
    byzantine: tuple[int, ...]
    violations: list[Violation]
    bad_qcs: int
    ledger_ok: bool
    decided: int
    """Honest (replica, round) decisions."""
    steps: int
    replays: int

    @property
    def safe(self) -> bool:
        return not self.violations and not self.bad_qcs and self.ledger_ok


@lru_cache(maxsize=16)
def _consortium(n: int) -> tuple[Consortium, Genesis]:
    cons = Consortium.deterministic_for_tests(n, 4242 + n)
    g = make_genesis(cons, TrustConfig(), n, bytes(16))
    return cons, g


class _Schedule:
    def __init__(self, seed: int, n: int, n_byz: int, rounds: int, max_steps: int) -> None:
        self.rng = random.Random(seed)
        self.seed, self.n, self.rounds, self.max_steps = seed, n, rounds, max_steps
        self.cons, self.genesis = _consortium(n)
        self.mem = self.cons.membership()
        ids = list(range(n))
        self.rng.shuffle(ids)
        self.members = tuple(ids)  # primary order
        self.byz = frozenset(self.rng.sample(ids, n_byz))
        self.honest = [m for m in self.members if m not in self.byz]
        self.side = {m: self.rng.random() < 0.5 for m in self.honest}
        self.q = quorum(n)
        self.archive: list = []  # every message ever sent (the adversary sees them all)
        self.p_sigs: dict[tuple, dict[int, bytes]] = {}  # (inst, view, digest) -> prepares seen
        self.c_sigs: dict[tuple, dict[int, bytes]] = {}
        self.batches: dict[bytes, Batch] = {}
        self.decisions: list[tuple[int, object, bytes]] = []
        self.decided: list[Decided] = []
        self.steps = self.replays = 0
        self.cut: frozenset[int] | None = None
        self.cut_until = 0

    # -- the honest side -----------------------------------------------------------------

    def _emit(self, outs: list, pending: list) -> None:
        for o in outs:
            if isinstance(o, Timer):
                continue
            assert isinstance(o, Send)
            self._see(o.msg)
            for d in o.to:
                if d not in self.byz:
                    pending.append((d, o.msg))

    def _see(self, msg) -> None:
        self.archive.append(msg)
        if isinstance(msg, Vote):
            box = self.p_sigs if msg.phase == b"P" else self.c_sigs
            box.setdefault((msg.inst, msg.view, msg.digest), {})[msg.sender] = msg.sig
        elif isinstance(msg, PrePrepare):
            self.batches[msg.batch.digest] = msg.batch
            self.p_sigs.setdefault((msg.inst, msg.view, msg.batch.digest), {})[msg.sender] = msg.sig

    def _crosses(self, dst: int, msg) -> bool:
        src = getattr(msg, "sender", None)
        if self.cut is None or src is None or src in self.byz:
            return False
        return (src in self.cut) != (dst in self.cut)

    # -- the Byzantine side ----------------------------------------------------------------

    def _sign(self, node: int, data: bytes) -> bytes:
        return self.cons.identities[node].sign(data)

    def _byz_batch(self, r: int, target: int) -> Batch:
        return Batch(r, 0, self.n, 10**6 + 10 * r + int(self.side[target]), ())

    def _byzantine(self, r: int, inst: tuple[int, int], reps: dict, pending: list) -> None:
        rng = self.rng
        target = rng.choice(self.honest)
        b = rng.choice(sorted(self.byz))
        me = reps[target]
        x = self._byz_batch(r, target)
        self.batches[x.digest] = x
        view = me.view if rng.random() < 0.6 else max(0, me.view + rng.choice((-1, 1, 2)))
        act = rng.random()
        msg = None
        if act < 0.2:
            # the twins play honest replicas of this side: the proposal (where one of them is
            # the primary) and every Byzantine prepare and commit for this side's batch
            v = me.view
            p = me.primary(v)
            if p in self.byz:
                sig = self._sign(p, vote_bytes(b"P", inst[0], inst[1], v, x.digest))
                pending.append((target, PrePrepare(inst, v, x, p, sig)))
            for phase in (b"P", b"C"):
                for b2 in sorted(self.byz):
                    sig = self._sign(b2, vote_bytes(phase, inst[0], inst[1], v, x.digest))
                    pending.append((target, Vote(phase, inst, v, x.digest, b2, sig)))
            return
        act = rng.random()
        if act < 0.2 and self.archive:  # replay anything ever seen, from any round or view
            msg = rng.choice(self.archive)
            self.replays += 1
        elif act < 0.35:  # equivocating proposal, where a Byzantine replica is the primary
            views = [v for v in range(view, view + self.n) if me.primary(v) in self.byz]
            if views:
                v = views[0]
                p = me.primary(v)
                msg = PrePrepare(
                    inst, v, x, p, self._sign(p, vote_bytes(b"P", inst[0], inst[1], v, x.digest))
                )
        elif act < 0.6:  # prepare or commit for this side's batch (or one seen)
            digest = x.digest if rng.random() < 0.7 else rng.choice(list(self.batches))
            phase = b"P" if rng.random() < 0.5 else b"C"
            msg = Vote(
                phase,
                inst,
                view,
                digest,
                b,
                self._sign(b, vote_bytes(phase, inst[0], inst[1], view, digest)),
            )
        elif act < 0.72:  # a view change, with a certificate built from collected prepares
            cert = self._cert(inst, view)
            nv = view + 1
            msg = ViewChange(inst, nv, cert, b, self._sign(b, vc_bytes(inst, nv, cert)))
        elif act < 0.9:
            msg = self._forged_new_view(inst, me, x)
        else:
            msg = self._forged_decision(inst)
        if msg is not None:
            self._see(msg)
            pending.append((target, msg))

    def _cert(self, inst, view: int) -> PreparedCert | None:
        keys = [k for k in self.p_sigs if k[0] == inst and k[1] <= view and k[2] in self.batches]
        self.rng.shuffle(keys)
        for k in keys:
            sigs = dict(self.p_sigs[k])
            for b in self.byz:
                sigs.setdefault(b, self._sign(b, vote_bytes(b"P", inst[0], inst[1], k[1], k[2])))
            if len(sigs) >= self.q:
                return PreparedCert(k[1], self.batches[k[2]], tuple(sorted(sigs.items()))[: self.q])
        return None

    def _forged_new_view(self, inst, me: PbftInstance, x: Batch) -> NewView | None:
        """A Byzantine primary's NEW-VIEW from any VIEW-CHANGEs it has (any round or view),
        its own and its twins', for this side's batch."""
        views = [v for v in range(me.view, me.view + 2 * self.n) if me.primary(v) in self.byz]
        if not views:
            return None
        v = views[0]
        p = me.primary(v)
        seen = [m for m in self.archive if isinstance(m, ViewChange) and m.new_view == v]
        self.rng.shuffle(seen)
        vcs: dict[int, ViewChange] = {}
        for m in seen:
            vcs.setdefault(m.sender, m)
        for b in self.byz:
            cert = None if self.rng.random() < 0.5 else self._cert(inst, v - 1)
            vcs.setdefault(b, ViewChange(inst, v, cert, b, self._sign(b, vc_bytes(inst, v, cert))))
        chosen = tuple(sorted(vcs.values(), key=lambda m: m.sender))[: self.q]
        certs = [m.cert for m in chosen if m.cert is not None]
        batch = max(certs, key=lambda c: c.view).batch if certs and self.rng.random() < 0.5 else x
        return NewView(
            inst,
            v,
            chosen,
            batch,
            p,
            self._sign(p, nv_bytes(inst, v, batch.digest)),
            self._sign(p, vote_bytes(b"P", inst[0], inst[1], v, batch.digest)),
        )

    def _forged_decision(self, inst) -> Decided | None:
        keys = [k for k in self.c_sigs if k[0] == inst and k[2] in self.batches]
        if not keys:
            return None
        k = self.rng.choice(keys)
        sigs = dict(self.c_sigs[k])
        for b in self.byz:
            sigs.setdefault(b, self._sign(b, vote_bytes(b"C", inst[0], inst[1], k[1], k[2])))
        qc = tuple(sorted(sigs.items()))[: self.q]
        return Decided(inst, k[1], self.batches[k[2]], qc, next(iter(self.byz)))

    # -- one round -----------------------------------------------------------------------

    def round(self, r: int) -> None:
        rng = self.rng
        inst = (r, 0)
        reps = {
            m: PbftInstance(
                self.cons.identities[m],
                inst,
                self.members,
                self.mem,
                Batch(r, 0, self.n, 1000 * r + m, ()),
                view_timeout_s=TIMEOUT_S,
            )
            for m in self.honest
        }
        pending: list = []
        now = 0.0
        if rng.random() < 0.5 and len(set(self.side.values())) == 2:
            # the Twins cut: the two sides the twins serve cannot hear each other for a while
            self.cut = frozenset(m for m in self.honest if self.side[m])
            self.cut_until = self.steps + rng.randint(50, 60 * self.n)
        for m in self.honest:
            self._emit(reps[m].start(now), pending)
        for _ in range(self.max_steps):
            self.steps += 1
            if all(p.decided is not None for p in reps.values()) and not pending:
                break
            act = rng.random()
            if self.cut is not None and self.steps >= self.cut_until:
                self.cut = None
            if not pending and self.byz and act < 0.8:
                act = 0.1  # nothing in flight: mostly the Byzantine replicas move, time waits
            if act < 0.02 and self.cut is None and len(self.honest) > 1:
                k = rng.randint(1, len(self.honest) - 1)
                self.cut = frozenset(rng.sample(self.honest, k))
                self.cut_until = self.steps + rng.randint(5, 80)
            elif act < 0.27 and self.byz:
                self._byzantine(r, inst, reps, pending)
            elif act < 0.30 or not pending:
                now += rng.uniform(0.0, TIMEOUT_S)
                for m in self.honest:
                    self._emit(reps[m].on_timer(now), pending)
            else:
                i = rng.randrange(len(pending))
                dst, msg = pending[i]
                if self._crosses(dst, msg):
                    continue  # held at the cut until it heals
                if rng.random() < 0.9:
                    pending.pop(i)  # else a duplicate stays behind
                if rng.random() < 0.03:
                    continue  # dropped
                now += rng.uniform(0.0, 0.002)
                self._emit(reps[dst].on_message(msg, now), pending)
        for m, p in reps.items():
            if p.decided is not None:
                self.decisions.append((m, inst, p.decided.batch.digest))
                self.decided.append(p.decided)

    def run(self) -> ScheduleResult:
        for r in range(self.rounds):
            self.round(r)
        bad_qcs = 0
        for d in self.decided:
            if check_qc(Block(0, bytes(32), d.batch, d.view, 0, d.qc), self.mem):
                bad_qcs += 1
        violations = check_agreement(self.decisions)
        return ScheduleResult(
            self.seed,
            self.n,
            tuple(sorted(self.byz)),
            violations,
            bad_qcs,
            self._ledger_ok() if not violations else False,
            len(self.decisions),
            self.steps,
            self.replays,
        )

    def _ledger_ok(self) -> bool:
        """The honest decisions, one block per decided round, in a ledger that verifies."""
        led = Ledger.create(":memory:", self.genesis)
        signers = (self.honest + sorted(self.byz))[: self.q]  # honest first; f+1 must help
        per_round: dict[tuple[int, int], Decided] = {}
        for d in self.decided:
            per_round.setdefault(d.inst, d)
        for inst in sorted(per_round):
            d = per_round[inst]
            blk = Block(led.head_height + 1, led.head_hash, d.batch, d.view, 0, d.qc)
            sigs = tuple((m, self._sign(m, blk.order_bytes())) for m in signers)
            led.append(dataclasses.replace(blk, order_sigs=sigs))
        ok = led.verify().ok
        led.close()
        return ok


def run_schedule(
    seed: int, n: int, n_byz: int | None = None, *, rounds: int = 2, max_steps: int | None = None
) -> ScheduleResult:
    """One seeded schedule of a shard of `n` with `n_byz` Byzantine replicas (default f),
    at most `max_steps` adversary steps a round (default 120·n)."""
    f = fault_bound(n)
    steps = 120 * n if max_steps is None else max_steps
    return _Schedule(seed, n, f if n_byz is None else n_byz, rounds, steps).run()


def run_many(count: int, *, first_seed: int = 0, extra_byzantine: int = 0) -> dict:
    """`count` schedules over n = 4…7 (cycling), with f (+ `extra_byzantine`) Byzantine
    replicas: how many were unsafe, and the first unsafe seeds."""
    unsafe, decided, replays = [], 0, 0
    for k in range(count):
        seed = first_seed + k
        n = 4 + k % 4
        res = run_schedule(seed, n, fault_bound(n) + extra_byzantine)
        decided += res.decided
        replays += res.replays
        if not res.safe:
            unsafe.append((seed, n))
    return {
        "schedules": count,
        "unsafe": len(unsafe),
        "first_unsafe": unsafe[:5],
        "decisions": decided,
        "replays": replays,
    }
