"""Mean and 95 % confidence interval over seeds (Student t), per scheme, point and metric."""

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
