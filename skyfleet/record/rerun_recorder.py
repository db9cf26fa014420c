"""Rerun recorder of a LACNet episode (see `skyfleet.record` for the entity paths).

One recording, two streams with the same recording id: the file's (buffered in memory and
written by `close`, so nothing reaches the file system until the run has finished) and the
live one (a gRPC server and/or a spawned viewer), which stays up after `close` until `linger`
returns. The bulk series go out with `send_columns`: at the end for a file alone, every
`LIVE_EVERY_SLOTS` slots when someone watches.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr

from skyfleet.record import RecordSpec
from skyfleet.record.blueprint import TIMELINE, default_blueprint

TRAIL_SLOTS = 30
LIVE_EVERY_SLOTS = 10
"""Slots between two sends of the bulk series to a live viewer."""
VIEWER_START_S = 15.0
"""How long a spawned viewer may take to listen."""
_ROLE_COLORS = np.array([[60, 160, 255], [230, 50, 50], [240, 170, 30]], dtype=np.uint8)
_ROLE_NAMES = ("", "byzantine", "selfish")
_PER_UAV = ("reputation", "backlog_s")
_METRICS = ("tcr", "delay_s", "energy_task_j")


def _stderr(line: str) -> None:
    print(f"skyfleet: {line}", file=sys.stderr, flush=True)


class RerunRecorder:
    """The run's recording to `spec`'s file, server and viewer (any of them at once)."""

    def __init__(
        self,
        spec: RecordSpec | str | Path,
        application_id: str = "skyfleet",
        counts: Sequence[str] = (),
        say: Callable[[str], None] | None = None,
    ) -> None:
        if not isinstance(spec, RecordSpec):
            spec = RecordSpec(path=str(spec))
        self.spec, self.counts, self.say = spec, tuple(counts), say or _stderr
        self.path = None if spec.path is None else Path(spec.path)
        rid = str(uuid.uuid4())
        self.url: str | None = None
        """The gRPC server's URL (with `serve_port`)."""
        self._file = (
            None if self.path is None else rr.RecordingStream(application_id, recording_id=rid)
        )
        sinks: list[Any] = []
        if spec.serve_port is not None:
            server = rr.GrpcServerSink(port=spec.serve_port)
            self.url = server.uri.replace("0.0.0.0", "127.0.0.1")
            sinks.append(server)
            self.say(f"serving the run at {self.url}; watch it with: rerun --connect {self.url}")
        if spec.viewer:
            viewer = spawn_viewer(self.say)
            if viewer is not None:
                sinks.append(rr.GrpcSink(viewer))
        self._live = None
        if sinks:
            self._live = rr.RecordingStream(application_id, recording_id=rid)
            self._live.set_sinks(*sinks)
        self._streams = [s for s in (self._file, self._live) if s is not None]
        self._started = False
        self._offset_s = 0.0
        """Sim time at which the current episode starts (episodes follow one another)."""
        self._t_s = 0.0
        self._rows: list[tuple[float, np.ndarray, np.ndarray, tuple[float, ...]]] = []
        self._trail: list[np.ndarray] = []
        self._shards: tuple[tuple[int, ...], ...] = ()
        self._n_shards = 0
        self._blocks = self._view_changes = 0
        self._slots = 0

    # ------------------------------------------------------------------ the streams

    def _at(self, t_s: float) -> None:
        for s in self._streams:
            s.set_time(TIMELINE, duration=t_s)

    def _log(self, path: str, *what: Any, static: bool = False) -> None:
        for s in self._streams:
            s.log(path, *what, static=static)

    # ------------------------------------------------------------------ Recorder

    def start(self, env: Any) -> None:
        sc = env.scenario
        if not self._started:
            chain = bool(sc.trust.enabled)
            blueprint = default_blueprint(chain, self.counts)
            for s in self._streams:
                s.send_blueprint(blueprint, make_active=False, make_default=True)
            self._log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self._started = True
        self._offset_s = self._t_s
        self._trail = []
        ax, ay = sc.flight.area_x_m, sc.flight.area_y_m
        corners = [[0, 0, 0], [ax, 0, 0], [ax, ay, 0], [0, ay, 0], [0, 0, 0]]
        self._log("world/area", rr.LineStrips3D([corners], colors=[[120, 120, 120]]), static=True)
        self._log(
            "world/devices",
            rr.Points3D(env.dev_pos, radii=6.0, colors=[[90, 200, 90]]),
            static=True,
        )
        role = np.asarray(env.adv.role)
        self._colors = _ROLE_COLORS[role]
        self._labels = [
            f"uav_{i}" + ("" if r == 0 else f" ({_ROLE_NAMES[r]})") for i, r in enumerate(role)
        ]
        self._owner = np.asarray(env.adv.identity_owner)
        for i, label in enumerate(self._labels):
            style = rr.SeriesLines(
                colors=self._colors[i], names=label, widths=2.0 if role[i] else 1.0
            )
            for name in _PER_UAV:
                self._log(f"timeline/{name}/uav_{i}", style, static=True)
        for key in _METRICS:
            self._log(f"timeline/metrics/{key}", rr.SeriesLines(names=key), static=True)
        self._log_positions(self._offset_s, env.fleet.pos_enu_m)

    def _log_positions(self, t: float, pos: np.ndarray) -> None:
        self._at(t)
        self._t_s = t
        self._trail.append(pos.copy())
        self._trail = self._trail[-TRAIL_SLOTS:]
        trail = np.stack(self._trail, axis=1)  # (N, T, 3)
        for i in range(pos.shape[0]):
            self._log(
                f"world/uav/{i}",
                rr.Points3D(
                    pos[i : i + 1],
                    radii=12.0,
                    colors=self._colors[i : i + 1],
                    labels=[self._labels[i]],
                ),
            )
            self._log(
                f"world/uav/{i}/trail", rr.LineStrips3D([trail[i]], colors=self._colors[i : i + 1])
            )

    def log_slot(self, env: Any) -> None:
        last = env.last
        t = self._offset_s + last.time_s
        pos = last.pos_enu_m
        self._log_positions(t, pos)
        if last.offload_from.size:
            origins = pos[last.offload_from]
            vectors = pos[last.offload_to] - origins
            colors = np.where(last.offload_ok[:, None], [[80, 220, 120]], [[240, 60, 60]])
            self._log(
                "world/offloads",
                rr.Arrows3D(vectors=vectors, origins=origins, colors=colors.astype(np.uint8)),
            )
        else:
            self._log("world/offloads", rr.Clear(recursive=False))
        self._log_links(pos, np.asarray(env.neighbor_ids))
        self._log_chain(t, pos, last.chain)
        m = last.so_far
        self._rows.append(
            (t, last.reputation.copy(), last.backlog_s.copy(), (m.tcr, m.delay_s, m.energy_task_j))
        )
        self._slots += 1
        if self._live is not None and self._slots % LIVE_EVERY_SLOTS == 0:
            self._send_series()

    def _log_links(self, pos: np.ndarray, nbr: np.ndarray) -> None:
        """Each aircraft to the nodes behind its neighbour slots (an identity to its owner)."""
        n = pos.shape[0]
        i, k = np.nonzero(nbr >= 0)
        j = self._owner[nbr[i, k]]
        keep = j != i
        a, b = np.minimum(i[keep], j[keep]), np.maximum(i[keep], j[keep])
        pairs = np.unique(a * n + b)
        a, b = pairs // n, pairs % n
        strips = np.stack([pos[a], pos[b]], axis=1)
        self._log("world/links", rr.LineStrips3D(strips, colors=[[150, 150, 170]], radii=0.5))

    def _log_chain(self, t: float, pos: np.ndarray, tick: Any) -> None:
        """The chain's events of the slot, its running counts, and its shards."""
        if tick.blocks or tick.view_changes:
            self._blocks += tick.blocks
            self._view_changes += tick.view_changes
            self._log("timeline/chain/blocks", rr.Scalars([float(self._blocks)]))
            self._log("timeline/chain/view_changes", rr.Scalars([float(self._view_changes)]))
        if tick.blocks:
            text = f"{tick.blocks} block(s) placed, {self._blocks} in all"
            self._log("events/chain", rr.TextLog(text, level="INFO"))
        if tick.view_changes:
            text = f"{tick.view_changes} view change(s), {self._view_changes} in all"
            self._log("events/chain", rr.TextLog(text, level="WARN"))
        if tick.shards:
            self._shards = tick.shards
        if self._shards:
            self.log_shards(t, pos, self._shards)

    def log_counts(self, t: float, prefix: str, counts: dict[str, int]) -> None:
        """Running counts (e.g. the SIL swarm's dropped frames per reason) as scalar series
        ``timeline/{prefix}/{name}`` at sim time `t` (of the current episode)."""
        self._at(self._offset_s + t)
        for name, v in counts.items():
            self._log(f"timeline/{prefix}/{name}", rr.Scalars([float(v)]))

    def log_shards(self, t: float, pos: np.ndarray, shards: tuple[tuple[int, ...], ...]) -> None:
        """The SS-PBFT shards as ``world/shards/{s}`` (a star from the shard's primary, its
        first member, to every member) and the primaries as ``world/primaries``, at the
        recording's time `t`."""
        self._at(t)
        n = pos.shape[0]
        shards = tuple(tuple(m for m in sh if m < n) for sh in shards)
        shards = tuple(sh for sh in shards if sh)
        for s, members in enumerate(shards):
            star = [[pos[members[0]], pos[m]] for m in members[1:]]
            self._log(f"world/shards/{s}", rr.LineStrips3D(star, colors=[[200, 200, 60]]))
        for s in range(len(shards), self._n_shards):
            self._log(f"world/shards/{s}", rr.Clear(recursive=False))
        self._n_shards = max(self._n_shards, len(shards))
        prim = [sh[0] for sh in shards]
        self._log(
            "world/primaries",
            rr.Points3D(
                pos[prim], radii=20.0, labels=[f"primary, shard {s}" for s in range(len(prim))]
            ),
        )

    def _send_series(self) -> None:
        """The series buffered since the last send, as columns."""
        if not self._rows:
            return
        times = np.array([r[0] for r in self._rows])
        per_uav = {
            "reputation": np.stack([r[1] for r in self._rows]),
            "backlog_s": np.stack([r[2] for r in self._rows]),
        }
        metrics = np.array([r[3] for r in self._rows])
        self._rows = []
        index = [rr.TimeColumn(TIMELINE, duration=times)]
        columns = [
            (f"timeline/{name}/uav_{i}", series[:, i])
            for name, series in per_uav.items()
            for i in range(series.shape[1])
        ]
        columns += [(f"timeline/metrics/{key}", metrics[:, c]) for c, key in enumerate(_METRICS)]
        for path, values in columns:
            for s in self._streams:
                s.send_columns(path, indexes=index, columns=rr.Scalars.columns(scalars=values))

    def close(self) -> None:
        """Send the series, write the file; the live stream gets everything and stays up."""
        self._send_series()
        if self._live is not None:
            self._live.flush()
        if self._file is None or self.path is None:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(self.path.name + ".part")
        self._file.save(tmp)
        self._file.flush()
        self._file.disconnect()
        tmp.replace(self.path)

    def linger(self) -> None:
        """With a server: keep serving the whole run until Ctrl-C or SIGTERM (a viewer that
        connects now still gets all of it); then end the live stream."""
        if self._live is None:
            return
        if self.url is not None:
            self.say(f"the run is over; still serving it at {self.url} until Ctrl-C")
            _wait_for_interrupt()
        self._live.flush()
        self._live.disconnect()
        self._live = None


