"""`skyfleet experiment`: the t-interval and the paired differences, the jobs of each
experiment, the files and JSON it writes, equal numbers under 1 and 2 worker processes, and
one-line errors."""

import csv
import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from scipy import stats as scipy_stats

from skyfleet.cli import main as cli_main
from skyfleet.config import replace
from skyfleet.experiments import jobs as jobs_mod
from skyfleet.experiments import outputs
from skyfleet.experiments.jobs import FIRST_SEED, Job, plan_experiment, run_job, run_unit, units
from skyfleet.experiments.stats import mean_ci95, paired, paired_diff, summarise

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--set", "sim.slots=6", "--set", 'trust.engine="closed_form"', "--seeds", "2"]


def test_t_interval_matches_a_hand_computed_one():
    # x = 1, 2, 3, 4: mean 2.5, s = sqrt(5/3); t_{0.975, 3} = 3.182446305 (tables)
    mean, half, n = mean_ci95([1.0, 2.0, 3.0, 4.0])
    assert (mean, n) == (2.5, 4)
    assert half == pytest.approx(3.182446305 * math.sqrt(5.0 / 3.0) / 2.0, rel=1e-9)
    # two values: t_{0.975, 1} = 12.70620474
    assert mean_ci95([0.8, 0.9])[1] == pytest.approx(12.70620474 * math.sqrt(0.005) / math.sqrt(2))
    assert mean_ci95([None, 0.5, None]) == (0.5, None, 1)  # one seed: no interval
    assert mean_ci95([None]) == (None, None, 0)
    rows = [
        {"status": "ok", "value": None, "scheme": "a", "tcr": 0.5},
        {"status": "ok", "value": None, "scheme": "a", "tcr": 0.7},
        {"status": "skipped: x", "value": None, "scheme": "a", "tcr": 0.0},
    ]
    s = summarise(rows, ["tcr"], ("value", "scheme"))[(None, "a")]["tcr"]
    assert s["mean"] == pytest.approx(0.6) and s["n"] == 2


def test_paired_difference_matches_a_hand_computed_one():
    # pairs (1, 2), (2, 4), (3, 3): differences −1, −2, 0, mean −1, s = 1, n = 3
    d = paired_diff([(1.0, 2.0), (2.0, 4.0), (3.0, 3.0), (None, 1.0), (5.0, None)])
    half = scipy_stats.t.ppf(0.975, 2) * 1.0 / math.sqrt(3.0)
    assert (d["mean"], d["n"]) == (-1.0, 3) and d["ci95"] == pytest.approx(half, rel=1e-12)
    assert d["resolved"] is False  # −1 ± 2.48: the interval holds 0
    # differences 1.0, 1.1, 0.9: mean 1, s = 0.1, half-width t_{0.975,2} · 0.1 / √3 ≈ 0.248
    d = paired_diff([(2.0, 1.0), (2.1, 1.0), (1.9, 1.0)])
    assert d["mean"] == pytest.approx(1.0) and d["resolved"] is True
    assert d["ci95"] == pytest.approx(scipy_stats.t.ppf(0.975, 2) * 0.1 / math.sqrt(3.0))
    assert paired_diff([(1.0, 0.5)]) == {"mean": 0.5, "ci95": None, "n": 1, "resolved": None}
    rows = [
        {"status": "ok", "value": 1, "scheme": "ref", "seed": 1, "tcr": 0.9},
        {"status": "ok", "value": 1, "scheme": "ref", "seed": 2, "tcr": 0.8},
        {"status": "ok", "value": 1, "scheme": "x", "seed": 1, "tcr": 0.5},
        {"status": "ok", "value": 1, "scheme": "x", "seed": 2, "tcr": 0.7},
        {"status": "ok", "value": 1, "scheme": "x", "seed": 3, "tcr": 0.0},  # no ref at seed 3
        {"status": "ok", "value": 2, "scheme": "x", "seed": 1, "tcr": 0.1},  # no ref at point 2
        {"status": "skipped: y", "value": 1, "scheme": "y", "seed": 1, "tcr": 0.0},
    ]
    got = paired(rows, ["tcr"], ("value",), "ref")
    assert list(got) == [(1,)] and list(got[(1,)]) == ["x"]
    assert got[(1,)]["x"]["tcr"]["mean"] == pytest.approx(0.25) and got[(1,)]["x"]["tcr"]["n"] == 2


