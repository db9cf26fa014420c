"""The SIL swarm's radio side: link keys, one signed UDP endpoint per agent, the ground
gateway's signer and the router over the medium.

Keys come from the run's one consortium CA (`trust.keys.make_consortium`: fresh keys by default,
a key store, or — where a scenario asks for them — seed-derived test keys): the epoch's link
master (`ConsortiumCA.link_master`) and one link key per node and for the ground gateway
(`comms.signing.link_keys`). The chain's consortium is the same object, so the link keys are
exactly as secret as the node identities.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from skyfleet.comms.endpoint import UdpEndpoint
from skyfleet.comms.medium import Medium
from skyfleet.comms.router import Router
from skyfleet.comms.signing import FrameGate, FrameSigner, link_keys
from skyfleet.swarm.ground import GROUND_NODE
from skyfleet.trust.identity import Consortium


@dataclass
class Links:
    keys: dict[int, bytes]
    endpoints: list[UdpEndpoint]
    ground_signer: FrameSigner
    router: Router
    ports: dict[int, tuple[str, int]]

    def close(self) -> None:
        for e in self.endpoints:
            e.close()
        self.router.close()


def link_table(cons: Consortium) -> dict[int, bytes]:
    """The epoch's link key of every node of `cons` and of the ground gateway."""
    master = cons.ca.link_master(cons.chain_id, cons.record.epoch)
    return link_keys(master, [*(nid for nid, _ in cons.record.members), GROUND_NODE])


def build_links(
    mod: Any,
    sc,
    seed: int,
    table: dict[int, bytes],
    unix_now: Callable[[], float],
    sim_now: Callable[[], float],
    positions: Callable[[], np.ndarray],
    refresh_s: float,
) -> Links:
    """The router and one signed endpoint per agent."""
    endpoints = [
        UdpEndpoint(FrameSigner(mod, i, table[i], unix_now), FrameGate(mod, table, unix_now))
        for i in range(sc.n_uav)
    ]
    addresses = [e.address for e in endpoints]
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x3ED1]))
    router = Router(
        Medium(sc.comms, sc.trust.r_min_bps, rng),
        dict(enumerate(addresses)),
        sim_now,
        positions=positions,
        refresh_s=refresh_s,
    )
    for e in endpoints:
        e.accept_from = router.source  # only the medium talks to an agent
    ground = FrameSigner(mod, GROUND_NODE, table[GROUND_NODE], unix_now)
    return Links(table, endpoints, ground, router, router.ports())


__all__ = ["Links", "build_links", "link_table"]
