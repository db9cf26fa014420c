"""The layout a recording opens in: the Rerun blueprint sent with every recording.

Left, the fleet in 3D (``world``: aircraft, trails, offload arrows, A2A links, shards and
primaries, devices, the area). Right, top to bottom: each aircraft's reputation (malicious
aircraft drawn red, their series named by role), the episode's task completion rate, mean delay
and energy per task so far, and a row of tabs: the chain's events (blocks placed, view
changes), blocks and view changes counted, each aircraft's backlog, and the SIL swarm's own
counts where the run has them. The time panel shows the one timeline, simulated seconds.
"""

from __future__ import annotations

from collections.abc import Sequence

import rerun.blueprint as rrb

TIMELINE = "sim_time"
METRIC_VIEWS: tuple[tuple[str, str], ...] = (
    ("tcr", "Task completion rate"),
    ("delay_s", "Mean delay, s"),
    ("energy_task_j", "Energy per task, J"),
)
"""(series under ``timeline/metrics/``, view title): the episode's metrics so far."""
COUNT_TITLES = {
    "dropped_frames": "Dropped frames",
    "medium": "Medium losses",
    "ledger_height": "Ledger heights",
}


def default_blueprint(chain: bool, counts: Sequence[str] = ()) -> rrb.Blueprint:
    """The layout of a run's recording. `chain`: the run has a chain (its events and block
    counts get views); `counts`: the ``timeline/{prefix}`` count series the run logs."""
    tabs: list[rrb.View] = []
    if chain:
        tabs += [
            rrb.TextLogView(name="Chain events", origin="events/chain"),
            rrb.TimeSeriesView(name="Blocks, view changes", origin="timeline/chain"),
        ]
    tabs.append(rrb.TimeSeriesView(name="Backlog, s", origin="timeline/backlog_s"))
    tabs += [
        rrb.TimeSeriesView(name=COUNT_TITLES.get(c, c), origin=f"timeline/{c}") for c in counts
    ]
    metrics = [
        rrb.TimeSeriesView(name=title, origin=f"timeline/metrics/{key}")
        for key, title in METRIC_VIEWS
    ]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(name="Fleet", origin="world"),
            rrb.Vertical(
                rrb.TimeSeriesView(
                    name="Reputation (red: malicious)",
                    origin="timeline/reputation",
                    axis_y=rrb.ScalarAxis(range=(0.0, 1.0)),
                ),
                rrb.Horizontal(*metrics),
                rrb.Tabs(*tabs),
                row_shares=[2, 1, 1],
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline=TIMELINE),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )
