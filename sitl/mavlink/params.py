"""The parameter protocol: PARAM_REQUEST_LIST (rate-limited per sender), PARAM_REQUEST_READ by
name or index, PARAM_SET answered with the value in force. The table is `sitl.params`."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from sitl.mavlink import Refused
from sitl.outbox import ENC, Outbox
from sitl.params import ParamTable

PARAM_LIST_PERIOD_S = 1.0
"""Shortest wall-clock interval between two full parameter lists sent to one sender."""


class ParamProtocol:
    """Answers parameter requests from `table` into `out`."""

    def __init__(self, table: ParamTable, out: Outbox, max_senders: int = 16) -> None:
        self.table = table
        self.out = out
        self.max_senders = max_senders
        self.list_sent: dict[tuple, float] = {}
        """Sender → wall time its last full list was sent."""

    def value(self, i: int):
        p = self.table.by_index(i)
        return ENC.param_value_encode(
            param_id=p.name.encode(),
            param_value=float(p.value),
            param_type=p.ptype,
            param_count=len(self.table),
            param_index=i,
        )

    def request_list(self, m, addr: tuple, wall_s: float) -> None:
        # the full list is ~20 frames for one small request: at most once per
        # PARAM_LIST_PERIOD_S per sender, so spoofed requests cannot turn it into a flood
        last = self.list_sent.get(addr)
        if last is not None and wall_s - last < PARAM_LIST_PERIOD_S:
            raise Refused()
        if len(self.list_sent) >= self.max_senders:
            self.list_sent.pop(min(self.list_sent, key=self.list_sent.get))
        self.list_sent[addr] = wall_s
        for i in range(len(self.table)):
            self.out.send(self.value(i), addr)

    def request_read(self, m, addr: tuple) -> None:
        if m.param_index >= 0:
            if self.table.by_index(m.param_index) is None:
                raise Refused()
            self.out.send(self.value(m.param_index), addr)
            return
        name = param_name(m.param_id)
        if self.table.get(name) is None:
            raise Refused()
        self.out.send(self.value(self.table.index(name)), addr)

    def set(self, m, addr: tuple) -> None:
        name = param_name(m.param_id)
        ok, why = self.table.set(name, float(m.param_value))
        if not ok and self.table.get(name) is None:
            raise Refused(f"Param: {why}")  # unknown name: no PARAM_VALUE, as ArduPilot
        if not ok:
            self.out.text(mavlink.MAV_SEVERITY_WARNING, f"Param: {why}")
        # Success or not, answer with the value now in force (ArduPilot and PX4 both do).
        msg = self.value(self.table.index(name))
        self.out.send(msg, addr)
        if ok:
            self.out.send(msg)
        else:
            raise Refused()


def param_name(pid) -> str:
    if isinstance(pid, bytes):
        pid = pid.decode("ascii", errors="replace")
    return str(pid).rstrip("\x00")
