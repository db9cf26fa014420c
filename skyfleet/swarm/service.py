"""The chain as one service of the SIL swarm's driver (until every agent runs its own replica).

`ChainService` wraps the scenario's chain engine (`lacnet.chain.make_chain`: no chain, closed
form or the real SS-PBFT layer) and feeds it what the agents produce: a provider's `Commit`
when it accepts a task becomes its commitment, the requester's `Record` when it learns the
outcome becomes the record with that outcome, and `advance` runs the engine to each slot's end.
Each node's own ledger is filled from it (`entries_from`: the blocks it commits go to the
nodes that signed their QCs, and from them over the medium to the rest — `swarm.replica`);
the agents observe their own ledger's reputations.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from skyfleet.lacnet.chain import ChainTick, Offloads, Outcomes, make_chain
from skyfleet.swarm.offload import Commit, Record
from skyfleet.trust.entry import LedgerEntry
from skyfleet.trust.ledger import Ledger


class ChainService:
    def __init__(
        self,
        sc,
        seed: int,
        byzantine: np.ndarray,
        slot_of: Callable[[float], int],
        ledger_path: str | None = None,
        keys: str | None = None,
    ) -> None:
        self.chain = make_chain(sc, sc.n_uav, seed, byzantine, ledger_path, keys)
        self._slot_of = slot_of
        self._bandwidth_hz = sc.comms.bandwidth_hz
        self._ids: dict[tuple[int, int], int] = {}
        self._open: dict[int, tuple[Offloads, int]] = {}

    @property
    def enabled(self) -> bool:
        return self.chain.enabled

    @property
    def score(self) -> np.ndarray:
        return self.chain.score

    def stats(self) -> dict:
        return self.chain.stats()

    def _id(self, requester: int, task: int) -> int:
        """A chain-wide task id for a requester's task."""
        return self._ids.setdefault((requester, task), len(self._ids))

    def commit(self, c: Commit, p_tx_w: float) -> None:
        t = c.task
        gid = self._id(t.requester, t.task)
        offl = Offloads(
            task_id=np.array([gid]),
            requester=np.array([t.requester]),
            provider=np.array([c.provider]),
            cycles=np.array([t.cycles]),
            price=np.array([t.cycles / 1e9]),
            f_commit_hz=np.array([c.f_commit_hz]),
            p_tx_w=np.array([p_tx_w]),
        )
        slot = self._slot_of(t.slot_start_s)
        self._open[gid] = (offl, slot)
        self.chain.commit(slot, offl)

    def record(self, r: Record, now_s: float) -> None:
        gid = self._id(r.task.requester, r.task.task)
        if gid not in self._open:
            return  # no commitment was made: nothing the contract could check
        offl, slot = self._open.pop(gid)
        outcome = Outcomes(
            time_s=np.array([now_s]),
            ok=np.array([r.ok]),
            deadline_met=np.array([r.deadline_met]),
            hash_ok=np.array([r.hash_ok]),
            t_compute_s=np.array([r.t_compute_s]),
        )
        self.chain.submit(slot, offl, outcome)

    def task_overhead(self, p_tx_w: float, rate_bps: float) -> tuple[float, float]:
        """(T_BC, E_BC) the engine charges one offloaded task, as in the fast path; the rate
        is Shannon's at the link's mean gain, so the mean SNR is 2^(rate/B) − 1."""
        snr = 2.0 ** (rate_bps / self._bandwidth_hz) - 1.0
        t, e = self.chain.task_overhead(np.array([snr]), np.array([p_tx_w]), np.array([rate_bps]))
        return float(t[0]), float(e[0])

    def advance(self, t_end_s: float, pos_enu_m: np.ndarray, speed_mps: np.ndarray) -> ChainTick:
        return self.chain.advance(t_end_s, pos_enu_m, speed_mps)

    @property
    def ledger(self) -> Ledger | None:
        """The engine's ledger (the real SS-PBFT engine only; the others cut no blocks)."""
        layer = getattr(self.chain, "layer", None)
        return None if layer is None else layer.ledger

    def entries_from(self, height: int) -> list[LedgerEntry]:
        """The ledger's entries from `height` to its head (what the nodes have not been
        handed yet)."""
        led = self.ledger
        if led is None:
            return []
        return [led.entry(h) for h in range(height, led.head_height + 1)]


__all__ = ["ChainService"]
