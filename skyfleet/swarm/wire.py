"""The agents' typed messages ↔ skyfleet dialect messages: one encoder and one decoder per type.

`encode(dialect, msg)` gives the dialect message for a typed one (`offload.Request`, …,
`Beacon`, `TaskUpload`, `replica.SyncRequest`); `decode(mavmsg)` the typed message back (None
for a dialect message that has no typed form here). A `replica.BlockOffer` is several frames
(`frames`: SKY_SYNC_BLOCK, then the entry as SKY_CHUNK fragments), put back together by a
receiving node's `Inbox`, which holds the bounded reassembly buffer. Times on the wire are
microseconds (uint64) where they are absolute, seconds (float) where they are durations.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from skyfleet.comms.chunks import Reassembler, fragment
from skyfleet.swarm.consensus import CheckpointVote, Framed, OrderVote, TxOffer
from skyfleet.swarm.ground import GROUND_NODE
from skyfleet.swarm.offload import Accept, Decline, Request, Result, Task
from skyfleet.swarm.replica import BlockOffer, SyncRequest
from skyfleet.trust.messages import (
    decode_batch,
    decode_cert,
    decode_decided_body,
    decode_new_view_body,
    encode_batch,
    encode_cert,
    encode_decided_body,
    encode_new_view_body,
)
from skyfleet.trust.pbft import Decided, NewView, PrePrepare, ViewChange, Vote

OBJECT_BATCH, OBJECT_CERT, OBJECT_NEW_VIEW, OBJECT_DECIDED, OBJECT_BLOCK = 1, 2, 3, 4, 5
"""SKY_OBJECT kinds: a proposed batch, a prepared certificate, a NEW-VIEW body, a decision,
a ledger entry (block sync)."""
PHASES = {b"P": 1, b"C": 2, b"O": 3}
"""SKY_VOTE: PREPARE, COMMIT, ORDER."""
_PHASE_OF = {v: k for k, v in PHASES.items()}


@dataclass(frozen=True)
class Beacon:
    """What a node tells its neighbours each slot (SKY_BEACON)."""

    node: int
    time_s: float
    pos_enu_m: tuple[float, float, float]
    vel_enu_mps: tuple[float, float, float]
    backlog_s: float
    cpu_max_hz: float
    f_alloc_hz: float
    shard: int = 0
    role: int = 0
    height: int = 0


@dataclass(frozen=True)
class TaskUpload:
    """A ground device's task, delivered to its home aircraft (SKY_TASK)."""

    task: Task
    device: int


def _us(t_s: float) -> int:
    return max(0, round(t_s * 1e6))


def _s(t_us: int) -> float:
    return t_us / 1e6


def _task_fields(t: Task) -> dict[str, Any]:
    """The fields SKY_OFFLOAD_REQUEST and SKY_TASK share: a task's id, size and deadline."""
    return {
        "slot_start_usec": _us(t.slot_start_s),
        "task": t.task,
        "data_bits": round(t.data_bits),
        "cycles": round(t.cycles),
        "deadline": t.deadline_s - t.slot_start_s,
    }


def _request(d: Any, m: Request) -> Any:
    return d.MAVLink_sky_offload_request_message(
        requester=m.task.requester, provider=m.provider, **_task_fields(m.task)
    )


def _task_of(m: Any) -> Task:
    start = _s(m.slot_start_usec)
    return Task(
        task=m.task,
        requester=m.requester if hasattr(m, "requester") else m.aircraft,
        data_bits=float(m.data_bits),
        cycles=float(m.cycles),
        slot_start_s=start,
        deadline_s=start + float(m.deadline),
    )


def _beacon(d: Any, b: Beacon) -> Any:
    (x, y, z), (vx, vy, vz) = b.pos_enu_m, b.vel_enu_mps
    return d.MAVLink_sky_beacon_message(
        time_usec=_us(b.time_s),
        node=b.node,
        x=x,
        y=y,
        z=z,
        vx=vx,
        vy=vy,
        vz=vz,
        backlog=b.backlog_s,
        cpu_max=b.cpu_max_hz,
        f_alloc=b.f_alloc_hz,
        shard=b.shard,
        role=b.role,
        height=b.height,
    )


def _task_upload(d: Any, u: TaskUpload) -> Any:
    return d.MAVLink_sky_task_message(
        device=u.device, aircraft=u.task.requester, **_task_fields(u.task)
    )


