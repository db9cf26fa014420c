"""One agent in a process of its own (`skyfleet swarm --processes`), as on a companion computer.

The process holds everything of its node — the `Agent` (beacons, neighbour table, offload
protocol), its ledger file, its SS-PBFT replica and its own signed UDP endpoint on the medium,
with its own link key and Ed25519 key — and nothing of any other node. The driver keeps what is
outside the aircraft (the vehicles and the lockstep clock, the medium, the ground devices, the
scheme, the tally) and tells each process, over a pipe, what happened to it and when: a slot
began, decide now, a timer fired, k frames are waiting on your socket. The process does it,
sends its frames to the medium itself, and answers with what the driver measures (timers,
outcomes, energy) and a summary of its state. Every process of a phase works at once; the
driver reads their answers in node order and the medium takes each batch of frames in (sender,
signature timestamp) order, so a run gives the same numbers with processes as without.

`RemoteAgent` is the driver's side: it looks like an `Agent` to the driver (the attributes the
driver reads are the last reported state).
"""

from __future__ import annotations

import multiprocessing as mp
import queue
import select
import threading
import traceback
from collections import Counter
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

import numpy as np

from skyfleet.comms import dialect
from skyfleet.comms.endpoint import MAX_DATAGRAM, UdpEndpoint
from skyfleet.comms.signing import FrameGate, FrameSigner
from skyfleet.config import Scenario
from skyfleet.lacnet.world import World
from skyfleet.swarm.agent import Agent, make_agent
from skyfleet.swarm.offload import Send
from skyfleet.swarm.service import equip
from skyfleet.swarm.wire import Inbox, frames
from skyfleet.trust.genesis import Genesis
from skyfleet.trust.identity import Identity

REPLY_TIMEOUT_S = 120.0
"""An agent process that does not answer within this long is taken for dead."""


@dataclass(frozen=True)
class HostSpec:
    """What one agent's process is given (picklable)."""

    scenario: Scenario
    seed: int
    node: int
    link_keys: dict[int, bytes]
    t_unix0: float
    key: bytes | None = None
    """Its own Ed25519 private key (with the real chain engine)."""
    chain_id: bytes = b""
    genesis: bytes | None = None
    ledger_path: str | None = None
    chain: bool = False
    """Reputations observed: the driver's chain service sends them with each `observe` (with
    the real engine the node's own ledger has them)."""


