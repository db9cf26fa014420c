"""The radio between nodes that run as programs of their own: the medium emulator (`skyfleet
medium`) and the swarm clock every such program keeps.

`MediumServer` is the SIL swarm's router (`comms.router`: the A2A model's delay, range and
outage, one port per destination) as a process that nodes address as their mesh, as EMANE or
ns-3 stand between unmodified nodes. It knows no node's address up front: the first frame from
an address whose MAVLink 2 signature checks under a node's link key binds that address to the
node. It learns where the aircraft are from the nodes' own beacons (SKY_BEACON: position and
velocity, extrapolated to now), not from the vehicles' telemetry: the medium then needs nothing
but the mesh traffic, as a radio does, and a node's vehicle link stays the node's alone. The
cost is that positions are a beacon old (one slot; extrapolated with the beacon's velocity).
Each beacon is also handed to the ground gateway once it has said hello (the gateway attaches
its devices to aircraft by where they are), outside the A2A model.

`SwarmClock` is the time of every program of such a swarm: simulation seconds since an agreed
Unix instant (``--start``) at ``--speedup`` sim seconds per wall second — the rate the vehicles
run at (1 for real ones). Programs on separate computers agree on it as far as their clocks
agree (NTP or GPS time); the signed frames' timestamps are the same time (`unix`).
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from skyfleet.comms import dialect
from skyfleet.comms.medium import Medium
from skyfleet.comms.router import Router
from skyfleet.comms.signing import FrameGate
from skyfleet.lacnet.world import World
from skyfleet.swarm.ground import GROUND_NODE
from skyfleet.swarm.wire import Beacon, decode

HELLO_S = 1.0
"""Wall seconds between the hellos a program sends the medium (its address may change)."""
STALE_S = 5.0
"""A beacon older than this is not extrapolated further (the aircraft is taken where it was)."""


def hello(mod, endpoint, medium: tuple[str, int]) -> None:
    """A signed HEARTBEAT to the medium's own port: binds the sender's address there."""
    hb = mod.MAVLink_heartbeat_message(
        mod.MAV_TYPE_ONBOARD_CONTROLLER, mod.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
    )
    endpoint.send(hb, medium)


@dataclass(frozen=True)
class SwarmClock:
    start_unix: float
    speedup: float = 1.0

    def now(self) -> float:
        """Simulation seconds since the start (negative before it)."""
        return (time.time() - self.start_unix) * self.speedup

    def unix(self) -> float:
        """The simulation clock as Unix time (the signing timestamps' clock)."""
        return self.start_unix + self.now()

    def wall_s(self, sim_s: float) -> float:
        """Wall seconds that `sim_s` of simulation time take."""
        return sim_s / self.speedup


@dataclass
class Heard:
    """Where the aircraft are, as their beacons say."""

    pos: np.ndarray
    vel: np.ndarray
    at_s: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        if len(self.at_s) != len(self.pos):
            self.at_s = np.full(len(self.pos), -np.inf)

    def update(self, b: Beacon) -> bool:
        """Take a beacon (False: not newer than the last one of its node)."""
        if not 0 <= b.node < len(self.pos) or b.time_s <= self.at_s[b.node]:
            return False
        self.pos[b.node], self.vel[b.node], self.at_s[b.node] = b.pos_enu_m, b.vel_enu_mps, b.time_s
        return True

    def at(self, now_s: float) -> np.ndarray:
        """Positions extrapolated to `now_s` with the beacons' velocities (at most `STALE_S`)."""
        age = np.clip(now_s - self.at_s, 0.0, STALE_S)
        age[~np.isfinite(self.at_s)] = 0.0
        return self.pos + self.vel * age[:, None]


class MediumServer:
    """The medium as a program (see the module docstring)."""

    def __init__(
        self,
        sc,
        seed: int,
        links: dict[int, bytes],
        clock: SwarmClock,
        host: str = "127.0.0.1",
        port: int = 14600,
    ) -> None:
        self.sc, self.clock = sc, clock
        self.mod = dialect.load()
        self.n = sc.n_uav
        self.gate = FrameGate(self.mod, links, clock.unix)
        world = World.draw(sc, seed)
        self.heard = Heard(world.pos_enu_m.copy(), np.zeros((self.n, 3)))
        rng = np.random.default_rng(np.random.SeedSequence([seed, 0x3ED1]))
        self.router = Router(
            Medium(sc.comms, sc.trust.r_min_bps, rng),
            dict.fromkeys(range(self.n)),
            clock.now,
            positions=lambda: self.heard.at(clock.now()),
            refresh_s=0.1,
            host=host,
            base_port=port,
            identify=self._identify,
            direct=frozenset({GROUND_NODE}),
            tap=self._tap,
        )
        self.beacons = 0
        self._identified = b""
        self.links = links
        self._taps: dict[int, FrameGate] = {}

    @property
    def address(self) -> tuple[str, int]:
        return self.router.source

    def _identify(self, addr: tuple[str, int], data: bytes) -> int | None:
        """The node whose link key signed this datagram (None: no member's)."""
        for m in self.gate.feed(data):
            node = m.get_srcSystem() - 1
            if node in range(self.n) or node == GROUND_NODE:
                if node != GROUND_NODE:
                    self._beacon(m)
                self._identified = data  # its signature is spent: `_tap` skips it
                return node
        return None

    def _tap(self, src: int, dst: int, data: bytes, now_s: float) -> None:
        """Read a beacon's position (and hand the beacon to the ground). Each destination port
        has a gate of its own: a sender's frames to one port arrive in its send order, those
        to different ports need not."""
        if src == GROUND_NODE or len(data) < 10 or data[0] != 0xFD or data is self._identified:
            return
        if int.from_bytes(data[7:10], "little") != self.mod.MAVLINK_MSG_ID_SKY_BEACON:
            return
        gate = self._taps.get(dst)
        if gate is None:
            gate = self._taps[dst] = FrameGate(self.mod, self.links, self.clock.unix)
        for m in gate.feed(data):
            if m.get_srcSystem() - 1 == src and self._beacon(m):
                self.router.send_now(GROUND_NODE, data)

    def _beacon(self, m) -> bool:
        b = decode(m)
        if isinstance(b, Beacon) and b.node == m.get_srcSystem() - 1 and self.heard.update(b):
            self.beacons += 1
            return True
        return False

    def serve(self, until_s: float, stop=lambda: False) -> None:
        """Forward frames until simulation time `until_s` (or `stop()`)."""
        r = self.router
        while self.clock.now() < until_s and not stop():
            due = r.next_due()
            wait = 0.05 if due is None else self.clock.wall_s(due - self.clock.now())
            r.poll(min(max(wait, 0.0), 0.05))
            r.flush()

    def stats(self) -> dict:
        r = self.router
        return {
            "forwarded": r.forwarded,
            "dropped": dict(r.dropped),
            "bound": r.bound,
            "beacons": self.beacons,
            "nodes_heard": int(np.isfinite(self.heard.at_s).sum()),
            "refused": dict(
                sum((Counter(g.dropped) for g in [self.gate, *self._taps.values()]), Counter())
            ),
            "cpu_s": round(time.process_time(), 2),
        }

    def close(self) -> None:
        self.router.close()


__all__ = ["HELLO_S", "Heard", "MediumServer", "SwarmClock", "hello"]
