"""What an experiment writes: one CSV row per job, a markdown table of mean ± 95 % CI and one
of skychain − X paired by seed (for `ablation` also the measured order of severity), PNG plots
(matplotlib, imported here only) and the JSON summary that `--json` prints. `convergence`
writes its own (`curves`)."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

from skyfleet.experiments import curves
from skyfleet.experiments.jobs import EXPERIMENTS, PAPER_SEVERITY, Plan
from skyfleet.experiments.stats import paired, summarise

TABLE_METRICS = (
    "delay_s",
    "energy_task_j",
    "energy_system_per_uav_j",
    "tcr",
    "trust",
    "malicious_share",
    "c5_met_share",
    "c5_min_requester_tcr",
)
"""The columns of the markdown table (every metric is in the CSV and the JSON)."""

REFERENCE = "skychain"
"""The scheme every other scheme of a table is paired against (reference − scheme)."""

PAIRED_METRICS = (
    "tcr",
    "delay_s",
    "energy_task_j",
    "malicious_share",
    "c5_met_share",
    "c5_min_requester_tcr",
)
"""The metrics of the paired differences: the table, the JSON's "paired" and the CSV's
`skychain_minus_<metric>` columns (`PAIRED_COLUMNS`)."""

PAIRED_COLUMNS = tuple(f"{REFERENCE}_minus_{m}" for m in PAIRED_METRICS)
"""The CSV's columns of each row's paired difference, last in its header."""

PLOT_METRICS = {
    "delay_s": "mean task delay, s",
    "energy_task_j": "energy per task, J",
    "tcr": "task completion rate",
    "trust": "system trust score",
}
"""The paper's four figures' metrics (Figs. 3-6) and their axis labels."""

AXIS_LABELS = {
    "n_uav": "number of aircraft N",
    "tasks.arrival_rate": "task arrival rate λ, tasks/slot/device",
    "tasks.density_min_cycles_per_bit+tasks.density_max_cycles_per_bit": (
        "computation density C, cycles/bit"
    ),
}

AXIS_COLUMNS = {
    "tasks.density_min_cycles_per_bit+tasks.density_max_cycles_per_bit": "C (cycles/bit)",
}
"""The markdown table's column for an axis whose key is long."""

FORMATS = {
    "delay_s": "{:.3f}",
    "energy_task_j": "{:.3f}",
    "energy_system_per_uav_j": "{:.1f}",
    "tcr": "{:.3f}",
    "trust": "{:.3f}",
    "malicious_share": "{:.4f}",
    "c5_met_share": "{:.3f}",
    "c5_min_requester_tcr": "{:.3f}",
}


def file_names(plan: Plan) -> list[str]:
    """The files an experiment writes into its output directory."""
    name = plan.experiment
    base = [f"{name}.csv", f"{name}.md", f"{name}.json"]
    if plan.axis is None:
        return [*base, f"{name}.png"]
    return [*base, *(f"{name}_{m}.png" for m in PLOT_METRICS)]


def write_csv(path: Path, rows: list[dict[str, Any]], last: tuple[str, ...] = ()) -> None:
    """The rows under the union of their keys, in first-seen order, the `last` ones at the end."""
    cols: dict[str, None] = {}
    for r in rows:
        for k in r:
            if k not in last:
                cols.setdefault(k, None)
    cols.update((k, None) for k in last if any(k in r for r in rows))
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=list(cols), restval="")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if v is None else v) for k, v in r.items()})


def paired_metrics(metrics: list[str]) -> list[str]:
    """The `PAIRED_METRICS` among the measured ones."""
    return [m for m in PAIRED_METRICS if m in metrics]


def csv_rows(rows: list[dict[str, Any]], metrics: list[str]) -> list[dict[str, Any]]:
    """The CSV's rows: each job's, and for a row of another scheme at a point and seed where
    `REFERENCE` ran too, `skychain_minus_<metric>` — that seed's paired difference (blank on
    the reference's own rows, without a reference row, or where either value is missing)."""
    ms = paired_metrics(metrics)
    ref = {
        (r["value"], r["seed"]): r
        for r in rows
        if r["scheme"] == REFERENCE and r.get("status") == "ok"
    }
    if not ref:
        return rows
    out = []
    for r in rows:
        at = ref.get((r["value"], r["seed"])) if r["scheme"] != REFERENCE else None
        cols = {}
        for m, col in zip(PAIRED_METRICS, PAIRED_COLUMNS, strict=True):
            if m not in ms:
                continue
            a, b = (None, None) if at is None or r.get("status") != "ok" else (at.get(m), r.get(m))
            cols[col] = None if a is None or b is None else a - b
        out.append({**r, **cols})
    return out


