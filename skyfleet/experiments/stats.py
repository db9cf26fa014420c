"""Mean and 95 % confidence interval over seeds (Student t), per scheme, point and metric, and
the paired differences of a reference scheme against each other scheme over the same seeds."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from scipy import stats as _st


def mean_ci95(values: Iterable[float | None]) -> tuple[float | None, float | None, int]:
    """(mean, half-width of the 95 % t-interval, n) of the values that are not None.

    The half-width is t_{0.975, n−1} · s / √n with s the sample standard deviation (ddof 1);
    None with fewer than two values (no spread to estimate); mean None without any value.
    """
    x = np.array([float(v) for v in values if v is not None], dtype=np.float64)
    n = int(x.size)
    if n == 0:
        return None, None, 0
    mean = float(x.mean())
    if n < 2:
        return mean, None, n
    half = float(_st.t.ppf(0.975, n - 1) * x.std(ddof=1) / math.sqrt(n))
    return mean, half, n


def summarise(
    rows: Sequence[dict[str, Any]], metrics: Sequence[str], by: Sequence[str]
) -> dict[tuple, dict[str, dict[str, Any]]]:
    """Group the rows that ran (status "ok") by the `by` columns, in first-seen order, and give
    per group and metric {"mean", "ci95", "n"}."""
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        if r.get("status") == "ok":
            groups.setdefault(tuple(r[k] for k in by), []).append(r)
    out: dict[tuple, dict[str, dict[str, Any]]] = {}
    for key, rs in groups.items():
        out[key] = {}
        for m in metrics:
            mean, ci, n = mean_ci95(r.get(m) for r in rs)
            out[key][m] = {"mean": mean, "ci95": ci, "n": n}
    return out


def paired_diff(pairs: Iterable[tuple[float | None, float | None]]) -> dict[str, Any]:
    """a − b over the pairs (a, b) where neither is None: {"mean", "ci95", "n", "resolved"} —
    `mean_ci95` of the differences (n: the pairs used) and whether the 95 % interval leaves
    out 0 (None with fewer than two pairs: no interval)."""
    mean, half, n = mean_ci95(a - b for a, b in pairs if a is not None and b is not None)
    resolved = None if mean is None or half is None else abs(mean) > half
    return {"mean": mean, "ci95": half, "n": n, "resolved": resolved}


PAIR_BY = ("seed",)
"""The columns a pair shares: the evaluation seed. A learned scheme's policy is trained with
its evaluation seed (one training seed per evaluation seed), so within a point the seed alone
names both; rows that also carried a training seed would pair on both."""


def paired(
    rows: Sequence[dict[str, Any]],
    metrics: Sequence[str],
    by: Sequence[str],
    ref: str,
    pair_by: Sequence[str] = PAIR_BY,
) -> dict[tuple, dict[str, dict[str, dict[str, Any]]]]:
    """Per group of the `by` columns that has rows of scheme `ref` (status "ok"), per other
    scheme and metric: `paired_diff` of ref − scheme over the rows of equal `pair_by` columns.
    Groups without a `ref` row are left out (nothing to pair with)."""
    ok = [r for r in rows if r.get("status") == "ok"]
    refs: dict[tuple, dict[tuple, dict[str, Any]]] = {}
    for r in ok:
        if r["scheme"] == ref:
            refs.setdefault(tuple(r[k] for k in by), {})[tuple(r[k] for k in pair_by)] = r
    out: dict[tuple, dict[str, dict[str, dict[str, Any]]]] = {}
    for key, mine in refs.items():
        others: dict[str, list[tuple[dict[str, Any], dict[str, Any]]]] = {}
        for r in ok:
            at = mine.get(tuple(r[k] for k in pair_by))
            if r["scheme"] != ref and tuple(r[k] for k in by) == key and at is not None:
                others.setdefault(r["scheme"], []).append((at, r))
        out[key] = {
            name: {m: paired_diff((a.get(m), b.get(m)) for a, b in ps) for m in metrics}
            for name, ps in others.items()
        }
    return out
