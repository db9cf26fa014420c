"""The ground gateway as a program of its own (`skyfleet ground`): the scenario's ground devices
(`swarm.ground`) uploading their tasks to the aircraft over the network.

Each slot k (at k·Δt on the `SwarmClock`) the devices release their tasks; each device attaches
to the aircraft with the best mean A2G gain at the positions the nodes' beacons gave (the
medium hands the gateway every beacon), and each task leaves as a signed SKY_TASK (the
gateway's own link key) to its home aircraft's port on the medium when its upload completes
(Eqs. 2-8 at the device's power: the A2G uplink is modelled here, so the medium forwards these
frames at once). The gateway says hello to the medium every second, so the medium knows where
to hand it the beacons.

It sends until `until_s` (the nodes' end less a second, so that whatever it sends is still
received); an upload that would complete later is not sent but counted (`unsent`), and with a
drain of at least T^max + 1 s every such task is past its deadline already — a failed task,
as the fast path counts an upload that outlasts the deadline.
"""

from __future__ import annotations

import heapq
import time
from collections import Counter

import numpy as np

from skyfleet.comms import dialect
from skyfleet.comms.endpoint import UdpEndpoint
from skyfleet.comms.signing import FrameGate, FrameSigner
from skyfleet.lacnet.world import World
from skyfleet.swarm.ground import GROUND_NODE, GroundDevices
from skyfleet.swarm.radio import HELLO_S, Heard, SwarmClock, hello
from skyfleet.swarm.wire import Beacon, TaskUpload, decode, encode


class GroundGateway:
    def __init__(
        self,
        sc,
        seed: int,
        links: dict[int, bytes],
        clock: SwarmClock,
        medium: tuple[str, int],
        bind: tuple[str, int] = ("127.0.0.1", 0),
    ) -> None:
        self.sc, self.clock, self.medium = sc, clock, medium
        self.mod = dialect.load()
        world = World.draw(sc, seed)
        hw, st = world.hardware, world.streams
        self.devices = GroundDevices(sc, hw.dev_pos_enu_m, hw.dev_rate, st.tasks, st.channel)
        self.heard = Heard(world.pos_enu_m.copy(), np.zeros((sc.n_uav, 3)))
        signer = FrameSigner(self.mod, GROUND_NODE, links[GROUND_NODE], clock.unix)
        self.endpoint = UdpEndpoint(signer, FrameGate(self.mod, links, clock.unix), bind)
        self.endpoint.accept_from = medium
        self.sent: Counter[int] = Counter()
        self.tasks = 0
        self.beacons = 0
        self._queue: list[tuple[float, int, TaskUpload]] = []
        self.until_s = np.inf
        self.unsent: list[TaskUpload] = []
        """Uploads that would have completed after `run`'s end."""
        self._seq = 0

    def port_of(self, node: int) -> tuple[str, int]:
        return (self.medium[0], self.medium[1] + 1 + node)

    def run(self, slots: int, until_s: float, stop=lambda: False) -> None:
        """Slots 0..slots-1's tasks, each sent when its upload completes (until `until_s`)."""
        dt = self.sc.sim.slot_s
        k, last_hello = 0, -np.inf
        self.until_s = until_s
        while (k < slots or self._queue) and not stop():
            if self.clock.now() >= until_s:
                self.unsent = [t for _, _, t in self._queue]
                break
            if time.monotonic() - last_hello >= HELLO_S:
                hello(self.mod, self.endpoint, self.medium)
                last_hello = time.monotonic()
            now = self.clock.now()
            if k < slots and now >= k * dt:
                for up in self.devices.slot(k, self.heard.at(now)):
                    self._seq += 1
                    task = TaskUpload(up.task, up.device)
                    heapq.heappush(self._queue, (up.arrive_s, self._seq, task))
                k += 1
                continue
            while self._queue and self._queue[0][0] <= now:
                _, _, t = heapq.heappop(self._queue)
                self.endpoint.send(encode(self.mod, t), self.port_of(t.task.requester))
                self.sent[t.task.requester] += 1
                self.tasks += 1
            nxt = min([k * dt] if k < slots else [], default=now + 0.05)
            if self._queue:
                nxt = min(nxt, self._queue[0][0])
            for m, _ in self.endpoint.receive(min(max(self.clock.wall_s(nxt - now), 0.0), 0.05)):
                b = decode(m)
                if isinstance(b, Beacon) and b.node == m.get_srcSystem() - 1:
                    self.beacons += int(self.heard.update(b))

    def stats(self) -> dict:
        return {
            "tasks": self.tasks,
            "tasks_per_node": {str(k): v for k, v in sorted(self.sent.items())},
            "unsent": len(self.unsent),
            "unsent_tasks": [
                [t.task.requester, t.task.task, t.task.slot_start_s, t.task.cycles]
                for t in self.unsent
            ],
            "unsent_past_deadline": sum(t.task.deadline_s < self.until_s for t in self.unsent),
            "beacons": self.beacons,
            "refused": {k: v for k, v in self.endpoint.gate.dropped.items() if v},
            "cpu_s": round(time.process_time(), 2),
        }

    def close(self) -> None:
        self.endpoint.close()


__all__ = ["GroundGateway"]