def test_plans_of_each_experiment():
    p = plan_experiment("compare", schemes=["greedy", "no-agentic"], seeds=3, quick=True)
    assert len(p.jobs) == 6 and p.seeds == [FIRST_SEED, FIRST_SEED + 1, FIRST_SEED + 2]
    by = {j.scheme: j.scenario for j in p.jobs}
    assert by["greedy"].trust.enabled is False  # trust-agnostic: run without the chain
    assert by["no-agentic"].trust.enabled is True
    assert by["no-agentic"].trust.engine == "closed_form" and by["greedy"].sim.slots == 1000
    a = plan_experiment("sweep-agents", schemes=["local"], seeds=1)
    assert a.values == [5, 10, 15, 20, 25] and [j.scenario.n_uav for j in a.jobs] == a.values
    d = plan_experiment("sweep-density", scenario="high_threat", schemes=["local"], seeds=1)
    t = [j.scenario.tasks for j in d.jobs]
    assert [x.density_min_cycles_per_bit for x in t] == [500, 1000, 1500, 2000, 2500]
    assert all(x.density_min_cycles_per_bit == x.density_max_cycles_per_bit for x in t)
    assert d.scenario == "high_threat"  # the axis applies to the given scenario
    r = plan_experiment("sweep-arrival", schemes=["local"], seeds=1)
    assert [j.scenario.tasks.arrival_rate for j in r.jobs] == [0.1, 0.3, 0.5, 0.7, 0.9]


def test_a_policy_that_does_not_fit_a_point_is_skipped_not_fatal():
    # the bundled policy flies any N (no agent id), not another number of neighbour slots
    sc = plan_experiment("sweep-agents", schemes=["skychain"], seeds=1).jobs[0].scenario
    assert (
        run_job(Job(0, "skychain", replace(sc, **{"sim.slots": 2}), 1, 5, "bundled"))["status"]
        == "ok"
    )
    other_k = replace(sc, **{"sim.slots": 2, "comms.neighbor_slots": 5})
    row = run_job(Job(0, "skychain", other_k, 1, 5, "bundled"))
    assert row["status"].startswith("skipped:") and "neighbour slots 6" in row["status"]


def _short(plan_jobs, slots=40, **sets):
    return [
        dataclasses.replace(j, scenario=replace(j.scenario, **{"sim.slots": slots, **sets}))
        for j in plan_jobs
    ]


def test_seeds_of_a_batchable_scheme_run_as_one_batched_env_with_the_single_episodes_rows():
    schemes = ["greedy", "gto", "drl-nobc", "no-agentic", "skychain"]
    jobs = _short(plan_experiment("compare", schemes=schemes, seeds=3, quick=True).jobs)
    # greedy, no-agentic and the trained actors act on batches (the last two with the
    # closed-form chain of --quick); gto keeps per-episode stats: it runs alone
    assert [j.scenario.trust.enabled for j in jobs[9::3]] == [True, True]
    assert units(jobs) == [[0, 1, 2], [3], [4], [5], [6, 7, 8], [9, 10, 11], [12, 13, 14]]
    for unit in ([0, 1, 2], [6, 7, 8], [9, 10, 11], [12, 13, 14]):
        batched = run_unit([jobs[i] for i in unit])
        for i, row in zip(unit, batched, strict=True):
            alone = run_job(jobs[i])
            assert row.keys() == alone.keys() and row["status"] == "ok"
            for k, want in alone.items():
                if isinstance(want, float):
                    # the batched env adds the metrics per env in one pass (not pairwise)
                    assert row[k] == pytest.approx(want, rel=1e-12, abs=1e-300), k
                else:
                    assert row[k] == want, k
    assert all(row["tasks"] > 0 for row in batched)


