"""Recording is an output: a small `Recorder` protocol, and a Rerun implementation.

Entity paths: ``world/area`` and ``world/devices`` (static), ``world/uav/{id}`` (position),
``world/uav/{id}/trail``, ``world/offloads`` (arrows requester → provider), ``world/links``
(each aircraft to the neighbours it decided with), ``timeline/reputation/uav_{id}`` and
``timeline/backlog_s/uav_{id}``, and the episode's metrics so far as
``timeline/metrics/{tcr,delay_s,energy_task_j}`` (scalar series, sent in bulk with
`send_columns`). With a chain: ``timeline/chain/{blocks,view_changes}`` (running counts) and
``events/chain`` (a text log of blocks placed and view changes); with the real chain engine,
``world/shards/{s}`` (a star from each shard's primary to its members) and ``world/primaries``.
One timeline, ``sim_time``, in simulated seconds. The SIL swarm (`skyfleet swarm --record`)
logs the same entities from the vehicles' telemetry, plus ``timeline/dropped_frames/{reason}``
and ``timeline/medium/{range,outage}`` (running counts) and, with agents running the chain,
``timeline/ledger_height/uav_{id}`` (each node's own ledger).

Every recording carries its layout (`skyfleet.record.blueprint`). Where it goes is a
`RecordSpec`: a file, a gRPC server a viewer connects to (``rerun --connect URL``), a viewer
spawned on this machine, or any of them at once.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

DEFAULT_SERVE_PORT = 9876
"""Rerun's own default: ``rerun --connect`` with no URL finds a run served here."""


@dataclass(frozen=True)
class RecordSpec:
    """Where a run's recording goes; any of the three, together."""

    path: str | None = None
    """Write an ``.rrd`` file here (it appears when the run has finished)."""
    serve_port: int | None = None
    """Host a gRPC server on this port (all interfaces) that viewers connect to while the run
    flies; after the run it keeps serving until interrupted (`Recorder.linger`)."""
    viewer: bool = False
    """Spawn the Rerun viewer on this machine and stream to it (where it cannot start: one line
    on stderr, and the run goes on)."""

    def __bool__(self) -> bool:
        return self.path is not None or self.serve_port is not None or self.viewer


class Recorder(Protocol):
    def start(self, env: Any) -> None:
        """Log the static scene of a freshly reset env."""

    def log_slot(self, env: Any) -> None:
        """Log `env.last` (the slot just stepped)."""

    def close(self) -> None:
        """Flush bulk series and finish the file."""

    def linger(self) -> None:
        """After the command's own output: keep a served recording up until interrupted."""


def open_recorder(
    spec: RecordSpec, counts: Sequence[str] = (), say: Callable[[str], None] | None = None
) -> Recorder:
    """The Rerun recorder for `spec` (`counts`: the ``timeline/{prefix}`` count series the run
    will log, each a view of the layout); `say` takes its one-line notes (default: stderr)."""
    from skyfleet.record.rerun_recorder import RerunRecorder

    return RerunRecorder(spec, counts=counts, say=say)


class NullRecorder:
    def start(self, env: Any) -> None:
        pass

    def log_slot(self, env: Any) -> None:
        pass

    def close(self) -> None:
        pass

    def linger(self) -> None:
        pass
