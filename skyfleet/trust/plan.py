"""Who runs consensus with whom in one block interval: the connectivity components of the
nodes present, and the shards of every component large enough to run SS-PBFT (3f+1 nodes);
the nodes of smaller components wait."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from skyfleet.config import TrustConfig
from skyfleet.trust.sharding import Sharding, components, greedy_shards

ShardFn = Callable[[np.ndarray, np.ndarray, list[int], np.ndarray | None], Sharding]
"""(los, speed, nodes, reputation or None for the layer's) -> the nodes' shards."""


@dataclass(frozen=True)
class ShardPlan:
    """How one block interval is sharded."""

    sharding: Sharding
    shard_comp: tuple[int, ...]
    """Per shard: index of its connectivity component."""
    comp_of: dict[int, int]
    waiting: tuple[int, ...]


def present(ids: Iterable[int], los: np.ndarray) -> list[int]:
    """The admitted nodes that have a position this interval, by id."""
    return sorted(i for i in ids if i < los.shape[0])


def connectivity(
    pos: np.ndarray, los: np.ndarray, ids: Iterable[int], range_m: float | None
) -> tuple[tuple[int, ...], ...]:
    """The connectivity components of the nodes present (one of all without `range_m`)."""
    alive = present(ids, los)
    if range_m is None:
        return (tuple(alive),)
    return components(pos, alive, range_m)


def shard_nodes(
    los: np.ndarray,
    speed: np.ndarray,
    ids: Iterable[int],
    rep: np.ndarray,
    cfg: TrustConfig,
    *,
    flat: bool,
    max_size: int | None,
) -> Sharding:
    """Shards of the nodes present by LoS probability, reputation and mobility; `flat`: one
    shard of all (plain PBFT), primary order by reputation, then speed, then id."""
    alive = np.array(present(ids, los))
    if flat:
        order = sorted(alive.tolist(), key=lambda j: (-rep[j], speed[j], j))
        return Sharding((tuple(order),), ())
    return greedy_shards(
        los, rep, speed, f=cfg.shard_f, p_th=cfg.p_th_shard, max_size=max_size, nodes=alive
    )


def plan_shards(
    comps: Sequence[tuple[int, ...]],
    los: np.ndarray,
    speed: np.ndarray,
    shard: ShardFn,
    *,
    scores: Sequence[np.ndarray] | None,
    min_size: int | None,
) -> ShardPlan:
    """Shard every component (by its side chain's reputation, `scores`, when partitioned);
    with `min_size`, components smaller than it wait."""
    shard_list: list[tuple[int, ...]] = []
    shard_comp: list[int] = []
    relaxed: list[int] = []
    waiting: list[int] = []
    for ci, comp in enumerate(comps):
        if min_size is not None and len(comp) < min_size:
            waiting += comp
            continue
        sh = shard(los, speed, list(comp), scores[ci] if scores is not None else None)
        shard_list += sh.shards
        shard_comp += [ci] * len(sh.shards)
        relaxed += sh.relaxed
    sharding = Sharding(tuple(shard_list), tuple(sorted(relaxed)))
    comp_of = {j: ci for ci, comp in enumerate(comps) for j in comp}
    return ShardPlan(sharding, tuple(shard_comp), comp_of, tuple(sorted(waiting)))
