"""Topology-aware dynamic sharding (paper Sec. III-E, optimization 1).

Per block interval: greedy clustering of node pairs whose A2A LoS probability is ≥ P_th —
pairs are taken in decreasing P_LoS and two clusters merge only if *every* cross pair clears
P_th (complete linkage, so each shard's links are all stable) and the result is ≤ `max_size`.
Clusters smaller than 3f+1 are then folded into the cluster they see best (highest mean
P_LoS), so no shard is ever formed below 3f+1; the LoS rule is relaxed only for those
stragglers (reported in `Sharding.relaxed`). Inside a shard the members are ordered
highest reputation first, then lowest speed, then id: members[0] is the primary of view 0
and later views rotate through the same order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Sharding:
    shards: tuple[tuple[int, ...], ...]
    """Members of each shard in primary order; shard index = position."""
    relaxed: tuple[int, ...]
    """Nodes placed in a shard without meeting P_th with all its members."""

    def shard_of(self) -> dict[int, int]:
        return {m: s for s, members in enumerate(self.shards) for m in members}


def greedy_shards(
    los_prob: np.ndarray,
    reputation: np.ndarray,
    speed_mps: np.ndarray,
    *,
    f: int,
    p_th: float,
    max_size: int | None = None,
    nodes: np.ndarray | None = None,
) -> Sharding:
    """Shard `nodes` (default: all) given the (n, n) LoS probability matrix."""
    n_all = los_prob.shape[0]
    nodes = np.arange(n_all) if nodes is None else np.asarray(nodes, dtype=np.int64)
    min_size = 3 * f + 1
    max_size = max_size or 2 * min_size - 1
    if max_size < min_size:
        raise ValueError(f"max_size {max_size} < 3f+1 = {min_size}")
    if nodes.size < min_size:
        raise ValueError(f"{nodes.size} nodes cannot form a shard of 3f+1 = {min_size}")
    sub = los_prob[np.ix_(nodes, nodes)]
    m = nodes.size
    cluster = list(range(m))
    members: dict[int, list[int]] = {i: [i] for i in range(m)}
    iu, ju = np.triu_indices(m, 1)
    p = sub[iu, ju]
    ok = p >= p_th
    order = np.lexsort((ju[ok], iu[ok], -p[ok]))
    rows = sub.tolist()  # the cross-pair test on floats: a few pairs, no array per candidate
    for a, b in zip(iu[ok][order].tolist(), ju[ok][order].tolist(), strict=True):
        ca, cb = cluster[a], cluster[b]
        if ca == cb or len(members[ca]) + len(members[cb]) > max_size:
            continue
        mb = members[cb]
        if any(rows[x][y] < p_th for x in members[ca] for y in mb):
            continue
        keep, gone = min(ca, cb), max(ca, cb)
        for x in members[gone]:
            cluster[x] = keep
        members[keep] += members.pop(gone)
    relaxed: list[int] = []
    while True:
        small = sorted((len(v), k) for k, v in members.items() if len(v) < min_size)
        if not small:
            break
        _, k = small[0]
        others = [c for c in members if c != k]
        if not others:
            break

        # fold into the best-seen cluster, preferring ones that stay within max_size
        def score(c: int, k: int = k) -> tuple:
            fits = len(members[c]) + len(members[k]) <= max_size
            return (fits, float(sub[np.ix_(members[k], members[c])].mean()), -c)

        target = max(others, key=score)
        relaxed += members[k]
        for x in members[k]:
            cluster[x] = target
        members[target] += members.pop(k)
    rep = np.asarray(reputation, float)
    spd = np.asarray(speed_mps, float)
    shards = []
    for v in members.values():
        ids = [int(nodes[i]) for i in v]
        ids.sort(key=lambda j: (-rep[j], spd[j], j))
        shards.append(tuple(ids))
    shards.sort(key=lambda s: min(s))
    return Sharding(tuple(shards), tuple(sorted(int(nodes[i]) for i in relaxed)))


def components(
    pos_enu_m: np.ndarray, nodes: list[int] | np.ndarray, range_m: float
) -> tuple[tuple[int, ...], ...]:
    """Connectivity components of `nodes` at these positions: two nodes are linked when
    their 3-D distance is ≤ `range_m`. Each component sorted by id; components sorted by
    their lowest id."""
    ids = sorted(int(i) for i in nodes)
    if not ids:
        return ()
    p = np.asarray(pos_enu_m, float)[ids]
    d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=-1)
    adj = d <= range_m
    seen = np.zeros(len(ids), bool)
    out = []
    for s in range(len(ids)):
        if seen[s]:
            continue
        stack, comp = [s], []
        seen[s] = True
        while stack:
            a = stack.pop()
            comp.append(ids[a])
            for b in np.flatnonzero(adj[a] & ~seen):
                seen[b] = True
                stack.append(int(b))
        out.append(tuple(sorted(comp)))
    return tuple(sorted(out, key=min))
