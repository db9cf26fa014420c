"""What a swarm run reports and records beside the fast path's metrics (`swarm.tally.Tally`):
each node's role and reputation, the frames dropped, the vehicles' flight and faults, the
ledgers; and the view of the lockstep swarm a `record.Recorder` reads as it reads an env.
The lockstep driver's summary is built here; the node swarm's (`swarm.composed.merge`) shares
`node_table` and `add_counts`."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from skyfleet.lacnet.adversaries import ROLE_NAMES
from skyfleet.lacnet.slot import SlotView
from skyfleet.trust.ledger import Head

if TYPE_CHECKING:
    from skyfleet.swarm.driver import Swarm


def node_table(adv: Any, score: Iterable[float]) -> list[dict]:
    """Every node's id, role and the reputation the run ended with."""
    return [
        {
            "id": i,
            "malicious": bool(adv.malicious[i]),
            "role": ROLE_NAMES[int(adv.role[i])],
            "reputation": round(float(rep), 6),
        }
        for i, rep in enumerate(score)
    ]


def add_counts(into: dict[str, int], counts: Mapping[str, int], prefix: str = "") -> None:
    """Add `counts` (reason → count) into `into`, each key with `prefix`."""
    for k, v in counts.items():
        into[prefix + k] = into.get(prefix + k, 0) + v


def summary(s: Swarm) -> dict:
    """The lockstep run's JSON: the fast path's keys and the swarm's own."""
    m = s.tally.metrics(s.slots)
    m.invalid_actions = int(sum(a.invalid_actions for a in s.agents))
    m.fake_jobs = int(sum(a.fake_jobs for a in s.agents))
    out = m.summary(s.dt)
    out["nodes"] = node_table(s.world.adversaries, s.chain.score[: s.n])
    out["chain"] = s.chain.enabled
    out.update(s.chain.stats())
    out["dropped_frames"] = dropped_frames(s)
    out["min_separation_m"] = float(s.fleet.min_separation_m())
    out["vehicle_faults"] = vehicle_faults(s.fleet.watch.faults, s.t0_sim)
    hz = s.fleet.setpoint_hz()
    out["setpoint_hz_min"] = float(np.nanmin(hz)) if np.isfinite(hz).any() else 0.0
    out.update(ledgers(s))
    out["wall_s"] = s.wall_s
    if s.run_spec.connect:
        out["vehicles_landed"] = getattr(s, "left_landed", False)
    return out


def dropped_frames(s: Swarm) -> dict[str, int]:
    """Frames dropped so far: by the agents' endpoints (a foreign source), gates and inboxes
    (a message not from its signer, or not for this node) per reason, and by the medium."""
    dropped: dict[str, int] = {}
    for e, box in zip(s.endpoints, s.inboxes, strict=True):
        add_counts(dropped, e.gate.dropped | e.dropped | box.refused)
    add_counts(dropped, s.router.dropped, "medium_")
    return dropped


def vehicle_faults(faults: Iterable[Mapping[str, Any]], t0_s: float) -> list[dict]:
    """Take-overs the fleet noticed (`flight.mavlink_fleet.ModeWatch`), on the swarm's clock
    (the vehicles' clock runs `t0_s` ahead of it: the take-off)."""
    out = []
    for f in faults:
        g = dict(f)
        for key in ("at_s", "back_at_s", "landed_at_s"):
            if key in g:
                g[key] = round(float(g[key]) - t0_s, 3)
        out.append(g)
    return out


def ledgers(s: Swarm) -> dict:
    """Each node's ledger head (node id → {"height", "hash"}) and what its sync did."""
    reps = [(a, a.replica) for a in s.agents if a.replica is not None]
    honest = {r.head_hash for _, r in reps if not r.forge}  # Byzantine nodes aside
    sync: dict[str, int] = {}
    for _, r in reps:
        add_counts(sync, r.stats + r.refused)
    height = s.loop.chain_height()
    return {
        # the last block's height, as `run --json` and `ledger verify --head` give it
        "ledger_heads": {str(a.node): Head(r.height - 1, r.head_hash).as_dict() for a, r in reps},
        "ledger_height": max(height, 0),
        "ledgers_agree": len(honest) <= 1
        and all(r.height == height for _, r in reps if not r.forge),
        "ledger_sync": sync,
    }


class SwarmRecording:
    """The lockstep swarm as a `record.Recorder` reads an env (`scenario`, `dev_pos`, `adv`,
    `fleet`, `neighbor_ids`, `last`), and what it logs at each slot's end."""

    def __init__(self, swarm: Swarm, recorder: Any) -> None:
        self.s, self.recorder = swarm, recorder
        self.scenario = swarm.sc
        self.dev_pos = swarm.world.hardware.dev_pos_enu_m
        self.adv = swarm.world.adversaries
        self.fleet = swarm.fleet
        self.last: SlotView | None = None
        recorder.start(self)

    @property
    def neighbor_ids(self) -> np.ndarray:
        """(N, K) node behind each neighbour slot of the agents' last decisions (−1: none)."""
        views = [getattr(a, "view", None) for a in self.s.agents]
        nbrs = [() if v is None else v.neighbours for v in views]
        out = np.full((self.s.n, max(map(len, nbrs), default=0)), -1, dtype=np.int64)
        for i, nb in enumerate(nbrs):
            out[i, : len(nb)] = nb
        return out

    def slot(self, k: int, tick: Any, done: list) -> None:
        """Slot k ended (`done`: the outcomes since the last one; `tick`: the chain's)."""
        s = self.s
        off = [o for o in done if o.target != o.task.requester]
        self.last = SlotView(
            time_s=(k + 1) * s.dt,
            pos_enu_m=s.fleet.pos_enu_m.copy(),
            backlog_s=np.array([max(a.offload.busy_until_s - s.now, 0.0) for a in s.agents]),
            reputation=np.array(s.chain.score[: s.n], copy=True),
            offload_from=np.array([o.task.requester for o in off], dtype=np.int64),
            offload_to=np.array([o.target for o in off], dtype=np.int64),
            offload_ok=np.array([o.ok for o in off], dtype=bool),
            chain=tick,
            so_far=s.tally.so_far(),
        )
        rec = self.recorder
        rec.log_slot(self)
        rec.log_counts(s.now, "dropped_frames", dropped_frames(s))
        rec.log_counts(s.now, "medium", s.router.medium.stats.lost)
        heights = {f"uav_{a.node}": a.replica.height for a in s.agents if a.replica is not None}
        if heights:
            rec.log_counts(s.now, "ledger_height", heights)

    def close(self) -> None:
        self.recorder.close()


__all__ = [
    "SwarmRecording",
    "add_counts",
    "dropped_frames",
    "ledgers",
    "node_table",
    "summary",
    "vehicle_faults",
]
