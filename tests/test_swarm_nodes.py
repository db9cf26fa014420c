"""Every aircraft a node of its own, started by hand as docs/swarm.md shows: `skyfleet keys
issue`, `skyfleet sitl`, `skyfleet medium`, `skyfleet ground` and four `skyfleet node`s (n =
3f + 1 with f = 1), each a separate program that shares nothing with the others but the
network, the kits and the agreed start. No driver: what the run did is read from the
programs' own reports and ledger files."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from skyfleet.config import load_scenario
from skyfleet.swarm.vehicles import free_base_port

pytestmark = pytest.mark.slow  # ≈ 1 min a run: more than the default suite can spend

N, SEED, SPEEDUP, DURATION_S, DRAIN_S = 4, 5, 2, 15, 10
SET = ["--set", f"n_uav={N}"]


def _cli(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "skyfleet", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kw,
    )


def run_by_hand(
    d,
    kill: int | None = None,
    kill_after_s: float = 0.0,
    watch_s: float = 20.0,
    restart: bool = False,
    duration_s: float = DURATION_S,
    pause: tuple[int, float, float] | None = None,
) -> dict:
    """One run of the programs, as a user starts them (in the order docs/swarm.md gives).
    `kill`: that node is killed (SIGKILL) `kill_after_s` of sim time after the start, and
    whatever its vehicle does then is watched over its signed link for `watch_s` (sim);
    `restart`: then the node is started again with the same kit and ledger (`--resume`), and
    its report is the restarted program's. `pause` = (i, at, wall s): vehicle i's process is
    stopped (SIGSTOP) `at` s of sim time after the start and continued that many wall
    seconds later: its link falls silent."""
    kits = d / "kits"
    issued = subprocess.run(
        [sys.executable, "-m", "skyfleet", "keys", "issue", "--out", str(kits), *SET,
         "--seed", str(SEED)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert issued.returncode == 0, issued.stderr
    key = d / "vehicle.key"
    key.write_bytes(os.urandom(32))
    # the compiled kernels the nodes call, compiled and cached first (a fresh checkout would
    # otherwise compile them in every program at once while the start comes closer)
    warm = subprocess.run(
        [sys.executable, "-m", "skyfleet", "run", *SET, "--seed", str(SEED), "--slots", "2"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert warm.returncode == 0, warm.stderr
    base = free_base_port(N)
    mesh = free_base_port(N + 2, stride=1)
    sitl = _cli(
        "sitl", "--vehicles", str(N), *SET, "--seed", str(SEED), "--speedup", str(SPEEDUP),
        "--base-port", str(base), "--signing-key", str(key),
    )  # fmt: skip
    start = int(time.time()) + 25
    clock = ["--start", str(start), "--speedup", str(SPEEDUP), "--duration", str(duration_s)]
    common = [*SET, "--seed", str(SEED), *clock, "--drain", str(DRAIN_S), "--json"]
    medium = _cli(
        "medium", "--keys", str(kits / "medium"), "--listen", f"127.0.0.1:{mesh}", *common
    )
    ground = _cli("ground", "--keys", str(kits / "ground"), "--mesh", f"127.0.0.1:{mesh}", *common)

    def node_args(i: int) -> list[str]:
        return ["node", "--id", str(i), "--keys", str(kits / f"node-{i:02d}"),
                "--vehicle", f"udpout:127.0.0.1:{base + 10 * i}", "--vehicle-key", str(key),
                "--mesh", f"127.0.0.1:{mesh}", *common, "--ledger", str(d / f"node-{i:02d}.db"),
                "--scheme", "greedy"]  # fmt: skip

    nodes = [_cli(*node_args(i)) for i in range(N)]
    watched: list[str] = []
    try:
        if pause is not None:
            i, at_s, for_s = pause
            time.sleep(max(start + at_s / SPEEDUP - time.time(), 0.0))
            pid = _vehicle_pid(sitl.pid, i)
            os.kill(pid, signal.SIGSTOP)
            time.sleep(for_s)
            os.kill(pid, signal.SIGCONT)
        if kill is not None:
            time.sleep(max(start + kill_after_s / SPEEDUP - time.time(), 0.0))
            nodes[kill].kill()
            url = f"udpout:127.0.0.1:{base + 10 * kill}"
            watched = _watch_modes(url, key.read_bytes(), watch_s)
            if restart:
                nodes[kill] = _cli(*node_args(kill), "--resume")
        outs = [p.communicate(timeout=180) for p in [*nodes, medium, ground]]
    finally:
        for p in [*nodes, medium, ground]:
            p.kill()
        sitl.terminate()
        sitl.wait(20)
    alive = [i for i in range(N) if i != kill or restart]
    codes = [p.returncode for i, p in enumerate([*nodes, medium, ground]) if i in alive or i >= N]
    assert codes == [0] * len(codes), [o[1][-2000:] for o in outs]
    return {
        "dir": d,
        "nodes": [json.loads(outs[i][0]) for i in alive],
        "medium": json.loads(outs[N][0]),
        "ground": json.loads(outs[N + 1][0]),
        "modes": watched,
    }


def _vehicle_pid(root: int, i: int) -> int:
    """The process of vehicle i (`python -m sitl --instance i`) below `skyfleet sitl`."""
    rows = subprocess.run(["ps", "-eo", "pid=,ppid=,args="], capture_output=True, text=True)
    procs = [line.split(None, 2) for line in rows.stdout.splitlines()]
    below, found = {root}, True
    while found:  # every descendant of root
        found = False
        for pid, ppid, _ in procs:
            if int(ppid) in below and int(pid) not in below:
                below.add(int(pid))
                found = True
    for pid, _, args in procs:
        if int(pid) in below and f"--instance {i} " in args + " ":
            return int(pid)
    raise AssertionError(f"no vehicle {i} below {root}")


COPTER_MODES = {4: "guided", 5: "loiter", 6: "rtl", 9: "land"}
"""ArduCopter's custom_mode numbers of the modes a vehicle may be found in."""


