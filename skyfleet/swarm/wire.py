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
from skyfleet.swarm.offload import Accept, Decline, Request, Result, Task
from skyfleet.swarm.replica import BlockOffer, SyncRequest

OBJECT_BLOCK = 5
"""SKY_OBJECT_BLOCK: a ledger entry (block sync)."""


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


ENCODERS: dict[type, Callable[[Any, Any], Any]] = {
    Request: _request,
    Accept: lambda d, m: d.MAVLink_sky_offload_accept_message(
        task=m.task, requester=m.requester, provider=m.provider, finish=m.finish_s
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

DECODERS: dict[str, Callable[[Any], Any]] = {
    "SKY_OFFLOAD_REQUEST": lambda m: Request(_task_of(m), m.provider),
    "SKY_OFFLOAD_ACCEPT": lambda m: Accept(m.task, m.requester, m.provider, float(m.finish)),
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


def frames(dialect: Any, msg: Any) -> list[Any]:
    """The dialect messages that carry `msg` (one, or a block offer's header and chunks)."""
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
    return [encode(dialect, msg)]


class Inbox:
    """A node's decoder: typed messages from dialect messages, block offers reassembled from
    their chunks in a bounded buffer (`comms.chunks.Reassembler`)."""

    def __init__(self, node: int, max_headers: int = 256) -> None:
        self.node = node
        self.reassembler = Reassembler(max_objects=32, max_bytes=1 << 20)
        self._heads: dict[tuple[int, int], Any] = {}
        self._max_headers = max_headers

    def take(self, mavmsg: Any, now_s: float) -> Any | None:
        kind = mavmsg.get_type()
        if kind == "SKY_SYNC_BLOCK":
            if mavmsg.target == self.node:
                if len(self._heads) >= self._max_headers:
                    self._heads.pop(next(iter(self._heads)))
                self._heads[(mavmsg.sender, mavmsg.object)] = mavmsg
            return None
        if kind == "SKY_CHUNK":
            whole = self.reassembler.add(mavmsg, now_s)
            if whole is None or whole[2] != OBJECT_BLOCK:
                return None
            sender, obj, _, body = whole
            head = self._heads.pop((sender, obj), None)
            height = -1 if head is None else head.height
            digest = b"" if head is None else bytes(head.block_hash)
            return BlockOffer(sender, self.node, height, digest, obj, body)
        return decode(mavmsg)


__all__ = [
    "Beacon",
    "DECODERS",
    "ENCODERS",
    "Inbox",
    "OBJECT_BLOCK",
    "TaskUpload",
    "decode",
    "encode",
    "frames",
]
