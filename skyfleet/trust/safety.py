"""The safety checker: no two honest replicas decide differently for one instance/height."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass


@dataclass(frozen=True)
class Violation:
    key: object
    node_a: int
    value_a: bytes
    node_b: int
    value_b: bytes


def check_agreement(decisions: Iterable[tuple[int, object, bytes]]) -> list[Violation]:
    """`decisions`: (honest node, instance or height, digest). Returns every conflict with
    the first decision seen for that key (empty list = safe)."""
    first: dict[object, tuple[int, bytes]] = {}
    bad: list[Violation] = []
    for node, key, value in decisions:
        if key not in first:
            first[key] = (node, value)
        elif first[key][1] != value:
            n0, v0 = first[key]
            bad.append(Violation(key, n0, v0, node, value))
    return bad