class _Host:
    """The process side (see the module docstring)."""

    def __init__(self, spec: HostSpec) -> None:
        self.spec = spec
        sc = spec.scenario
        self.now = 0.0
        world = World.draw(sc, spec.seed)
        self.mod = dialect.load()
        self.agent: Agent = make_agent(world, sc, spec.seed, spec.node, None)
        if spec.genesis is not None and spec.key is not None and spec.ledger_path is not None:
            ident = Identity.from_private_bytes(spec.node, spec.key, spec.chain_id)
            genesis = Genesis.decode(spec.genesis)
            equip(self.agent, sc, world, ident, genesis, spec.ledger_path)
        elif spec.chain:  # the driver's chain service: its reputations come with `observe`
            self._rep = np.full(sc.n_uav, sc.trust.r_init)
            self.agent.reputation = lambda: self._rep
        unix = lambda: spec.t_unix0 + self.now  # noqa: E731 - the signer's clock is sim time
        keys = spec.link_keys
        self.endpoint = UdpEndpoint(
            FrameSigner(self.mod, spec.node, keys[spec.node], unix), FrameGate(self.mod, keys, unix)
        )
        self.endpoint.accept_from = ("", 0)  # nothing until the driver names the router
        self.inbox = Inbox(spec.node)
        self._frames: queue.SimpleQueue[bytes] = queue.SimpleQueue()
        """The medium's datagrams, in arrival order, as the reader thread drained them."""
        self._closing = threading.Event()
        self._reader = threading.Thread(target=self._drain, name="endpoint-reader", daemon=True)
        self._reader.start()
        self.ports: dict[int, tuple[str, int]] = {}
        self.sent = 0

    def serve(self, conn) -> None:
        conn.send(("address", self.endpoint.address))
        while True:
            cmd, args = conn.recv()
            if cmd == "close":
                self.close()
                conn.send(("closed", None))
                return
            try:
                out = getattr(self, f"do_{cmd}")(*args)
                conn.send(("ok", (out, self.state())))
            except Exception:  # noqa: BLE001 - the driver reports it and stops the run
                conn.send(("error", traceback.format_exc()))

    # ------------------------------------------------------------- commands

    def _run(self, outs: list) -> list:
        """Send what is due now; hand back everything else (timers, later sends, reports)."""
        back = []
        for o in outs:
            if isinstance(o, Send) and o.at_s <= self.now:
                for m in frames(self.mod, o.msg):
                    self.endpoint.send(m, self.ports[o.to])
                    self.sent += 1
            else:
                back.append(o)
        return back

    def _drain(self) -> None:
        """The endpoint's socket, read as datagrams arrive (not only when the driver says
        frames are waiting): a datagram from anyone but the router is dropped at once, so a
        flood neither fills the kernel's buffer nor takes a genuine frame's place."""
        sock = self.endpoint.sock
        while not self._closing.is_set():
            try:
                ready, _, _ = select.select([sock], [], [], 0.2)
            except (OSError, ValueError):  # the socket was closed
                return
            while ready:
                try:
                    data, addr = sock.recvfrom(MAX_DATAGRAM)
                except BlockingIOError:
                    break
                except OSError:
                    return
                if self.endpoint.from_medium(addr):
                    self._frames.put(data)

    def do_ports(self, ports, router) -> None:
        self.ports = ports
        self.endpoint.accept_from = tuple(router)

    def do_start_slot(self, k, now, pos, vel) -> list:
        self.now = now
        return self._run(self.agent.start_slot(k, now, pos, vel))

    def do_beacon(self, now, pos, vel) -> list:
        self.now = now
        return self._run(self.agent.beacon(now, pos, vel))

    def do_observe(self, now, pos, vel, rep=None):
        self.now = now
        if rep is not None:
            self._rep = rep
        return self.agent.observe(now, pos, vel)

    def do_act(self, target, control, now) -> list:
        self.now = now
        return self._run(self.agent.act(target, control, now))

    def do_timer(self, key, now) -> list:
        self.now = now
        return self._run(self.agent.on_timer(key, now))

    def do_send(self, send, now) -> list:
        self.now = now
        return self._run([Send(send.to, send.msg, now)])

    def do_round(self, r, now, pos, speed) -> list:
        self.now = now
        cn = self.agent.consensus
        return [] if cn is None else self._run(cn.start_round(r, now, pos, speed))

    def do_sign(self, tx) -> list:
        cn = self.agent.consensus
        if cn is not None:
            cn.sign(tx)
        return []

    def do_deliver(self, now, count) -> list:
        """The medium sent `count` frames to this node's socket: take each through the gate
        (the reader thread has already set aside everything that did not come from it)."""
        self.now = now
        out: list = []
        for got in range(count):
            try:
                data = self._frames.get(timeout=5.0)
            except queue.Empty:
                raise RuntimeError(
                    f"node {self.spec.node}: {count - got} frames never arrived"
                ) from None
            for m in self.endpoint.gate.feed(data):
                msg = self.inbox.take(m, now)
                if msg is not None:
                    out += self._run(self.agent.on_message(msg, now))
        return out

    def state(self) -> dict:
        a = self.agent
        st: dict[str, Any] = {
            "busy_until_s": a.offload.busy_until_s,
            "pending": len(a.offload.pending),
            "velocity": a.velocity.copy(),
            "p_tx_w": a.p_tx_w,
            "invalid_actions": a.invalid_actions,
            "fake_jobs": a.fake_jobs,
            "dropped": self.endpoint.gate.dropped | self.endpoint.dropped | self.inbox.refused,
            "sent": self.sent,
        }
        if a.replica is not None and a.consensus is not None:
            r, c = a.replica, a.consensus
            st.update(
                height=r.height,
                head_hash=r.head_hash,
                score=np.array(r.score, copy=True),
                sync=dict(r.stats + r.refused),
                first=dict(c.first),
                t_bc_s=c.t_bc_s,
                cstats=c.stats,
                shards=c.plans[max(c.plans)].shards if c.plans else (),
                audit_lies=int(r.replay.contract.totals.lies),
            )
        return st

    def close(self) -> None:
        self._closing.set()
        self._reader.join(2.0)
        if self.agent.replica is not None:
            self.agent.replica.close()
        self.endpoint.close()


def _main(conn, spec: HostSpec) -> None:
    host = _Host(spec)
    try:
        host.serve(conn)
    finally:
        host.close()