def _vote(d: Any, v: Vote) -> Any:
    r, sh = v.inst
    return d.MAVLink_sky_pbft_vote_message(
        phase=PHASES[v.phase],
        round=r,
        shard=sh,
        view=v.view,
        sender=v.sender,
        digest=v.digest,
        sig=v.sig,
    )


def _order(d: Any, v: OrderVote) -> Any:
    r, sh = v.inst
    return d.MAVLink_sky_pbft_vote_message(
        phase=PHASES[b"O"],
        round=r,
        shard=sh,
        view=v.view,
        sender=v.sender,
        digest=v.block_hash,
        sig=v.sig,
    )


ENCODERS: dict[type, Callable[[Any, Any], Any]] = {
    Vote: _vote,
    OrderVote: _order,
    CheckpointVote: lambda d, m: d.MAVLink_sky_pbft_checkpoint_message(
        height=m.height, sender=m.sender, digest=m.state_digest, sig=m.sig
    ),
    TxOffer: lambda d, m: d.MAVLink_sky_tx_message(
        sender=m.sender, len=len(m.raw), data=m.raw.ljust(240, b"\x00")
    ),
    Request: _request,
    Accept: lambda d, m: d.MAVLink_sky_offload_accept_message(
        task=m.task,
        requester=m.requester,
        provider=m.provider,
        finish=m.finish_s,
        f_commit=m.f_commit_hz,
        p_tx=m.p_tx_w,
    ),
    Decline: lambda d, m: d.MAVLink_sky_offload_decline_message(
        task=m.task, requester=m.requester, provider=m.provider, reason=m.reason
    ),
    Result: lambda d, m: d.MAVLink_sky_offload_result_message(
        task=m.task,
        requester=m.requester,
        provider=m.provider,
        result_hash=m.result_hash,
        t_compute=m.t_compute_s,
    ),
    Beacon: _beacon,
    TaskUpload: _task_upload,
    SyncRequest: lambda d, m: d.MAVLink_sky_sync_request_message(
        sender=m.sender,
        target=m.target,
        from_height=m.from_height,
        to_height=m.to_height,
        kind=OBJECT_BLOCK,
    ),
}


def _vote_of(m: Any) -> Any:
    phase = _PHASE_OF.get(m.phase)
    inst, digest, sig = (m.round, m.shard), bytes(m.digest), bytes(m.sig)
    if phase is None:
        return None
    if phase == b"O":
        return OrderVote(inst, m.view, digest, m.sender, sig)
    return Vote(phase, inst, m.view, digest, m.sender, sig)


DECODERS: dict[str, Callable[[Any], Any]] = {
    "SKY_PBFT_VOTE": _vote_of,
    "SKY_PBFT_CHECKPOINT": lambda m: CheckpointVote(
        m.height, bytes(m.digest), m.sender, bytes(m.sig)
    ),
    "SKY_TX": lambda m: TxOffer(m.sender, bytes(m.data)[: m.len]) if m.len <= 240 else None,
    "SKY_OFFLOAD_REQUEST": lambda m: Request(_task_of(m), m.provider),
    "SKY_OFFLOAD_ACCEPT": lambda m: Accept(
        m.task, m.requester, m.provider, float(m.finish), float(m.f_commit), float(m.p_tx)
    ),
    "SKY_OFFLOAD_DECLINE": lambda m: Decline(m.task, m.requester, m.provider, m.reason),
    "SKY_OFFLOAD_RESULT": lambda m: Result(
        m.task, m.requester, m.provider, bytes(m.result_hash).ljust(32, b"\x00"), m.t_compute
    ),
    "SKY_BEACON": lambda m: Beacon(
        node=m.node,
        time_s=_s(m.time_usec),
        pos_enu_m=(m.x, m.y, m.z),
        vel_enu_mps=(m.vx, m.vy, m.vz),
        backlog_s=m.backlog,
        cpu_max_hz=m.cpu_max,
        f_alloc_hz=m.f_alloc,
        shard=m.shard,
        role=m.role,
        height=m.height,
    ),
    "SKY_TASK": lambda m: TaskUpload(_task_of(m), m.device),
    "SKY_SYNC_REQUEST": lambda m: (
        SyncRequest(m.sender, m.target, m.from_height, m.to_height)
        if m.kind == OBJECT_BLOCK
        else None
    ),
}


def encode(dialect: Any, msg: Any) -> Any:
    return ENCODERS[type(msg)](dialect, msg)


def decode(mavmsg: Any) -> Any | None:
    dec = DECODERS.get(mavmsg.get_type())
    return None if dec is None else dec(mavmsg)