def _wait_for_interrupt() -> None:
    def stop(signum, frame):
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, stop)
    try:
        while True:
            time.sleep(3600.0)
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, old)


# ---------------------------------------------------------------------- the viewer


def viewer_executable() -> str | None:
    """The Rerun viewer that rerun-sdk installs (beside this Python, or on PATH)."""
    here = Path(sys.executable).with_name("rerun")
    return str(here) if here.is_file() else shutil.which("rerun")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _listening(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0


def spawn_viewer(say: Callable[[str], None]) -> str | None:
    """Start the Rerun viewer on a free port and return its URL; where it cannot start (none
    installed, no display, it exits at start), one line to `say` and None."""
    exe = viewer_executable()
    if exe is None:
        say("--viewer: no Rerun viewer found (the `rerun` command of rerun-sdk); the run goes on")
        return None
    display = ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET")
    if sys.platform.startswith("linux") and not any(os.environ.get(v) for v in display):
        say("--viewer: no display here (DISPLAY and WAYLAND_DISPLAY unset); the run goes on "
            "(--serve, and rerun --connect from a machine with one, shows it)")  # fmt: skip
        return None
    port = free_port()
    log = tempfile.TemporaryFile()
    proc = subprocess.Popen(
        [exe, "--port", str(port), "--expect-data-soon"],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=log,
        start_new_session=True,  # the viewer outlives the run
        env={**os.environ, "RERUN_APP_ONLY": "true"},
    )
    deadline = time.monotonic() + VIEWER_START_S
    up_since = None
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            log.seek(0)
            lines = [x for x in log.read().decode(errors="replace").splitlines() if x.strip()]
            why = lines[-1].strip() if lines else f"exit status {proc.returncode}"
            say(f"--viewer: the Rerun viewer stopped at start ({why}); the run goes on")
            return None
        if up_since is None and _listening(port):
            up_since = time.monotonic()
        # it listens before it opens its window: give a failing window time to show
        if up_since is not None and time.monotonic() - up_since > 1.0:
            return f"rerun+http://127.0.0.1:{port}/proxy"
        time.sleep(0.05)
    say(f"--viewer: the Rerun viewer did not listen within {VIEWER_START_S:g} s; the run goes on")
    return None