def summary(plan: Plan, rows: list[dict[str, Any]], metrics: list[str]) -> dict[str, Any]:
    """The JSON summary: measured numbers only (no wall times), so equal runs compare equal.
    compare: {"schemes": {name: {metric: {"mean", "ci95"}}}, "paired": …, …}; a sweep:
    {"points": [{"value", "schemes": …, "paired": …}], …}. ci95 is the half-width of the
    t-interval (None from one seed). "paired" is {"reference": "skychain", "schemes": {name:
    {metric: {"mean", "ci95", "n", "resolved"}}}} — reference − scheme over the seeds both ran
    (`stats.paired`) — or None where the reference has no row (nothing to pair with)."""
    stats = summarise(rows, metrics, ("value", "scheme"))
    diffs = paired(rows, paired_metrics(metrics), ("value",), REFERENCE)

    def paired_at(value: Any) -> dict[str, Any] | None:
        got = diffs.get((value,))
        if got is None:
            return None
        return {"reference": REFERENCE, "schemes": {n: got[n] for n in plan.schemes if n in got}}

    def schemes_at(value: Any) -> dict[str, Any]:
        out = {}
        for name in plan.schemes:
            got = stats.get((value, name))
            if got is not None:
                out[name] = {m: {"mean": s["mean"], "ci95": s["ci95"]} for m, s in got.items()}
        return out

    head: dict[str, Any] = {
        "experiment": plan.experiment,
        "scenario": plan.scenario,
        "seeds": plan.seeds,
        "quick": plan.quick,
        "slots": plan.jobs[0].scenario.sim.slots if plan.jobs else None,
    }
    skipped = dict.fromkeys((r["scheme"], r["value"]) for r in rows if r["status"] != "ok")
    head["skipped"] = [{"scheme": s, "value": v} for s, v in skipped]
    if plan.axis is None:
        at, pair = schemes_at(None), paired_at(None)
        if plan.experiment == "ablation":
            head["severity"] = severity(at, pair=None if pair is None else pair["schemes"])
        return {**head, "schemes": at, "paired": pair}
    return {
        **head,
        "axis": plan.axis,
        "points": [
            {"value": v, "schemes": schemes_at(v), "paired": paired_at(v)} for v in plan.values
        ],
    }


def severity(
    schemes: dict[str, Any], full: str = "skychain", pair: dict[str, Any] | None = None
) -> list[dict[str, Any]]:
    """The ablations ranked by what they cost against `full`: TCR lost (mean against mean),
    largest first, with the delay each adds, whether the two TCR intervals overlap and, given
    `pair` (the summary's paired differences against `full`, by scheme), whether the paired
    TCR difference is resolved (`tcr_paired_resolved`; None without pairs); [] without `full`
    or without TCR."""
    ref = schemes.get(full, {}).get("tcr", {})
    if ref.get("mean") is None:
        return []
    out = []
    for name, s in schemes.items():
        tcr = s.get("tcr", {})
        if name == full or tcr.get("mean") is None:
            continue
        d0, d = schemes[full].get("delay_s", {}).get("mean"), s.get("delay_s", {}).get("mean")
        gap = abs(ref["mean"] - tcr["mean"])
        overlap = None
        if ref.get("ci95") is not None and tcr.get("ci95") is not None:
            overlap = gap <= ref["ci95"] + tcr["ci95"]
        out.append(
            {
                "scheme": name,
                "tcr_drop": ref["mean"] - tcr["mean"],
                "delay_rise_s": None if d0 is None or d is None else d - d0,
                "tcr_ci_overlap": overlap,
                "tcr_paired_resolved": (pair or {}).get(name, {}).get("tcr", {}).get("resolved"),
            }
        )
    return sorted(out, key=lambda x: -x["tcr_drop"])