def _framed(d: Any, f: Framed) -> tuple[Any, int, bytes]:
    """A PBFT message with a body: its header message, the body's object kind and bytes."""
    m, obj = f.msg, f.object
    r, sh = m.inst
    if isinstance(m, PrePrepare):
        body = encode_batch(m.batch)
        head = d.MAVLink_sky_pbft_preprepare_message(
            round=r,
            shard=sh,
            view=m.view,
            sender=m.sender,
            digest=m.batch.digest,
            sig=m.sig,
            object=obj,
            object_len=len(body),
        )
        return head, OBJECT_BATCH, body
    if isinstance(m, ViewChange):
        body = b"" if m.cert is None else encode_cert(m.cert)
        head = d.MAVLink_sky_pbft_view_change_message(
            round=r,
            shard=sh,
            new_view=m.new_view,
            sender=m.sender,
            sig=m.sig,
            object=obj if body else 0,
            object_len=len(body),
        )
        return head, OBJECT_CERT, body
    if isinstance(m, NewView):
        body = encode_new_view_body(m.vcs, m.batch)
        head = d.MAVLink_sky_pbft_new_view_message(
            round=r,
            shard=sh,
            view=m.view,
            sender=m.sender,
            sig=m.sig,
            psig=m.psig,
            object=obj,
            object_len=len(body),
        )
        return head, OBJECT_NEW_VIEW, body
    if isinstance(m, Decided):
        body = encode_decided_body(m.qc, m.batch)
        head = d.MAVLink_sky_pbft_decided_message(
            round=r,
            shard=sh,
            view=m.view,
            sender=m.sender,
            digest=m.batch.digest,
            object=obj,
            object_len=len(body),
        )
        return head, OBJECT_DECIDED, body
    raise TypeError(f"no framing for {type(m).__name__}")


def frames(dialect: Any, msg: Any) -> list[Any]:
    """The dialect messages that carry `msg` (one, or a header and its body's chunks)."""
    if isinstance(msg, BlockOffer):
        head = dialect.MAVLink_sky_sync_block_message(
            sender=msg.sender,
            target=msg.target,
            height=msg.height,
            block_hash=msg.block_hash,
            object=msg.object,
            object_len=len(msg.body),
        )
        return [head, *fragment(dialect, msg.sender, msg.object, OBJECT_BLOCK, msg.body)]
    if isinstance(msg, ViewChange) and msg.cert is None:
        return [_framed(dialect, Framed(msg, 0))[0]]
    if isinstance(msg, Framed):
        head, kind, body = _framed(dialect, msg)
        if not body:
            return [head]
        return [head, *fragment(dialect, msg.msg.sender, msg.object, kind, body)]
    return [encode(dialect, msg)]


def _with_body(head: Any, kind: int, body: bytes) -> Any:
    """The PBFT message a header and its reassembled body make (ValueError if malformed)."""
    inst = (head.round, head.shard)
    t = head.get_type()
    if t == "SKY_PBFT_PREPREPARE" and kind == OBJECT_BATCH:
        return PrePrepare(inst, head.view, decode_batch(body), head.sender, bytes(head.sig))
    if t == "SKY_PBFT_VIEW_CHANGE" and kind == OBJECT_CERT:
        cert = decode_cert(body) if body else None
        return ViewChange(inst, head.new_view, cert, head.sender, bytes(head.sig))
    if t == "SKY_PBFT_NEW_VIEW" and kind == OBJECT_NEW_VIEW:
        vcs, batch = decode_new_view_body(body)
        return NewView(inst, head.view, vcs, batch, head.sender, bytes(head.sig), bytes(head.psig))
    if t == "SKY_PBFT_DECIDED" and kind == OBJECT_DECIDED:
        qc, batch = decode_decided_body(body)
        return Decided(inst, head.view, batch, qc, head.sender)
    raise ValueError(f"a {t} header with an object of kind {kind}")


HEADERS = ("SKY_PBFT_PREPREPARE", "SKY_PBFT_VIEW_CHANGE", "SKY_PBFT_NEW_VIEW", "SKY_PBFT_DECIDED")
"""Header messages whose body follows as a chunked object."""


