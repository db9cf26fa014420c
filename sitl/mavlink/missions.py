"""The mission protocol for MISSION, FENCE and RALLY: stored items per type, one upload at a
time bound to the sender that started it, download, clear and set-current. Items are stored,
not flown."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from sitl.mavlink import Refused
from sitl.outbox import ENC, Outbox

MAX_ITEMS = 500


@dataclass(frozen=True)
class Item:
    """A mission item in MISSION_ITEM_INT form (lat/lon as degE7)."""

    frame: int
    command: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float

    @classmethod
    def of(cls, m) -> Item:
        """From MISSION_ITEM_INT, or MISSION_ITEM with float lat/lon (stored as the INT form)."""
        x, y = m.x, m.y
        if m.get_type() == "MISSION_ITEM":
            x = int(m.x * 1e7) if math.isfinite(m.x) else 0
            y = int(m.y * 1e7) if math.isfinite(m.y) else 0
        return cls(
            m.frame, m.command, m.autocontinue, m.param1, m.param2, m.param3, m.param4, x, y, m.z
        )


@dataclass
class Missions:
    """Stored items per mission type (0 mission, 1 fence, 2 rally) and the upload in progress."""

    out: Outbox
    items: dict[int, list[Item]] = field(default_factory=lambda: {0: [], 1: [], 2: []})
    upload_type: int = -1
    upload_count: int = 0
    upload_items: list[Item] = field(default_factory=list)
    upload_peer: tuple | None = None

    def _ack(self, m, addr, result: int, mtype: int) -> None:
        self.out.send(
            ENC.mission_ack_encode(
                target_system=m.get_srcSystem(),
                target_component=m.get_srcComponent(),
                type=result,
                mission_type=mtype,
            ),
            addr,
        )

    def _request(self, src: tuple, seq: int, mtype: int, addr) -> None:
        self.out.send(
            ENC.mission_request_int_encode(
                target_system=src[0], target_component=src[1], seq=seq, mission_type=mtype
            ),
            addr,
        )

    def on_request_list(self, m, addr) -> None:
        mtype = getattr(m, "mission_type", 0)
        self.out.send(
            ENC.mission_count_encode(
                target_system=m.get_srcSystem(),
                target_component=m.get_srcComponent(),
                count=len(self.items.get(mtype, [])),
                mission_type=mtype,
            ),
            addr,
        )

    def on_request(self, m, addr) -> None:
        mtype = getattr(m, "mission_type", 0)
        items = self.items.get(mtype, [])
        if not (0 <= m.seq < len(items)):
            return self._ack(m, addr, mavlink.MAV_MISSION_INVALID_SEQUENCE, mtype)
        it = items[m.seq]
        self.out.send(
            ENC.mission_item_int_encode(
                target_system=m.get_srcSystem(),
                target_component=m.get_srcComponent(),
                seq=m.seq,
                frame=it.frame,
                command=it.command,
                current=0,
                autocontinue=it.autocontinue,
                param1=it.param1,
                param2=it.param2,
                param3=it.param3,
                param4=it.param4,
                x=it.x,
                y=it.y,
                z=it.z,
                mission_type=mtype,
            ),
            addr,
        )

    def on_count(self, m, addr) -> None:
        mtype = getattr(m, "mission_type", 0)
        if mtype not in self.items:
            return self._ack(m, addr, mavlink.MAV_MISSION_UNSUPPORTED, mtype)
        if m.count > MAX_ITEMS:
            return self._ack(m, addr, mavlink.MAV_MISSION_NO_SPACE, mtype)
        if m.count == 0:
            self.items[mtype] = []
            return self._ack(m, addr, mavlink.MAV_MISSION_ACCEPTED, mtype)
        self.upload_type, self.upload_count, self.upload_items = mtype, m.count, []
        self.upload_peer = (m.get_srcSystem(), m.get_srcComponent())
        self._request(self.upload_peer, 0, mtype, addr)

    def on_item(self, m, addr) -> None:
        mtype = getattr(m, "mission_type", 0)
        src = (m.get_srcSystem(), m.get_srcComponent())
        if self.upload_type != -1 and src != self.upload_peer:
            # an upload belongs to the sender that started it (as ArduPilot): others' items
            # are ignored and counted, never appended
            raise Refused()
        if self.upload_type != mtype or m.seq != len(self.upload_items):
            return self._ack(m, addr, mavlink.MAV_MISSION_INVALID_SEQUENCE, mtype)
        self.upload_items.append(Item.of(m))
        if len(self.upload_items) == self.upload_count:
            self.items[mtype] = self.upload_items
            self.upload_type = -1
            self._ack(m, addr, mavlink.MAV_MISSION_ACCEPTED, mtype)
        else:
            self._request(src, len(self.upload_items), mtype, addr)

    def on_clear_all(self, m, addr) -> None:
        mtype = getattr(m, "mission_type", 0)
        if mtype == mavlink.MAV_MISSION_TYPE_ALL:
            for k in self.items:
                self.items[k] = []
        elif mtype in self.items:
            self.items[mtype] = []
        self._ack(m, addr, mavlink.MAV_MISSION_ACCEPTED, mtype)

    def on_set_current(self, m, addr) -> None:
        if 0 <= m.seq < len(self.items[0]):
            self.out.send(ENC.mission_current_encode(seq=m.seq))
