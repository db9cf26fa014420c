"""`skyfleet run` end to end: JSON keys, determinism across processes, a Rerun file that
`rerun rrd verify` accepts."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

KEYS = {
    "delay_s",
    "energy_task_j",
    "energy_system_j",
    "tcr",
    "trust",
    "malicious_share",
    "slots",
    "wall_s",
    "nodes",
}


def _rerun_cli() -> str:
    exe = Path(sys.executable).with_name("rerun")
    return str(exe) if exe.exists() else (shutil.which("rerun") or "")


def test_run_json_and_record(cli, tmp_path):
    rrd = tmp_path / "x.rrd"
    r = cli(
        "run",
        "--scenario",
        "baseline",
        "--scheme",
        "greedy",
        "--chain",  # greedy does not use the chain: run it on the chain, as make_env does
        "--slots",
        "40",
        "--json",
        "--record",
        str(rrd),
    )
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert KEYS <= set(out)
    assert out["slots"] == 40
    assert out["tcr"] == pytest.approx(out["completed"] / out["tasks"], abs=1e-15)
    # the CLI runs what the Python API runs: the same seed, scheme and scenario in-process
    from skyfleet import make_env
    from skyfleet.brain.schemes import make_scheme
    from skyfleet.lacnet.episode import run_episode

    here = run_episode(make_env("baseline", seed=0, **{"sim.slots": 40}), make_scheme("greedy"), 0)
    assert (here["tasks"], here["completed"]) == (out["tasks"], out["completed"])
    assert here["tcr"] == pytest.approx(out["tcr"], abs=1e-15)
    assert len(out["nodes"]) == 20 and sum(n["malicious"] for n in out["nodes"]) == 2
    assert {"id", "malicious", "reputation"} <= set(out["nodes"][0])
    exe = _rerun_cli()
    if not exe:
        pytest.fail("the rerun CLI of rerun-sdk is not installed")
    v = subprocess.run([exe, "rrd", "verify", str(rrd)], capture_output=True, text=True)
    assert v.returncode == 0, v.stdout + v.stderr
    # the recording holds the entities the docs promise
    p = subprocess.run([exe, "rrd", "print", str(rrd)], capture_output=True, text=True)
    for entity in (
        "/world/devices",
        "/world/uav/0",
        "/world/offloads",
        "/timeline/reputation/uav_0",
        "/timeline/backlog_s/uav_19",
    ):
        assert entity in p.stdout, entity


def test_run_is_deterministic_across_processes(cli):
    a = json.loads(
        cli("run", "--scheme", "random", "--slots", "30", "--seed", "7", "--json").stdout
    )
    b = json.loads(
        cli("run", "--scheme", "random", "--slots", "30", "--seed", "7", "--json").stdout
    )
    c = json.loads(
        cli("run", "--scheme", "random", "--slots", "30", "--seed", "8", "--json").stdout
    )
    for d in (a, b, c):
        d.pop("wall_s")
    assert a == b and a != c


def test_human_summary_and_no_chain(cli):
    r = cli("run", "--scheme", "local", "--slots", "10", "--no-chain")
    assert r.returncode == 0, r.stderr
    assert "completion rate" in r.stdout and "chain off" in r.stdout
