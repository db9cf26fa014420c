"""Partition mode of the chain (paper Sec. III-E, checkpoint-based fast synchronization): the
side chains of the connectivity components, how they split, merge and fast-sync when the
components change, and the heal that writes the merged chain to the ledger once the swarm is
one component again. The ledger keeps the common prefix; each side chain is a
`sync.ChainView` based at the ledger's latest checkpoint (`stable`)."""

from __future__ import annotations

import copy
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np

from skyfleet.config import TrustConfig
from skyfleet.trust.blocks import GENESIS_PREV
from skyfleet.trust.certify import Certifier, quorum_signers
from skyfleet.trust.contract import ReputationContract
from skyfleet.trust.identity import Membership
from skyfleet.trust.ledger import Ledger
from skyfleet.trust.sync import ChainView, merge_partitions

Stable = tuple[int, bytes, ReputationContract]
"""(height, block hash, contract snapshot) of the ledger's latest checkpoint."""
Side = tuple[tuple[int, ...], ChainView]
"""A component's nodes and its side chain."""


@dataclass
class Regrouped:
    """What mapping one round's components onto side chains did."""

    merged: bool = False
    synced: dict[int, int] = field(default_factory=dict)
    """Per reconnected node: blocks fetched by fast sync."""
    healed: int = 0
    """Merged blocks written to the ledger (the swarm is one component again)."""
    splits: int = 0
    """Side chains whose nodes fell into several components."""
    merges: int = 0
    contract: ReputationContract | None = None
    """After a heal: the merged chain's contract, which becomes the layer's."""


@dataclass
class SideChains:
    """The side chains of a partitioned swarm (none while it is whole)."""

    ledger: Ledger
    certifier: Certifier
    membership: Membership
    cfg: TrustConfig
    n: int
    weighted: bool
    honest: Callable[[int], bool]
    """Who may sign the healed blocks' certificates."""
    stable: Stable
    fork: ChainView | None = None
    """The common prefix as a view (base of every side chain) while partitioned."""
    sides: list[Side] | None = None

    @classmethod
    def create(
        cls,
        ledger: Ledger,
        certifier: Certifier,
        membership: Membership,
        cfg: TrustConfig,
        n: int,
        weighted: bool,
        honest: Callable[[int], bool],
        contract: ReputationContract,
    ) -> SideChains:
        """No partition yet: the stable checkpoint is the root (genesis) contract."""
        root: Stable = (-1, GENESIS_PREV, copy.deepcopy(contract))
        return cls(ledger, certifier, membership, cfg, n, weighted, honest, root)

    @property
    def active(self) -> bool:
        return self.sides is not None

    def reputation(self) -> np.ndarray | None:
        """The largest component's on-chain reputation (ties: lowest id); None if whole."""
        if not self.sides:
            return None
        _, view = max(self.sides, key=lambda cv: (len(cv[0]), -min(cv[0])))
        return view.contract.score

    def scores(self) -> list[np.ndarray] | None:
        """Per component (in this round's order): its side chain's reputation."""
        return None if self.sides is None else [view.contract.score for _, view in self.sides]

    def view(self, comp: int) -> ChainView:
        if self.sides is None:
            raise RuntimeError("no side chains: the swarm is not partitioned")
        return self.sides[comp][1]

    def contracts(self) -> list[ReputationContract]:
        """Every contract state held here: the stable snapshot, the fork's and the sides'."""
        held = [self.stable[2]]
        for view in ([self.fork] if self.fork else []) + [v for _, v in self.sides or []]:
            held += view.contracts()
        return held

    def mark_stable(self, height: int, block_hash: bytes, contract: ReputationContract) -> None:
        """A checkpoint reached the ledger: later side chains are based there."""
        self.stable = (height, block_hash, copy.deepcopy(contract))

    def _fork_view(self) -> ChainView:
        """The common prefix as a view: based at the ledger's latest checkpoint, holding the
        ledger blocks above it."""
        view = ChainView(
            self.membership, self.cfg, self.n, base=self.stable, weighted=self.weighted
        )
        for b in self.ledger.blocks_from(self.stable[0] + 1):
            view.append(b)
        return view

    def regroup(self, comps: tuple[tuple[int, ...], ...], ids: Iterable[int]) -> Regrouped:
        """Map this round's components onto side chains: split a side whose nodes fell into
        several components (each gets a copy), merge the sides that meet in one component,
        and heal (write the merged chain to the ledger) when one component remains. `ids`:
        every admitted node (the side of a whole swarm)."""
        if self.sides is None and len(comps) <= 1:
            return Regrouped()
        if self.sides is None:
            self.fork = self._fork_view()
            self.sides = [(tuple(sorted(ids)), self.fork.copy())]
        old = self.sides
        side_of = {j: i for i, (mem, _) in enumerate(old) for j in mem}
        users = Counter(o for comp in comps for o in {side_of.get(j, -1) for j in comp})
        out = Regrouped(splits=sum(1 for o, u in users.items() if o >= 0 and u > 1))
        new: list[Side] = []
        for comp in comps:
            olds = sorted({side_of.get(j, -1) for j in comp})
            if len(olds) == 1:
                view = self._kept(olds[0], users[olds[0]])
            else:
                view = self._merged(comp, olds, side_of, out)
            new.append((comp, view))
        self.sides = new
        if len(comps) == 1:
            out.healed, out.contract = self._heal(*new[0])
            self.sides = self.fork = None
        return out

    def _old_view(self, o: int) -> ChainView:
        """Side chain `o` of the last round; -1: the fork (nodes that had no side)."""
        assert self.fork is not None and self.sides is not None
        return self.fork if o < 0 else self.sides[o][1]

    def _kept(self, o: int, users: int) -> ChainView:
        """A component that sits on one old side: that side's chain (a copy when the side
        split, or when it is the fork)."""
        view = self._old_view(o)
        return view if o >= 0 and users == 1 else view.copy()

    def _merged(
        self, comp: tuple[int, ...], olds: list[int], side_of: dict[int, int], out: Regrouped
    ) -> ChainView:
        """The sides `olds` meet in `comp`: merge their chains; each of their nodes fast-syncs
        to the merged chain from its latest stable checkpoint."""
        assert self.fork is not None
        parts = [
            (self._old_view(o).blocks, [j for j in comp if side_of.get(j, -1) == o]) for o in olds
        ]
        view, _ = merge_partitions(self.fork, parts)
        out.merged = True
        out.merges += 1
        for o in olds:
            _, fetched = self._old_view(o).sync_plan(view)
            for j in comp:
                if side_of.get(j, -1) == o:
                    out.synced[j] = fetched
        return view

    def _heal(self, comp: tuple[int, ...], view: ChainView) -> tuple[int, ReputationContract]:
        """Write the merged chain above the ledger head to the ledger; the checkpoints in it
        are signed by a quorum of the (honest) reconnected nodes, which all re-executed it.
        Returns the blocks written and the merged chain's contract: the checkpoint snapshot
        re-executed on the merged block order."""
        head = self.ledger.head_height
        if view.hash_at(head) != self.ledger.head_hash:
            raise RuntimeError("merged chain does not extend the ledger's common prefix")
        signers = quorum_signers(comp, self.honest)
        for h in range(head + 1, view.height):
            at = view.checkpoints.get(h)
            b, cp = self.certifier.certify(view.block_at(h), signers, at[1] if at else None)
            if at is not None:
                self.stable = (h, at[0], at[2])
            self.ledger.append(b, cp)
        return view.height - (head + 1), copy.deepcopy(view.contract)