def test_units_break_at_a_gap_in_the_seeds_another_point_and_the_cap(monkeypatch):
    jobs = _short(plan_experiment("sweep-arrival", schemes=["local"], seeds=3, quick=True).jobs)
    assert units(jobs) == [[0, 1, 2], [3, 4, 5], [6, 7, 8], [9, 10, 11], [12, 13, 14]]
    assert units([jobs[0], jobs[2], jobs[1]]) == [[0], [1], [2]]
    monkeypatch.setattr(jobs_mod, "BATCH_ENVS", 2)
    assert units(jobs[:3]) == [[0, 1], [2]]


def test_a_batched_unit_whose_policy_does_not_fit_skips_every_seed():
    jobs = plan_experiment("compare", schemes=["skychain"], seeds=2, quick=True).jobs
    jobs = _short(jobs, 2, **{"trust.enabled": False, "comms.neighbor_slots": 5})
    assert units(jobs) == [[0, 1]]
    rows = run_unit(jobs)
    assert [r["seed"] for r in rows] == [FIRST_SEED, FIRST_SEED + 1]
    assert all(
        r["status"].startswith("skipped:") and "neighbour slots 6" in r["status"] for r in rows
    )


def test_sweep_files_table_and_plots(tmp_path):
    plan = plan_experiment("sweep-arrival", schemes=["local", "greedy"], seeds=2)
    rows = []
    for j in plan.jobs:  # made-up numbers: the outputs, not the episodes, are under test
        x = float(j.value) + (0.1 if j.scheme == "greedy" else 0.0) + 0.01 * j.seed
        rows.append(
            {
                "scheme": j.scheme,
                "value": j.value,
                "seed": j.seed,
                "engine": "none",
                "status": "ok",
                "delay_s": x,
                "energy_task_j": 2 * x,
                "tcr": 1 - x / 2,
                "trust": None if j.scheme == "local" else 0.9,
            }
        )
    rows[-1] = {**rows[-1], "status": "skipped: made up"}  # greedy at 0.9, seed 2
    metrics = ["delay_s", "energy_task_j", "tcr", "trust"]
    summ = outputs.write_all(plan, rows, metrics, tmp_path, "skyfleet experiment sweep-arrival")
    for name in outputs.file_names(plan):
        assert (tmp_path / name).stat().st_size > 0, name
    assert (tmp_path / "sweep-arrival_tcr.png").read_bytes()[:4] == b"\x89PNG"
    pt = summ["points"][0]
    assert pt["value"] == 0.1
    assert pt["schemes"]["greedy"]["delay_s"]["mean"] == pytest.approx(0.2 + 0.015)
    assert pt["schemes"]["local"]["trust"] == {"mean": None, "ci95": None}
    md = (tmp_path / "sweep-arrival.md").read_text()
    assert "| 0.1 | greedy | none | 0.215 ± " in md
    assert "No skychain row: no paired differences." in md and pt["paired"] is None
    assert summ["skipped"] == [{"scheme": "greedy", "value": 0.9}]
    assert "- greedy at 0.9: skipped: made up" in md
    last = summ["points"][-1]["schemes"]["greedy"]["tcr"]
    assert last["mean"] == pytest.approx(1 - (0.9 + 0.1 + 0.01) / 2) and last["ci95"] is None
    lines = (tmp_path / "sweep-arrival.csv").read_text().splitlines()
    assert len(lines) == 1 + len(plan.jobs)