def _watch_modes(url: str, key: bytes, seconds: float = 20.0) -> list[str]:
    """The flight modes a vehicle reports over its signed link for `seconds` of its time. The
    watcher sends no heartbeat (that would feed the vehicle's GCS watchdog): signed SYSTEM_TIMEs
    make it a peer, and the vehicle's own heartbeats say its mode."""
    from skyfleet.flight.mavlink_fleet import VehicleLink

    link = VehicleLink([url], 250, [key])
    seen: list[str] = []
    end = time.monotonic() + seconds / SPEEDUP
    last = 0.0
    try:
        while time.monotonic() < end:
            if time.monotonic() - last > 1.0:
                link.send(0, link.mav.system_time_encode(int(time.time() * 1e6), 0))
                last = time.monotonic()
            for _, m in link.receive():
                if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
                    mode = COPTER_MODES.get(m.custom_mode, str(m.custom_mode))
                    if not seen or seen[-1] != mode:
                        seen.append(mode)
            time.sleep(0.02)
    finally:
        link.close()
    return seen


@pytest.fixture(scope="module")
def by_hand(tmp_path_factory):
    return run_by_hand(tmp_path_factory.mktemp("nodes"))


def test_every_node_flies_its_own_vehicle_from_the_first_slot_at_the_setpoint_rate(by_hand):
    sc = load_scenario("baseline", [f"n_uav={N}"])
    for r in by_hand["nodes"]:
        assert r["first_slot"] == 0, r["node"]  # taken over before the agreed start
        assert r["slots"] == round(DURATION_S / sc.sim.slot_s)
        assert r["setpoint_hz"] >= 0.95 * sc.flight.setpoint_hz  # ≥ 10 Hz, in sim time
        assert r["vehicle_landed"] is True
        assert r["vehicle_faults"] == []
        assert r["dropped_frames"] == {}  # nothing forged on a clean run
        # the layout of seed 5 keeps the four farther apart than d_min; the closest neighbour
        # each heard says so (beacons, extrapolated)
        assert r["min_separation_m"] >= sc.flight.d_min_m


def test_the_ground_reaches_every_node_and_every_task_ends_in_an_outcome(by_hand):
    g, nodes = by_hand["ground"], by_hand["nodes"]
    assert g["tasks"] == sum(r["uploads"] for r in nodes) > 0
    assert g["unsent"] == g["unsent_past_deadline"]  # only tasks already lost go unsent
    for r in nodes:
        assert r["uploads"] == g["tasks_per_node"].get(str(r["node"]), 0)
        assert r["tasks"] == r["uploads"] and r["unsettled"] == 0
    m = by_hand["medium"]
    assert m["bound"] == N + 1  # every node and the ground, each by its first signed frame
    assert m["nodes_heard"] == N and m["refused"] == {}


def test_nodes_offload_to_and_serve_each_other(by_hand):
    nodes = by_hand["nodes"]
    offloaded = [(r["node"], o) for r in nodes for o in r["outcomes"] if o[4] != r["node"]]
    assert any(o[5] for _, o in offloaded)  # a peer's result came back correct
    served = {s[2] for r in nodes for s in r["spent"] if s[2] >= 0 and s[2] != r["node"]}
    assert len(served) >= 2  # at least two aircraft had a task computed by a peer
    spent = {(r["node"], s[2], s[3]) for r in nodes for s in r["spent"]}
    for node, o in offloaded:  # a correct result was computed by its provider, for it
        if o[5] and o[3] == o[4]:
            assert (o[4], node, o[0]) in spent