def _resolution(s: dict[str, Any]) -> str:
    """Whether an ablation's TCR drop is resolved: paired where pairs exist, else whether the
    unpaired intervals overlap."""
    got = s.get("tcr_paired_resolved")
    if got is not None:
        return "; paired: resolved" if got else "; paired: not resolved"
    return "; intervals overlap" if s["tcr_ci_overlap"] else ""


def severity_lines(summ: dict[str, Any]) -> list[str]:
    """The markdown lines of an ablation's measured ordering beside the paper's."""
    if not summ.get("severity"):
        return []
    got = " > ".join(
        f"{s['scheme']} (TCR {-s['tcr_drop']:+.3f}"
        + ("" if s["delay_rise_s"] is None else f", delay {s['delay_rise_s']:+.2f} s")
        + _resolution(s)
        + ")"
        for s in summ["severity"]
    )
    return [
        "",
        f"Severity, measured (TCR lost against skychain, mean against mean): {got}.",
        f"The paper's order: {' > '.join(PAPER_SEVERITY)}.",
    ]


def _cell(metric: str, s: dict[str, Any] | None) -> str:
    if s is None or s["mean"] is None:
        return "n/a"
    fmt = FORMATS.get(metric, "{:.4g}")
    ci = "n/a" if s["ci95"] is None else fmt.format(s["ci95"])
    return f"{fmt.format(s['mean'])} ± {ci}"


def _diff_cell(metric: str, d: dict[str, Any] | None) -> str:
    if d is None or d["mean"] is None:
        return "n/a"
    fmt = FORMATS.get(metric, "{:.4g}")
    ci = "n/a" if d["ci95"] is None else fmt.format(d["ci95"])
    signed = fmt.replace("{:", "{:+")
    return f"{signed.format(d['mean'])} ± {ci}" + (" resolved" if d["resolved"] else "")