@dataclass
class RemoteAgent:
    """The driver's handle on one agent's process; reads like an `Agent` (see the module
    docstring). `call` is synchronous; `begin` / `result` let the driver start every
    process's work of a phase before it waits for any of them."""

    spec: HostSpec
    local: Agent
    """A copy of the agent kept in the driver only for what a scheme's `reset` reads
    (layout, scales, control bounds); it takes no part in the run."""
    proc: Any = None
    conn: Any = None
    address: tuple[str, int] | None = None
    st: dict = field(default_factory=dict)
    _waiting: bool = False

    def start(self, ctx) -> None:
        parent, child = ctx.Pipe()
        self.proc = ctx.Process(target=_main, args=(child, self.spec), daemon=True)
        self.proc.start()
        child.close()
        self.conn = parent
        kind, self.address = self._recv()
        if kind != "address":
            raise RuntimeError(f"agent {self.node}: unexpected first answer {kind!r}")

    def _recv(self):
        if not self.conn.poll(REPLY_TIMEOUT_S):
            raise RuntimeError(f"agent process {self.node} did not answer")
        kind, payload = self.conn.recv()
        if kind == "error":
            raise RuntimeError(f"agent process {self.node} failed:\n{payload}")
        return kind, payload

    def begin(self, cmd: str, *args) -> None:
        self.conn.send((cmd, args))
        self._waiting = True

    def result(self) -> Any:
        self._waiting = False
        _, (out, st) = self._recv()
        self.st = st
        return out

    def call(self, cmd: str, *args) -> Any:
        self.begin(cmd, *args)
        return self.result()

    def close(self) -> None:
        if self.conn is None:
            return
        try:
            if self._waiting:
                self.result()
            self.conn.send(("close", ()))
            self.conn.poll(10.0) and self.conn.recv()
        except (OSError, EOFError, RuntimeError):
            pass
        self.proc.join(10.0)
        if self.proc.is_alive():
            self.proc.kill()
        self.conn = None

    # ------------------------------------------------------------- what the driver reads

    @property
    def node(self) -> int:
        return self.spec.node

    @property
    def layout(self):
        return self.local.layout

    @property
    def scales(self):
        return self.local.scales

    @property
    def ctrl_low(self):
        return self.local.ctrl_low

    @property
    def ctrl_high(self):
        return self.local.ctrl_high

    @property
    def velocity(self) -> np.ndarray:
        return self.st.get("velocity", np.zeros(2))

    @property
    def p_tx_w(self) -> float:
        return self.st.get("p_tx_w", self.spec.scenario.comms.p_tx_max_w)

    @property
    def invalid_actions(self) -> int:
        return self.st.get("invalid_actions", 0)

    @property
    def fake_jobs(self) -> int:
        return self.st.get("fake_jobs", 0)

    @property
    def offload(self):
        return SimpleNamespace(
            busy_until_s=self.st.get("busy_until_s", 0.0),
            pending=range(self.st.get("pending", 0)),
        )

    @property
    def dropped(self) -> Counter:
        return Counter(self.st.get("dropped", {}))

    @property
    def replica(self):
        if "height" not in self.st:
            return None
        st = self.st
        return SimpleNamespace(
            height=st["height"],
            head_hash=st["head_hash"],
            score=st["score"],
            forge=self._byz,
            stats=Counter(st["sync"]),
            refused=Counter(),
            replay=SimpleNamespace(
                contract=SimpleNamespace(totals=SimpleNamespace(lies=st["audit_lies"]))
            ),
            close=lambda: None,
        )

    @property
    def consensus(self):
        """The node's consensus replica as the driver reads it: this handle (None without the
        real engine)."""
        return self if "height" in self.st else None

    _byz: bool = False

    # what the driver and `AgentChain` read of a node's consensus replica
    @property
    def first(self) -> dict:
        return self.st["first"]

    @property
    def byzantine(self) -> bool:
        return self._byz

    @property
    def stats(self):
        return self.st["cstats"]

    @property
    def t_bc_s(self) -> float | None:
        return self.st.get("t_bc_s")

    @property
    def plans(self) -> dict:
        shards = self.st.get("shards", ())
        return {0: SimpleNamespace(shards=shards)} if shards else {}

    def sign(self, tx) -> None:
        self.call("sign", tx)


def spawn(specs: list[HostSpec], locals_: list[Agent], byzantine: np.ndarray) -> list[RemoteAgent]:
    """Start one process per agent (the "spawn" method: nothing of the driver is inherited)."""
    ctx = mp.get_context("spawn")
    hosts = [RemoteAgent(s, a) for s, a in zip(specs, locals_, strict=True)]
    for h in hosts:
        h._byz = bool(byzantine[h.node])
    try:
        for h in hosts:
            h.start(ctx)
    except BaseException:
        for h in hosts:
            h.close()
        raise
    return hosts


__all__ = ["HostSpec", "RemoteAgent", "spawn"]