SENDER_FIELD = {
    "SKY_BEACON": "node",
    "SKY_COMMITMENT": "node",
    "SKY_OFFLOAD_REQUEST": "requester",
    "SKY_OFFLOAD_FEEDBACK": "requester",
    "SKY_OFFLOAD_ACCEPT": "provider",
    "SKY_OFFLOAD_DECLINE": "provider",
    "SKY_OFFLOAD_RESULT": "provider",
    "SKY_TX": "sender",
    "SKY_SYNC_REQUEST": "sender",
    "SKY_SYNC_BLOCK": "sender",
    "SKY_REPUTATION": "sender",
}
"""The field that names the node that sent a message, for every message a node only ever sends
under its own name. PBFT messages and their chunks are not bound: a decision is relayed down
the dissemination tree under its decider's name, and what they carry is authenticated by its
sender's Ed25519 signature or the decision's quorum certificate (`trust.pbft`)."""
RECEIVER_FIELD = {
    "SKY_TASK": "aircraft",
    "SKY_OFFLOAD_REQUEST": "provider",
    "SKY_OFFLOAD_ACCEPT": "requester",
    "SKY_OFFLOAD_DECLINE": "requester",
    "SKY_OFFLOAD_RESULT": "requester",
    "SKY_SYNC_REQUEST": "target",
    "SKY_SYNC_BLOCK": "target",
}
"""The field that names the node a point-to-point message is for."""
REFUSALS = ("wrong_sender", "misaddressed")


def claimed_sender(mavmsg: Any) -> int | None:
    """The node a dialect message says sent it (the ground gateway for SKY_TASK; None for a
    message that is not bound to its signer)."""
    kind = mavmsg.get_type()
    if kind == "SKY_TASK":
        return GROUND_NODE
    field = SENDER_FIELD.get(kind)
    return None if field is None else getattr(mavmsg, field)


class Inbox:
    """A node's decoder: typed messages from dialect messages, block offers reassembled from
    their chunks in a bounded buffer (`comms.chunks.Reassembler`).

    A message bound to its sender (`SENDER_FIELD`) is taken only from the node whose link key
    signed its frame (the frame's system id, which the gate checked, is the message's sender
    field + 1; a task only from the ground gateway), and a point-to-point one only when it is
    meant for this node: a member holds the key table and could
    otherwise sign one message as another member. Refusals are counted (`refused`)."""

    def __init__(self, node: int, max_headers: int = 256) -> None:
        self.node = node
        self.refused = dict.fromkeys(REFUSALS, 0)
        self.reassembler = Reassembler(max_objects=32, max_bytes=1 << 20)
        self._heads: dict[tuple[int, int], Any] = {}
        self._max_headers = max_headers
        self.malformed = 0
        """Consensus objects that did not decode (or came without their header)."""

    def _keep(self, key: tuple[int, int], head: Any) -> None:
        if len(self._heads) >= self._max_headers:
            self._heads.pop(next(iter(self._heads)))
        self._heads[key] = head

    def take(self, mavmsg: Any, now_s: float) -> Any | None:
        kind = mavmsg.get_type()
        claimed = claimed_sender(mavmsg)
        if claimed is not None and mavmsg.get_srcSystem() != claimed + 1:
            self.refused["wrong_sender"] += 1
            return None
        to = RECEIVER_FIELD.get(kind)
        if to is not None and getattr(mavmsg, to) != self.node:
            self.refused["misaddressed"] += 1
            return None
        if kind == "SKY_SYNC_BLOCK":
            if mavmsg.target == self.node:
                self._keep((mavmsg.sender, mavmsg.object), mavmsg)
            return None
        if kind in HEADERS:
            if kind == "SKY_PBFT_VIEW_CHANGE" and mavmsg.object == 0:
                return _with_body(mavmsg, OBJECT_CERT, b"")
            self._keep((mavmsg.sender, mavmsg.object), mavmsg)
            return None
        if kind == "SKY_CHUNK":
            whole = self.reassembler.add(mavmsg, now_s)
            if whole is None:
                return None
            sender, obj, okind, body = whole
            head = self._heads.pop((sender, obj), None)
            if okind == OBJECT_BLOCK:
                height = -1 if head is None else head.height
                digest = b"" if head is None else bytes(head.block_hash)
                return BlockOffer(sender, self.node, height, digest, obj, body)
            if head is None or head.get_type() not in HEADERS:
                self.malformed += 1
                return None
            try:
                return _with_body(head, okind, body)
            except ValueError:
                self.malformed += 1
                return None
        return decode(mavmsg)


__all__ = [
    "REFUSALS",
    "Beacon",
    "claimed_sender",
    "DECODERS",
    "ENCODERS",
    "Inbox",
    "OBJECT_BLOCK",
    "TaskUpload",
    "decode",
    "encode",
    "frames",
]
