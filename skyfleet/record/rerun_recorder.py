"""Rerun `.rrd` recorder of a LACNet episode (see `skyfleet.record` for the entity paths)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr

TIMELINE = "sim_time"
TRAIL_SLOTS = 30
_ROLE_COLORS = np.array([[60, 160, 255], [230, 50, 50], [240, 170, 30]], dtype=np.uint8)


class RerunRecorder:
    """Writes one `.rrd` file; nothing reaches the file system until `close()` succeeds."""

    def __init__(self, path: str | Path, application_id: str = "skyfleet") -> None:
        self.path = Path(path)
        self.rec = rr.RecordingStream(application_id)
        self._times: list[float] = []
        self._rep: list[np.ndarray] = []
        self._backlog: list[np.ndarray] = []
        self._trail: list[np.ndarray] = []
        self._n_shards = 0

    def start(self, env: Any) -> None:
        sc = env.scenario
        ax, ay = sc.flight.area_x_m, sc.flight.area_y_m
        corners = [[0, 0, 0], [ax, 0, 0], [ax, ay, 0], [0, ay, 0], [0, 0, 0]]
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.rec.log(
            "world/area", rr.LineStrips3D([corners], colors=[[120, 120, 120]]), static=True
        )
        self.rec.log(
            "world/devices",
            rr.Points3D(env.dev_pos, radii=6.0, colors=[[90, 200, 90]]),
            static=True,
        )
        self._colors = _ROLE_COLORS[env.adv.role]
        self._labels = [
            f"uav_{i}" + ("" if r == 0 else f" ({['', 'byzantine', 'selfish'][r]})")
            for i, r in enumerate(env.adv.role)
        ]
        self._log_positions(0.0, env.fleet.pos_enu_m)

    def _log_positions(self, t: float, pos: np.ndarray) -> None:
        self.rec.set_time(TIMELINE, duration=t)
        self._trail.append(pos.copy())
        self._trail = self._trail[-TRAIL_SLOTS:]
        trail = np.stack(self._trail, axis=1)  # (N, T, 3)
        for i in range(pos.shape[0]):
            self.rec.log(
                f"world/uav/{i}",
                rr.Points3D(
                    pos[i : i + 1],
                    radii=12.0,
                    colors=self._colors[i : i + 1],
                    labels=[self._labels[i]],
                ),
            )
            self.rec.log(
                f"world/uav/{i}/trail", rr.LineStrips3D([trail[i]], colors=self._colors[i : i + 1])
            )

    def log_slot(self, env: Any) -> None:
        last = env.last
        self._log_positions(last.time_s, last.pos_enu_m)
        pos = last.pos_enu_m
        if last.offload_from.size:
            origins = pos[last.offload_from]
            vectors = pos[last.offload_to] - origins
            colors = np.where(last.offload_ok[:, None], [[80, 220, 120]], [[240, 60, 60]])
            self.rec.log(
                "world/offloads",
                rr.Arrows3D(vectors=vectors, origins=origins, colors=colors.astype(np.uint8)),
            )
        else:
            self.rec.log("world/offloads", rr.Clear(recursive=False))
        self._times.append(last.time_s)
        self._rep.append(last.reputation)
        self._backlog.append(last.backlog_s)

    def log_counts(self, t: float, prefix: str, counts: dict[str, int]) -> None:
        """Running counts (e.g. the SIL swarm's dropped frames per reason) as scalar series
        ``timeline/{prefix}/{name}`` at sim time `t`."""
        self.rec.set_time(TIMELINE, duration=t)
        for name, v in counts.items():
            self.rec.log(f"timeline/{prefix}/{name}", rr.Scalars([float(v)]))

    def log_shards(self, t: float, pos: np.ndarray, shards: tuple[tuple[int, ...], ...]) -> None:
        """This block interval's SS-PBFT shards as ``world/shards/{s}`` (a star from the
        shard's primary, its first member, to every member) and the primaries as
        ``world/primaries``."""
        self.rec.set_time(TIMELINE, duration=t)
        n = pos.shape[0]
        shards = tuple(tuple(m for m in sh if m < n) for sh in shards)
        shards = tuple(sh for sh in shards if sh)
        for s, members in enumerate(shards):
            star = [[pos[members[0]], pos[m]] for m in members[1:]]
            self.rec.log(f"world/shards/{s}", rr.LineStrips3D(star, colors=[[200, 200, 60]]))
        for s in range(len(shards), self._n_shards):
            self.rec.log(f"world/shards/{s}", rr.Clear(recursive=False))
        self._n_shards = max(self._n_shards, len(shards))
        prim = [sh[0] for sh in shards]
        self.rec.log(
            "world/primaries",
            rr.Points3D(
                pos[prim], radii=20.0, labels=[f"primary, shard {s}" for s in range(len(prim))]
            ),
        )

    def close(self) -> None:
        if self._times:
            times = np.asarray(self._times)
            rep = np.stack(self._rep)
            backlog = np.stack(self._backlog)
            for i in range(rep.shape[1]):
                for name, series in (("reputation", rep), ("backlog_s", backlog)):
                    self.rec.send_columns(
                        f"timeline/{name}/uav_{i}",
                        indexes=[rr.TimeColumn(TIMELINE, duration=times)],
                        columns=rr.Scalars.columns(scalars=series[:, i]),
                    )
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(self.path.name + ".part")
        self.rec.save(tmp)
        self.rec.flush()
        self.rec.disconnect()
        tmp.replace(self.path)
