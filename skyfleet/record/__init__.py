"""Recording is an output: a small `Recorder` protocol, and a Rerun implementation.

Entity paths: ``world/area`` and ``world/devices`` (static), ``world/uav/{id}`` (position),
``world/uav/{id}/trail``, ``world/offloads`` (arrows requester → provider),
``timeline/reputation/uav_{id}`` and ``timeline/backlog_s/uav_{id}`` (scalar series, sent in
bulk with `send_columns`). One timeline, ``sim_time``, in simulated seconds. The SIL swarm
(`skyfleet swarm --record`) logs the same entities from the vehicles' telemetry, plus
``timeline/dropped_frames/{reason}`` and ``timeline/medium/{range,outage}`` (running counts)
and, with the real chain engine, ``world/shards/{s}`` (a star from each shard's primary to its
members), ``world/primaries``, ``timeline/chain/blocks`` (blocks committed) and
``timeline/ledger_height/uav_{id}`` (each node's own ledger).
"""

from __future__ import annotations

from typing import Any, Protocol


class Recorder(Protocol):
    def start(self, env: Any) -> None:
        """Log the static scene of a freshly reset env."""

    def log_slot(self, env: Any) -> None:
        """Log `env.last` (the slot just stepped)."""

    def close(self) -> None:
        """Flush bulk series and finish the file."""


class NullRecorder:
    def start(self, env: Any) -> None:
        pass

    def log_slot(self, env: Any) -> None:
        pass

    def close(self) -> None:
        pass
