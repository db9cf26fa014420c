"""The agents' typed messages ↔ skyfleet dialect messages: one encoder and one decoder per type.

`encode(dialect, msg)` gives the dialect message for a typed one (`offload.Request`, …,
`Beacon`, `TaskUpload`); `decode(mavmsg)` the typed message back (None for a dialect message
that has no typed form here). Times on the wire are microseconds (uint64) where they are
absolute, seconds (float) where they are durations.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from skyfleet.swarm.offload import Accept, Decline, Request, Result, Task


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
}


def encode(dialect: Any, msg: Any) -> Any:
    return ENCODERS[type(msg)](dialect, msg)


def decode(mavmsg: Any) -> Any | None:
    dec = DECODERS.get(mavmsg.get_type())
    return None if dec is None else dec(mavmsg)


__all__ = ["Beacon", "DECODERS", "ENCODERS", "TaskUpload", "decode", "encode"]
