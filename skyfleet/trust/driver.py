"""Drives PBFT instances over a `SimNetwork`, with honest and Byzantine replica behaviours.

A node is one or more handlers (two for a Twins node: two replicas sharing one key, each
talking to a different part of the shard). Byzantine behaviours are wrappers that rewrite a
correct replica's outputs, so they stay within what a real faulty node can sign.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable

from skyfleet.trust.blocks import vote_bytes
from skyfleet.trust.identity import sha256
from skyfleet.trust.network import SimNetwork
from skyfleet.trust.pbft import Decided, PbftInstance, Send, Timer, Vote


class Handler:
    """An honest replica for one instance."""

    byzantine = False

    def __init__(self, inst: PbftInstance, allowed: Iterable[int] | None = None) -> None:
        self.pbft = inst
        self.node_id = inst.me.node_id
        self.allowed = None if allowed is None else frozenset(allowed)

    def start(self, now: float) -> list:
        return self.rewrite(self.pbft.start(now))

    def on_message(self, msg, now: float) -> list:
        if getattr(msg, "inst", None) != self.pbft.inst:
            return []
        return self.rewrite(self.pbft.on_message(msg, now))

    def on_timer(self, key, now: float) -> list:
        return self.rewrite(self.pbft.on_timer(now))

    def rewrite(self, outs: list) -> list:
        return outs

    @property
    def decided(self) -> Decided | None:
        return self.pbft.decided


class Silent(Handler):
    """Crashed-but-member / mute replica: never sends anything."""

    byzantine = True

    def rewrite(self, outs: list) -> list:
        return [o for o in outs if isinstance(o, Timer)]


class DoubleVoter(Handler):
    """Votes for every digest it sees in both phases and also for a forged digest."""

    byzantine = True

    def rewrite(self, outs: list) -> list:
        extra = []
        for o in outs:
            if isinstance(o, Send) and isinstance(o.msg, Vote):
                v = o.msg
                bogus = sha256(b"bogus" + v.digest)
                sig = self.pbft.me.sign(vote_bytes(v.phase, *v.inst, v.view, bogus))
                extra.append(Send(o.to, dataclasses.replace(v, digest=bogus, sig=sig)))
                if v.phase == b"P":  # commit early, without being prepared
                    csig = self.pbft.me.sign(vote_bytes(b"C", *v.inst, v.view, v.digest))
                    extra.append(Send(o.to, dataclasses.replace(v, phase=b"C", sig=csig)))
        return outs + extra


class Colluder(Handler):
    """Signs PREPARE and COMMIT for every proposal it sees (used with a Twins primary)."""

    byzantine = True

    def on_message(self, msg, now: float) -> list:
        outs = super().on_message(msg, now)
        p = self.pbft
        batch = getattr(msg, "batch", None)
        if batch is None or getattr(msg, "inst", None) != p.inst:
            return outs
        view = msg.view
        for phase in (b"P", b"C"):
            sig = p.me.sign(vote_bytes(phase, *p.inst, view, batch.digest))
            outs.append(
                Send(p._others(), Vote(phase, p.inst, view, batch.digest, p.me.node_id, sig))
            )
        return outs


class ShardRun:
    """All handlers of one round; `run(t_end)` until every honest handler decided."""

    def __init__(self, net: SimNetwork, handlers: dict[int, list[Handler]]) -> None:
        self.net = net
        self.handlers = handlers
        net.deliver = self._deliver
        net.fire = self._fire

    def _emit(self, h: Handler, idx: int, outs: list, now: float) -> None:
        net, allowed = self.net, h.allowed
        for o in outs:
            if type(o) is Timer:
                net.timer(h.node_id, o.at, idx)
                continue
            to = o.to if allowed is None else tuple(d for d in o.to if d in allowed)
            net.send_many(h.node_id, to, o.msg, now, o.msg.wire_bytes())

    def start(self, now: float) -> None:
        for hs in self.handlers.values():
            for i, h in enumerate(hs):
                self._emit(h, i, h.start(now), now)

    def _deliver(self, node: int, msg, now: float) -> list:
        for i, h in enumerate(self.handlers.get(node, ())):
            outs = h.on_message(msg, now)
            if outs:
                self._emit(h, i, outs, now)
        return []

    def _fire(self, node: int, idx: object, now: float) -> list:
        # SimNetwork hands back the timer key `_emit` registered: the handler's index
        if not isinstance(idx, int):
            raise TypeError(f"timer key for node {node} is {idx!r}, not a handler index")
        hs = self.handlers.get(node, ())
        if idx < len(hs):
            h = hs[idx]
            self._emit(h, idx, h.on_timer(idx, now), now)
        return []

    def honest(self) -> list[Handler]:
        return [h for hs in self.handlers.values() for h in hs if not h.byzantine]

    def all_honest_decided(self) -> bool:
        crashed = self.net.faults.crashed
        return all(h.decided is not None for h in self.honest() if h.node_id not in crashed)

    def run(self, t_end: float) -> None:
        # the stop test runs after every delivery: it keeps the honest handlers not yet
        # decided (a decision is never undone) and looks only at those
        undecided = [h for h in self.honest() if h.decided is None]

        def stop() -> bool:
            crashed = self.net.faults.crashed
            i = 0
            while i < len(undecided):
                h = undecided[i]
                if h.decided is not None:
                    undecided[i] = undecided[-1]
                    undecided.pop()
                elif h.node_id in crashed:
                    i += 1
                else:
                    return False
            return True

        self.net.run_until(t_end, stop=stop)
