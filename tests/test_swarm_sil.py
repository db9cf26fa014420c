"""The SIL swarm end to end: sitl vehicles over MAVLink, agents over the signed dialect through
the medium — against the fast path on the same scenario and seed, and from the CLI."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink
from sitl_helpers import connect, recv

from skyfleet.brain.schemes import make_scheme
from skyfleet.config import load_scenario
from skyfleet.lacnet.env import LacnetEnv
from skyfleet.lacnet.episode import run_episode
from skyfleet.record import RecordSpec
from skyfleet.swarm.driver import Swarm, SwarmSpec
from skyfleet.trust.ledger import Ledger

SETS = ["n_uav=4", "trust.enabled=false"]


@pytest.fixture(scope="module")
def short_run():
    sc = load_scenario("baseline", SETS)
    swarm = Swarm(SwarmSpec(sc, 3, 30.0, make_scheme("greedy")))
    out = swarm.run()
    fast = run_episode(LacnetEnv(sc, seed=3), make_scheme("greedy"), 3, slots=12)
    return sc, swarm, out, fast


def test_same_tasks_and_close_to_the_fast_path(short_run) -> None:
    sc, swarm, out, fast = short_run
    assert out["slots"] == 12
    # the ground devices release the fast path's task stream: the same tasks, every one settled
    assert out["tasks"] == fast["tasks"] > 0
    # same policy on the same situation: TCR within 10 points on a 30 s run (docs/swarm.md)
    assert abs(out["tcr"] - fast["tcr"]) < 0.10, (out["tcr"], fast["tcr"])
    assert abs(out["offload_share"] - fast["offload_share"]) < 0.15


def test_flight_and_link_requirements(short_run) -> None:
    sc, swarm, out, _ = short_run
    assert out["setpoint_hz_min"] >= 10.0 - 1e-9
    assert out["min_separation_m"] >= sc.flight.d_min_m - 1.0
    gate = {k: v for k, v in out["dropped_frames"].items() if not k.startswith("medium_")}
    assert sum(gate.values()) == 0, gate  # every agent frame was genuine and in order
    assert out["invalid_actions"] == 0


def test_cli_json_and_recording(tmp_path) -> None:
    rrd = tmp_path / "swarm.rrd"
    r = subprocess.run(
        [sys.executable, "-m", "skyfleet", "swarm", "--vehicles", "4", "--duration", "10",
         "--set", "trust.enabled=false", "--seed", "2", "--record", str(rrd), "--json"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    for key in ("tcr", "delay_s", "malicious_share", "dropped_frames", "min_separation_m",
                "setpoint_hz_min", "nodes"):  # fmt: skip
        assert key in out
    assert len(out["nodes"]) == 4
    rerun = os.path.join(os.path.dirname(sys.executable), "rerun")
    v = subprocess.run([rerun, "rrd", "verify", str(rrd)], capture_output=True, text=True)
    assert v.returncode == 0, v.stderr
    text = subprocess.run([rerun, "rrd", "print", str(rrd)], capture_output=True, text=True)
    for entity in ("/world/uav/3", "/timeline/reputation/uav_3", "/timeline/dropped_frames/replay"):
        assert entity in text.stdout, entity


def test_every_node_keeps_its_own_ledger_and_the_honest_ones_agree(tmp_path) -> None:
    """The real chain engine run by the agents, 5 aircraft with one Byzantine (a double voter
    that serves forged entries): each node's ledger file verifies with `skyfleet ledger
    verify`, and every node that is not Byzantine ends on the same head."""
    sc = load_scenario("baseline", ["n_uav=5", "adversary.byzantine_fraction=0.2"])
    rrd = tmp_path / "chain.rrd"
    spec = SwarmSpec(
        sc, 2, 30.0, make_scheme("greedy"), record=RecordSpec(str(rrd)), ledger_dir=str(tmp_path)
    )
    out = Swarm(spec).run()
    byz = [n["id"] for n in out["nodes"] if n["role"] == "byzantine"]
    assert len(byz) == 1
    heads = out["ledger_heads"]
    assert sorted(heads) == [str(i) for i in range(5)]
    assert out["ledger_height"] == out["blocks"] > 0
    assert out["ledgers_agree"]
    assert len({h["hash"] for i, h in heads.items() if int(i) not in byz}) == 1
    # the nodes ran consensus themselves: their own PBFT messages, their own ORDER votes
    assert out["consensus"] == "agents" and out["consensus_msgs"] > 10 * out["blocks"]
    assert out["ledger_sync"]["from_consensus"] > 0
    for i in range(5):
        r = subprocess.run(
            [sys.executable, "-m", "skyfleet", "ledger", "verify", str(tmp_path / f"node-0{i}.db")],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert r.returncode == 0 and ": ok:" in r.stdout, (i, r.stdout, r.stderr)
        assert f"{out['blocks']} blocks verified" in r.stdout
    rerun = os.path.join(os.path.dirname(sys.executable), "rerun")
    text = subprocess.run([rerun, "rrd", "print", str(rrd)], capture_output=True, text=True)
    for entity in ("/world/shards/0", "/world/primaries", "/timeline/chain/blocks",
                   "/timeline/ledger_height/uav_4"):  # fmt: skip
        assert entity in text.stdout, entity


@pytest.mark.parametrize(
    "args,fragment",
    [
        (["--duration", "-3"], "--duration = '-3': expected a positive number"),
        (["--vehicles", "x"], "--vehicles = 'x': expected a positive integer"),
        (["--record", "out.txt"], "--record = 'out.txt': expected a file name ending in .rrd"),
        (["--scheme", "nope"], "--scheme = 'nope'"),
        (["--ledger", "l", "--set", "trust.enabled=false"], "--ledger needs the chain on"),
        (
            ["--connect", "nowhere"],
            "--connect: vehicle address 'nowhere': expected HOST:PORT with a port in 1..65535",
        ),
        (
            ["--connect", "127.0.0.1:1,127.0.0.1:2", "--vehicles", "4"],
            "2 vehicles given, --vehicles = 4",
        ),
    ],
)
def test_bad_input_is_one_line(cli, args, fragment) -> None:
    r = cli("swarm", *args)
    assert r.returncode == 2
    assert fragment in r.stderr and len(r.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize(
    "sig,rc,nodes",
    [
        (signal.SIGTERM, 130, False),
        (signal.SIGKILL, -9, False),
        pytest.param(signal.SIGKILL, -9, True, marks=pytest.mark.slow),  # ≈ 10 s more
    ],
)
def test_a_stopped_swarm_leaves_no_vehicle_and_consistent_ledgers(tmp_path, sig, rc, nodes):
    """SIGTERM unwinds the swarm (exit 130); even a kill -9 leaves no vehicle (and, with
    `--nodes processes`, no node, medium or ground program) running: they die with it. Either
    way every node's ledger verifies: each block is one transaction."""
    extra = ["--nodes", "processes"] if nodes else []
    p = subprocess.Popen(
        [sys.executable, "-m", "skyfleet", "swarm", "--vehicles", "4", "--duration", "600",
         "--speedup", "2", "--ledger", str(tmp_path), "--progress", *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    want = 4 + 4 + 2 if nodes else 4  # the vehicles; the nodes, the medium and the ground
    try:
        kids: list[int] = []
        deadline = time.monotonic() + 150.0  # vehicles up (slow under load), swarm flying
        while len(kids) < want and time.monotonic() < deadline and p.poll() is None:
            time.sleep(0.5)
            kids = _children(p.pid)
        if nodes:  # every node has opened its ledger (before it takes its vehicle over)
            while len(list(tmp_path.glob("node-*.db"))) < 4 and time.monotonic() < deadline:
                time.sleep(0.5)
        else:
            time.sleep(8.0)  # a few blocks reach the ledgers
        kids = _children(p.pid)
        assert len(kids) >= want, kids
        p.send_signal(sig)
        p.wait(timeout=30)
        assert p.returncode == rc
        gone = time.monotonic() + 10.0
        while [k for k in kids if os.path.exists(f"/proc/{k}")] and time.monotonic() < gone:
            time.sleep(0.2)
        assert not [k for k in kids if os.path.exists(f"/proc/{k}")], "children left running"
    finally:
        if p.poll() is None:
            p.kill()
    files = sorted(tmp_path.glob("node-*.db"))
    assert len(files) == 4
    for f in files:
        led = Ledger.open(str(f))
        assert led.verify().ok, f
        # lockstep: it held blocks when it was stopped; the nodes were stopped before their
        # start, with their ledgers open and empty
        assert led.head_height >= (-1 if nodes else 0)


def _children(pid: int) -> list[int]:
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True)
    return [int(x) for x in out.stdout.split()]


@pytest.mark.slow
def test_twenty_vehicles_for_300_s_match_the_fast_path(tmp_path) -> None:
    """The issue's run: 20 vehicles, the bundled policy, 300 s, the real SS-PBFT engine with
    every node's ledger kept; TCR and malicious share within 5 points of the fast path over
    the same simulated time, every honest ledger verified and on one head, every vehicle
    recorded."""
    sc = load_scenario("baseline")
    rrd = tmp_path / "swarm.rrd"
    ledgers = tmp_path / "ledgers"
    out = Swarm(
        SwarmSpec(
            sc,
            1,
            300.0,
            make_scheme("skychain", policy="bundled"),
            record=RecordSpec(str(rrd)),
            ledger_dir=str(ledgers),
        )
    ).run()
    fast = run_episode(
        LacnetEnv(sc, seed=1), make_scheme("skychain", policy="bundled"), 1, slots=120
    )
    assert abs(out["tcr"] - fast["tcr"]) < 0.05, (out["tcr"], fast["tcr"])
    assert abs(out["malicious_share"] - fast["malicious_share"]) < 0.05
    assert out["setpoint_hz_min"] >= 10.0 - 1e-9
    assert out["min_separation_m"] >= sc.flight.d_min_m - 1.0
    assert out["ledgers_agree"] and out["ledger_height"] == out["blocks"] > 0
    byz = {n["id"] for n in out["nodes"] if n["role"] == "byzantine"}
    for i in range(20):
        if i not in byz:
            led = Ledger.open(str(ledgers / f"node-{i:02d}.db"))
            assert led.verify().ok and led.head_hash.hex() == out["ledger_heads"][str(i)]["hash"]
    assert len({out["ledger_heads"][str(i)]["hash"] for i in range(20) if i not in byz}) == 1
    rerun = os.path.join(os.path.dirname(sys.executable), "rerun")
    v = subprocess.run([rerun, "rrd", "verify", str(rrd)], capture_output=True, text=True)
    assert v.returncode == 0, v.stderr
    text = subprocess.run([rerun, "rrd", "print", str(rrd)], capture_output=True, text=True)
    for i in range(20):  # every trajectory and reputation timeline is in the file
        assert f"/world/uav/{i}" in text.stdout and f"/timeline/reputation/uav_{i}" in text.stdout


def test_a_px4_swarm_flies_in_offboard() -> None:
    """The same swarm on vehicles with PX4's mode encoding: the fleet detects PX4 from each
    HEARTBEAT, takes the hovering vehicles over in OFFBOARD and streams at 10 Hz; the tasks
    are the fast path's, as with ArduCopter vehicles."""
    sc = load_scenario("baseline", SETS)
    swarm = Swarm(SwarmSpec(sc, 3, 10.0, make_scheme("greedy"), autopilot="px4"))
    out = swarm.run()
    assert swarm.fleet.autopilot == ["px4"] * 4
    assert out["setpoint_hz_min"] >= 10.0 - 1e-9
    fast = run_episode(LacnetEnv(sc, seed=3), make_scheme("greedy"), 3, slots=4)
    assert out["tasks"] == fast["tasks"]


def test_a_ledger_directory_is_never_overwritten(cli, tmp_path) -> None:
    old = tmp_path / "node-00.db"
    old.write_bytes(b"an earlier run")
    r = cli("swarm", "--vehicles", "4", "--ledger", str(tmp_path))
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert "holds node-00.db already (a ledger is never overwritten)" in r.stderr
    assert old.read_bytes() == b"an earlier run"


@pytest.mark.slow  # ≈ 22 s of real time (vehicles at 5x): the default suite's 10 minutes
def test_connect_flies_vehicles_that_are_already_running(tmp_path) -> None:
    """`--connect`: the swarm takes over four running sitl vehicles (at 5 x wall time, their
    own clocks) instead of starting its own, runs its slots on wall time x 5, and at the end
    lands every one of them and waits for the disarm."""
    base = 23650
    sitl = subprocess.Popen(
        [sys.executable, "-m", "skyfleet", "sitl", "--vehicles", "4", "--seed", "1",
         "--base-port", str(base), "--speedup", "5"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert sitl.stdout is not None
        lines = [sitl.stdout.readline() for _ in range(4)]
        assert all(x.startswith("vehicle ") for x in lines), lines
        urls = tuple(f"udpout:127.0.0.1:{base + 10 * i}" for i in range(4))
        sc = load_scenario("baseline", ["n_uav=4", "trust.enabled=false"])
        spec = SwarmSpec(sc, 1, 15.0, make_scheme("greedy"), connect=urls, speedup=5.0)
        out = Swarm(spec).run()
        # vehicles it did not start are left landed and disarmed, not hovering in GUIDED
        assert out["vehicles_landed"] is True
        for i in range(4):
            conn = connect(base + 10 * i, source_system=200)
            hb = recv(conn, "HEARTBEAT", 3.0, cond=lambda m: m.autopilot != 8)
            ext = recv(conn, "EXTENDED_SYS_STATE", 3.0)
            conn.close()
            assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            assert ext.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    finally:
        sitl.send_signal(signal.SIGTERM)
        sitl.wait(timeout=30)
    assert out["slots"] == 6 and out["tasks"] > 0
    assert out["min_separation_m"] >= sc.flight.d_min_m - 1.0
    # on wall time the stream is what the loop sustains (10 Hz on a machine that keeps up;
    # docs/swarm.md), so only that it reached every vehicle is checked here
    assert out["setpoint_hz_min"] > 0
    assert out["wall_s"] >= 15.0 / 5.0 - 0.5  # sim time ran at the vehicles' rate, 5 x wall