def paired_lines(plan: Plan, summ: dict[str, Any]) -> list[str]:
    """The markdown of the paired differences: one row per (point, other scheme), or a line
    saying there is no reference row to pair with."""
    pts = (
        [(None, summ["paired"])]
        if plan.axis is None
        else [(p["value"], p["paired"]) for p in summ["points"]]
    )
    if all(p is None for _, p in pts):
        return ["", f"No {REFERENCE} row: no paired differences."]
    ms = [m for m in PAIRED_METRICS if m in TABLE_METRICS]
    head = ["scheme", "pairs", *ms]
    if plan.axis is not None:
        head = [AXIS_COLUMNS.get(plan.axis, plan.axis), *head]
    lines = [
        "",
        f"Paired differences, {REFERENCE} − scheme, over the seeds both ran (pairs: their "
        "number): mean ± half-width of the 95 % Student-t interval of the per-seed "
        "differences; resolved: the interval leaves out 0.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for value, p in pts:
        if p is None:
            lines.append(f"| {value} | no {REFERENCE} row |" + " |" * (len(head) - 2))
            continue
        for name, d in p["schemes"].items():
            n = d.get("tcr", {}).get("n", "n/a")
            cells = [name, str(n), *(_diff_cell(m, d.get(m)) for m in ms)]
            if plan.axis is not None:
                cells = [str(value), *cells]
            lines.append("| " + " | ".join(cells) + " |")
    return lines


def markdown(plan: Plan, summ: dict[str, Any], command: str, rows: list[dict[str, Any]]) -> str:
    """The table: one row per (point, scheme), mean ± 95 % CI half-width over the seeds."""
    sc = plan.jobs[0].scenario if plan.jobs else None
    lines = [
        f"# skyfleet experiment {plan.experiment}: {plan.scenario}",
        "",
        f"Command: `{command}`",
        "",
        f"Seeds {plan.seeds[0]}-{plan.seeds[-1]} ({len(plan.seeds)}); "
        f"{summ['slots']} slots of {sc.sim.slot_s if sc else '?'} s; "
        f"{'quick profile (closed-form chain, bundled policies)' if plan.quick else 'full'}. "
        "Each cell: mean ± half-width of the 95 % Student-t interval over the seeds.",
        "",
    ]
    chain = {r["scheme"]: r["engine"] for r in rows}
    head = ["scheme", "chain", *TABLE_METRICS]
    if plan.axis is not None:
        head = [AXIS_COLUMNS.get(plan.axis, plan.axis), *head]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    pts = (
        [(None, summ["schemes"])]
        if plan.axis is None
        else [(p["value"], p["schemes"]) for p in summ["points"]]
    )
    for value, schemes in pts:
        for name, stats in schemes.items():
            cells = [name, chain.get(name, "?"), *(_cell(m, stats.get(m)) for m in TABLE_METRICS)]
            if plan.axis is not None:
                cells = [str(value), *cells]
            lines.append("| " + " | ".join(cells) + " |")
    lines += paired_lines(plan, summ)
    lines += severity_lines(summ)
    if summ["skipped"]:
        lines.append("")
    for s in summ["skipped"]:
        why = next(
            r["status"]
            for r in rows
            if r["status"] != "ok" and (r["scheme"], r["value"]) == (s["scheme"], s["value"])
        )
        lines.append(f"- {s['scheme']} at {s['value']}: {why}")
    lines.append("")
    return "\n".join(lines)


def plot(plan: Plan, summ: dict[str, Any], out: Path) -> list[Path]:
    """compare: one figure of bars with 95 % CI error bars per metric; a sweep: per metric one
    figure against the axis, one line per scheme with its CI band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def val(s: dict[str, Any] | None, key: str) -> float:
        v = None if s is None else s.get(key)
        return float("nan") if v is None else float(v)

    written: list[Path] = []
    if plan.axis is None:
        schemes = summ["schemes"]
        names = list(schemes)
        fig, axes = plt.subplots(1, len(PLOT_METRICS), figsize=(4.0 * len(PLOT_METRICS), 3.6))
        for ax, (m, label) in zip(axes, PLOT_METRICS.items(), strict=True):
            means = [val(schemes[n].get(m), "mean") for n in names]
            cis = [val(schemes[n].get(m), "ci95") for n in names]
            ax.bar(names, means, yerr=[0 if c != c else c for c in cis], capsize=3)
            ax.set_title(label)
            ax.tick_params(axis="x", rotation=45)
        fig.suptitle(f"{plan.scenario}, seeds {plan.seeds[0]}-{plan.seeds[-1]}")
        fig.tight_layout()
        p = out / f"{plan.experiment}.png"
        fig.savefig(p, dpi=120)
        plt.close(fig)
        return [p]
    xs = [float(v) for v in plan.values]
    for m, label in PLOT_METRICS.items():
        fig, ax = plt.subplots(figsize=(5.2, 3.8))
        for name in plan.schemes:
            per = [pt["schemes"].get(name, {}).get(m) for pt in summ["points"]]
            mean = [val(s, "mean") for s in per]
            ci = [val(s, "ci95") for s in per]
            ci = [0.0 if c != c else c for c in ci]
            (line,) = ax.plot(xs, mean, marker="o", label=name)
            lo = [a - c for a, c in zip(mean, ci, strict=True)]
            hi = [a + c for a, c in zip(mean, ci, strict=True)]
            ax.fill_between(xs, lo, hi, color=line.get_color(), alpha=0.2)
        ax.set_xlabel(AXIS_LABELS.get(plan.axis, plan.axis))
        ax.set_ylabel(label)
        ax.legend(fontsize=7)
        ax.set_title(f"{plan.experiment}, seeds {plan.seeds[0]}-{plan.seeds[-1]}")
        fig.tight_layout()
        p = out / f"{plan.experiment}_{m}.png"
        fig.savefig(p, dpi=120)
        plt.close(fig)
        written.append(p)
    return written


def write_all(
    plan: Plan, rows: list[dict[str, Any]], metrics: list[str], out: Path, command: str
) -> dict[str, Any]:
    """Write every file of `file_names(plan)` into `out` and return the JSON summary: an
    evaluation's (this module's summary, table and plots) or, for an experiment that trains,
    the training curves' (`curves`)."""
    name = plan.experiment
    if EXPERIMENTS[name].trains:
        summ = curves.summary(plan, rows)
        table, md = curves.csv_rows(rows), curves.markdown(plan, summ, command, rows)
        draw = curves.plot
    else:
        summ = summary(plan, rows, metrics)
        table, md, draw = csv_rows(rows, metrics), markdown(plan, summ, command, rows), plot
    write_csv(out / f"{name}.csv", table, PAIRED_COLUMNS)
    (out / f"{name}.md").write_text(md, "utf-8")
    (out / f"{name}.json").write_text(json.dumps(summ, indent=1) + "\n", "utf-8")
    draw(plan, summ, out)
    return summ