def test_every_ledger_verifies_and_all_end_on_one_head(by_hand):
    nodes = by_hand["nodes"]
    heads = {(r["ledger_head"]["height"], r["ledger_head"]["hash"]) for r in nodes}
    assert len(heads) == 1
    ((height, digest),) = heads
    sc = load_scenario("baseline", [f"n_uav={N}"])
    rounds = int(DURATION_S // sc.trust.block_interval_s)
    # one shard (4 nodes = 3f + 1 in range of each other): a block per round started, the
    # rounds at (r + 1) x block interval within the slots
    assert height + 1 == rounds == nodes[0]["consensus"]["chain_height"]
    assert all(r["ledger_blocks"] == rounds for r in nodes)
    for r in nodes:
        path = by_hand["dir"] / f"node-{r['node']:02d}.db"
        v = subprocess.run(
            [sys.executable, "-m", "skyfleet", "ledger", "verify", str(path), "--head",
             f"{height}:{digest}"],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert v.returncode == 0, v.stdout + v.stderr


def test_the_swarm_json_gathered_from_the_reports_counts_what_the_nodes_did(by_hand):
    """`swarm --nodes processes` prints `merge` of exactly these reports."""
    from skyfleet.swarm.composed import merge

    sc = load_scenario("baseline", [f"n_uav={N}"])
    nodes, g = by_hand["nodes"], by_hand["ground"]
    out = merge(sc, SEED, nodes, g, by_hand["medium"])
    assert out["tasks"] == g["tasks"] + g["unsent"]
    assert out["completed"] == sum(r["completed"] for r in nodes)
    assert out["tcr"] == out["completed"] / out["tasks"]
    assert (
        out["ledgers_agree"] and out["ledger_height"] == out["blocks"] == nodes[0]["ledger_blocks"]
    )
    assert out["setpoint_hz_min"] == min(r["setpoint_hz"] for r in nodes)
    assert out["min_separation_m"] == min(r["min_separation_m"] for r in nodes)
    offloaded = sum(o[4] != r["node"] for r in nodes for o in r["outcomes"])
    assert out["offloaded"] == offloaded


def test_a_node_killed_mid_run_leaves_its_vehicle_to_its_failsafe_and_the_others_carry_on(
    tmp_path,
):
    """kill -9 of node 3 six seconds into the run: its vehicle, no longer hearing its GCS,
    returns home by its own failsafe (FS_GCS_ENABLE = 1, after FS_GCS_TIMEOUT); the three
    others — still 2f + 1 of n = 4 — keep placing blocks and end on one head."""
    run = run_by_hand(tmp_path, kill=3, kill_after_s=6.0)
    assert "rtl" in run["modes"], run["modes"]
    nodes = run["nodes"]
    heads = {(r["ledger_head"]["height"], r["ledger_head"]["hash"]) for r in nodes}
    assert len(heads) == 1
    sc = load_scenario("baseline", [f"n_uav={N}"])
    assert next(iter(heads))[0] + 1 > 6.0 / sc.trust.block_interval_s  # blocks after the kill
    for r in nodes:
        assert r["vehicle_landed"] and r["tasks"] == r["uploads"]


def test_a_node_killed_and_restarted_with_its_kit_and_ledger_rejoins(tmp_path):
    """kill -9 of node 3 six seconds into a 50 s run; its vehicle goes home by its failsafe.
    The same `skyfleet node` command with `--resume` then takes the vehicle over again, replays
    its ledger file, pulls the blocks it missed from its peers, joins a later slot and takes
    part in consensus again: every ledger ends on one head, a block a round, and verifies."""
    duration = 50.0
    run = run_by_hand(tmp_path, kill=3, kill_after_s=6.0, watch_s=14.0, restart=True,
                      duration_s=duration)  # fmt: skip
    assert "rtl" in run["modes"], run["modes"]
    nodes = {r["node"]: r for r in run["nodes"]}
    back = nodes[3]
    sc = load_scenario("baseline", [f"n_uav={N}"])
    rounds = int(duration // sc.trust.block_interval_s)
    assert {(r["ledger_head"]["height"], r["ledger_head"]["hash"]) for r in nodes.values()} == {
        (rounds - 1, nodes[0]["ledger_head"]["hash"])
    }
    sync = back["ledger_sync"]
    assert sync["restored"] >= 2  # the blocks of its first 6 s (rounds at 2, 4 and 6 s)
    assert sync["from_peer"] > 0 and sync["from_consensus"] > 0
    assert back["first_slot"] > (6.0 + 14.0) / sc.sim.slot_s  # joined after it was back
    assert back["vehicle_faults"] == [] and back["vehicle_landed"]
    assert back["tasks"] == back["uploads"] > 0  # the ground reached it again
    head = f"{rounds - 1}:{nodes[0]['ledger_head']['hash']}"
    for i in range(N):
        path = str(tmp_path / f"node-{i:02d}.db")
        v = subprocess.run(
            [sys.executable, "-m", "skyfleet", "ledger", "verify", path, "--head", head],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert v.returncode == 0, v.stdout + v.stderr


def test_a_node_whose_vehicle_link_falls_silent_holds_then_lands_as_fly_does(tmp_path):
    """Vehicle 1's process is stopped for 3 wall seconds (6 s of its time at 2x) five seconds
    into the run: its node notices the lost link (`fly`'s rule: 1 s of silence on both
    clocks), holds, and once the link is back lands the vehicle and ends its flight; the
    other three fly on and keep placing blocks, on one head."""
    run = run_by_hand(tmp_path, pause=(1, 5.0, 3.0))
    nodes = {r["node"]: r for r in run["nodes"]}
    hit = nodes[1]
    assert [f["kind"] for f in hit["faults"]] == ["lost_link"], hit["faults"]
    assert 5.0 <= hit["faults"][0]["at_s"] <= 5.0 + 2 * SPEEDUP
    assert hit["end"] == "fault" and hit["vehicle_landed"]
    sc = load_scenario("baseline", [f"n_uav={N}"])
    rounds = int(DURATION_S // sc.trust.block_interval_s)
    others = [nodes[i] for i in (0, 2, 3)]
    for r in others:
        assert r["faults"] == [] and r["end"] == "done" and r["vehicle_landed"]
        assert r["setpoint_hz"] >= 0.95 * sc.flight.setpoint_hz
    heads = {(r["ledger_head"]["height"], r["ledger_head"]["hash"]) for r in others}
    assert len(heads) == 1 and next(iter(heads))[0] + 1 == rounds


def test_a_flood_from_outside_moves_nothing_that_counts_in_the_node_swarm(tmp_path):
    """`skyfleet swarm --nodes processes` with the outsider (tests/outsider.py) flooding every
    UDP port the run opens — the nodes' radios and vehicle links, the medium, the ground, the
    vehicles — from the first to the last: every task of the seed reaches a node and ends in an
    outcome, every ledger places a block a round and ends on one head, no vehicle obeys a
    stranger, and the flood is dropped where it arrives (a node's radio takes frames from the
    medium only; the medium binds no address without a member's signature)."""
    from outsider import finish, launch

    from skyfleet.brain.schemes import make_scheme
    from skyfleet.lacnet.env import LacnetEnv
    from skyfleet.lacnet.episode import run_episode

    sc = load_scenario("baseline", [f"n_uav={N}"])
    cmd = [sys.executable, "-m", "skyfleet", "swarm", "--nodes", "processes", *SET,
           "--seed", str(SEED), "--scheme", "greedy", "--duration", str(DURATION_S),
           "--speedup", str(SPEEDUP), "--ledger", str(tmp_path), "--json"]  # fmt: skip
    attack = launch()
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    finally:
        report = finish(attack)
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout)
    # the nodes' radios and vehicle links, the vehicles, the medium's source and one port a
    # node, the ground's radio
    assert len(report["ports"]) >= N + N + N + (1 + N) + 1 and report["sent"] > 1000
    slots = round(DURATION_S / sc.sim.slot_s)
    fast = run_episode(LacnetEnv(sc, seed=SEED), make_scheme("greedy"), SEED, slots=slots)
    assert out["tasks"] == fast["tasks"]
    assert out["ground"]["unsent"] == out["ground"]["unsent_past_deadline"]  # lost already
    rounds = int(DURATION_S // sc.trust.block_interval_s)
    assert out["ledgers_agree"] and out["blocks"] == out["ledger_height"] == rounds
    assert len({h["hash"] for h in out["ledger_heads"].values()}) == 1
    assert out["vehicle_faults"] == []  # the signed vehicles obeyed nobody else
    dropped = out["dropped_frames"]
    assert dropped["foreign_source"] > 0 and dropped["medium_unknown_endpoint"] > 0
    assert out["offloaded"] > 0 and out["setpoint_hz_min"] >= 0.95 * sc.flight.setpoint_hz