def _json_run(tmp_path, capsys, *extra):
    rc = cli_main(["experiment", "compare", "--schemes", "local,gto", *TINY, *extra, "--json"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    return json.loads(cap.out), cap.err


def test_compare_json_is_equal_across_reruns_and_worker_counts(tmp_path, capsys):
    one, err = _json_run(tmp_path, capsys, "--workers", "1", "--out", str(tmp_path / "a"))
    two, _ = _json_run(tmp_path, capsys, "--workers", "2", "--out", str(tmp_path / "b"))
    assert one == two
    assert set(one["schemes"]) == {"local", "gto"}
    tcr = one["schemes"]["gto"]["tcr"]
    assert set(tcr) == {"mean", "ci95"} and 0 <= tcr["mean"] <= 1 and tcr["ci95"] >= 0
    assert "wall_s" not in one["schemes"]["gto"]
    assert {"delay_s", "energy_task_j", "malicious_share", "trust"} <= set(one["schemes"]["gto"])
    assert err.count("\n") == 4 and "[4/4]" in err  # one progress line per job
    csv_lines = (tmp_path / "a" / "compare.csv").read_text().splitlines()
    assert len(csv_lines) == 5 and "stats_cap_hits" in csv_lines[0]


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--schemes", "greedy,nope"], "scheme 'nope'"),
        (["--seeds", "0"], "--seeds = '0'"),
        (["--address", "127.0.0.1:6379"], "--address: only with --executor ray"),
        (["--executor", "ray", "--address", "nowhere"], "expected HOST:PORT"),
        (["--executor", "dask"], "--executor = 'dask'"),
        (["--schemes", "drl-nobc", "--policy", "drl-nobc=nowhere.npz"], "nowhere.npz"),
        (["--policy", "greedy=x.npz"], "takes no trained weights"),
        (["--policy", "skychain"], "expected SCHEME=PATH"),
        (["--scenario", "nowhere"], "nowhere"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(argv, needle, tmp_path, capsys):
    rc = cli_main(["experiment", "compare", *argv, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and needle in err and err.count("\n") == 1, err
    assert not (tmp_path / "o").exists()


def test_executor_ray_without_ray_installed_is_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` now fails as if not installed
    rc = cli_main(["experiment", "compare", "--executor", "ray", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and "ray is not installed" in err and '".[ray]"' in err
    assert err.count("\n") == 1 and not (tmp_path / "o").exists()


def test_out_must_be_a_directory_and_results_are_not_overwritten(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("keep")
    assert cli_main(["experiment", "compare", "--out", str(f)]) == 2
    assert "not a directory" in capsys.readouterr().err and f.read_text() == "keep"
    d = tmp_path / "d"
    d.mkdir()
    (d / "compare.md").write_text("keep")
    assert cli_main(["experiment", "compare", "--out", str(d)]) == 2
    assert "compare.md exists (give --force" in capsys.readouterr().err
    assert (d / "compare.md").read_text() == "keep" and not (d / "compare.csv").exists()
    with pytest.raises(SystemExit) as e:
        cli_main(["experiment", "nope"])
    assert e.value.code == 2


def test_learned_and_learning_jobs_run_on_the_numpy_runtime_without_torch():
    code = (
        "import sys\n"
        "from skyfleet.config import replace\n"
        "from skyfleet.experiments import plan_experiment, run_job\n"
        "p = plan_experiment('compare', schemes=['skychain'], seeds=1, quick=True)\n"
        "j = p.jobs[0]\n"
        "j = type(j)(0, j.scheme, replace(j.scenario, **{'sim.slots': 2}), 1, None, j.policy)\n"
        "assert run_job(j)['status'] == 'ok'\n"
        "f = plan_experiment('compare', schemes=['flao'], seeds=1, overrides=['sim.slots=12'])\n"
        "assert run_job(f.jobs[0])['stats_rounds'] == 1\n"  # flao learns in numpy alone
        "print('torch' in sys.modules)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False"


def _made_up_rows(plan, skip=()):
    """Rows of made-up numbers for a plan's jobs; (scheme, value, seed) in `skip` did not run."""
    rows = []
    for j in plan.jobs:
        x = (0.0 if j.value is None else float(j.value)) + 0.01 * j.seed**2 + 0.1 * len(j.scheme)
        row = {"scheme": j.scheme, "value": j.value, "seed": j.seed, "engine": "none"}
        row["status"] = "skipped: made up" if (j.scheme, j.value, j.seed) in skip else "ok"
        rows.append({**row, "tcr": 1 - x / 4, "delay_s": x, "c5_met_share": x / 8})
    return rows


def test_sweep_and_ablation_pair_skychain_within_each_point(tmp_path):
    plan = plan_experiment("sweep-arrival", schemes=["local", "skychain"], seeds=3, quick=True)
    skip = {("skychain", 0.3, 2), *(("skychain", 0.5, s) for s in (1, 2, 3))}
    rows = _made_up_rows(plan, skip)
    metrics = ["delay_s", "tcr", "c5_met_share"]
    summ = outputs.summary(plan, rows, metrics)
    by = {(r["scheme"], r["value"], r["seed"]): r for r in rows}
    first, second, third = summ["points"][:3]
    d = first["paired"]["schemes"]["local"]["tcr"]
    want = [by["skychain", 0.1, s]["tcr"] - by["local", 0.1, s]["tcr"] for s in (1, 2, 3)]
    assert d["mean"] == pytest.approx(sum(want) / 3) and d["n"] == 3
    assert second["paired"]["schemes"]["local"]["delay_s"]["n"] == 2  # skychain missed seed 2
    assert third["paired"] is None  # no skychain row at λ = 0.5
    assert list(first["paired"]["schemes"]) == ["local"]
    md = outputs.markdown(plan, summ, "cmd", rows)
    assert "| 0.5 | no skychain row |" in md and "c5_met_share" in md
    col = {r["seed"]: r["skychain_minus_tcr"] for r in outputs.csv_rows(rows, metrics)[:3]}
    assert col == pytest.approx(dict(zip((1, 2, 3), want, strict=True)))
    abl = plan_experiment("ablation", seeds=2, quick=True)
    summ = outputs.summary(abl, _made_up_rows(abl), metrics)
    assert set(summ["paired"]["schemes"]) == set(abl.schemes) - {"skychain"}
    assert "Paired differences, skychain − scheme" in outputs.markdown(abl, summ, "c", [])
    # the made-up TCRs differ by the names' lengths alone (no spread over the seeds): every
    # difference is resolved but no-chain's, as long a name as skychain's (difference 0)
    got = {x["scheme"]: x["tcr_paired_resolved"] for x in summ["severity"]}
    assert got == {
        "no-chain": False,
        "no-trust-reward": True,
        "no-hybrid": True,
        "no-agentic": True,
    }
    assert "; paired: resolved)" in "\n".join(outputs.severity_lines(summ))


def test_compare_pairs_skychain_with_each_scheme_seed_by_seed_and_reports_c5(tmp_path, capsys):
    out = tmp_path / "c"
    argv = ["experiment", "compare", "--schemes", "local,greedy,skychain"]
    argv += ["--policy", "skychain=bundled", "--set", "sim.slots=8", "--seeds", "3"]
    argv += ["--set", 'trust.engine="closed_form"', "--out", str(out), "--json"]
    assert cli_main(argv) == 0
    summ = json.loads(capsys.readouterr().out)
    with (out / "compare.csv").open() as f:
        rows = list(csv.DictReader(f))
    by = {(r["scheme"], int(r["seed"])): r for r in rows}
    for name in ("local", "greedy"):
        for m in ("tcr", "delay_s", "energy_task_j", "malicious_share", "c5_met_share"):
            diffs = [float(by["skychain", s][m]) - float(by[name, s][m]) for s in (1, 2, 3)]
            mean = sum(diffs) / 3
            sd = math.sqrt(sum((x - mean) ** 2 for x in diffs) / 2)
            half = scipy_stats.t.ppf(0.975, 2) * sd / math.sqrt(3)
            got = summ["paired"]["schemes"][name][m]
            assert got["n"] == 3 and got["mean"] == pytest.approx(mean, abs=1e-12), (name, m)
            assert got["ci95"] == pytest.approx(half, abs=1e-12)
            assert got["resolved"] is (abs(mean) > got["ci95"])
            col = [float(by[name, s][f"skychain_minus_{m}"]) for s in (1, 2, 3)]
            assert col == pytest.approx(diffs, abs=1e-12)
    assert by["skychain", 1]["skychain_minus_tcr"] == ""
    assert list(rows[0])[-6:] == list(outputs.PAIRED_COLUMNS)
    c5 = summ["schemes"]["local"]["c5_met_share"]
    assert 0 <= c5["mean"] <= 1 and "c5_min_requester_tcr" in summ["schemes"]["skychain"]
    md = (out / "compare.md").read_text()
    assert "c5_met_share | c5_min_requester_tcr |" in md
    assert "| local | 3 | " in md and "| skychain | 3 |" not in md
