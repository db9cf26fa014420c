"""The node swarm across hosts: each aircraft's node and its vehicle in a Linux network
namespace of its own, the medium and the ground gateway in another, joined by a bridge — so no
program can reach another through a loopback address, and a node knows nothing of the others
but the medium's address. Needs root (namespaces, veth, a bridge); skipped with the reason
where they cannot be made."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from skyfleet.config import load_scenario
from skyfleet.lacnet.world import World
from skyfleet.swarm.vehicles import vehicle_argv

pytestmark = pytest.mark.slow

N, SEED, SPEEDUP, DURATION_S, DRAIN_S = 4, 5, 2, 15, 10
SET = ["--set", f"n_uav={N}"]
NET = "10.77.0"
MEDIUM = f"{NET}.254"
PORT = 14600
VEHICLE_PORT = 14550


def _ip(*args: str, ns: str | None = None) -> subprocess.CompletedProcess:
    cmd = ["ip", *args] if ns is None else ["ip", "netns", "exec", ns, "ip", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=30)


class Hosts:
    """Namespaces on one bridge: host h gets address NET.h (the medium's host 254)."""

    def __init__(self, tag: str) -> None:
        self.tag = tag
        self.bridge = f"skb{tag}"
        self.spaces: list[str] = []

    def make(self, names_hosts: list[tuple[str, int]]) -> None:
        r = _ip("link", "add", self.bridge, "type", "bridge")
        if r.returncode != 0:
            pytest.skip(f"cannot make a bridge here: {r.stderr.strip()}")
        _ip("link", "set", self.bridge, "up")
        for name, host in names_hosts:
            ns = f"sk{self.tag}{name}"
            r = _ip("netns", "add", ns)
            if r.returncode != 0:
                pytest.skip(f"cannot make a network namespace here: {r.stderr.strip()}")
            self.spaces.append(ns)
            a, b = f"v{self.tag}{host}a", f"v{self.tag}{host}b"
            for step in (
                ("link", "add", a, "type", "veth", "peer", "name", b),
                ("link", "set", a, "master", self.bridge),
                ("link", "set", a, "up"),
                ("link", "set", b, "netns", ns),
            ):
                r = _ip(*step)
                assert r.returncode == 0, (step, r.stderr)
            for step in (
                ("addr", "add", f"{NET}.{host}/24", "dev", b),
                ("link", "set", b, "up"),
                ("link", "set", "lo", "up"),
            ):
                r = _ip(*step, ns=ns)
                assert r.returncode == 0, (step, r.stderr)

    def run(self, name: str, argv: list[str], log: Path) -> subprocess.Popen:
        return subprocess.Popen(
            ["ip", "netns", "exec", f"sk{self.tag}{name}", *argv],
            stdout=subprocess.PIPE,
            stderr=log.open("w"),
            text=True,
        )

    def remove(self) -> None:
        for ns in self.spaces:
            _ip("netns", "del", ns)
        _ip("link", "del", self.bridge)


def test_nodes_in_namespaces_of_their_own_fly_offload_and_agree_on_one_ledger(tmp_path):
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root")
    sc = load_scenario("baseline", [f"n_uav={N}"])
    world = World.draw(sc, SEED)
    kits = tmp_path / "kits"
    subprocess.run(
        [sys.executable, "-m", "skyfleet", "keys", "issue", "--out", str(kits), *SET,
         "--seed", str(SEED)],
        check=True, capture_output=True, timeout=60,
    )  # fmt: skip
    subprocess.run(  # the nodes' compiled kernels, compiled and cached once first
        [sys.executable, "-m", "skyfleet", "run", *SET, "--seed", str(SEED), "--slots", "2"],
        check=True, capture_output=True, timeout=300,
    )  # fmt: skip
    hosts = Hosts(os.urandom(2).hex())
    procs: list[subprocess.Popen] = []
    try:
        hosts.make([("g", 254), *((f"n{i}", i + 1) for i in range(N))])
        for i in range(N):  # each vehicle beside its own node, on that host's loopback
            argv = vehicle_argv(
                sc, i, world.pos_enu_m[i], VEHICLE_PORT - 10 * i, SPEEDUP, "ardupilot"
            )
            procs.append(hosts.run(f"n{i}", argv, tmp_path / f"vehicle{i}.log"))
        start = str(int(time.time()) + 25)
        common = [*SET, "--seed", str(SEED), "--start", start, "--speedup", str(SPEEDUP),
                  "--duration", str(DURATION_S), "--drain", str(DRAIN_S), "--json"]  # fmt: skip
        cli = [sys.executable, "-m", "skyfleet"]
        medium = hosts.run(
            "g", [*cli, "medium", "--keys", str(kits / "medium"), "--listen", f"{MEDIUM}:{PORT}",
                  *common], tmp_path / "medium.log",
        )  # fmt: skip
        ground = hosts.run(
            "g", [*cli, "ground", "--keys", str(kits / "ground"), "--mesh", f"{MEDIUM}:{PORT}",
                  *common], tmp_path / "ground.log",
        )  # fmt: skip
        nodes = [
            hosts.run(
                f"n{i}",
                [
                    *cli,
                    "node",
                    "--id",
                    str(i),
                    "--keys",
                    str(kits / f"node-{i:02d}"),
                    "--vehicle",
                    f"udpout:127.0.0.1:{VEHICLE_PORT}",
                    "--mesh",
                    f"{MEDIUM}:{PORT}",
                    "--listen",
                    f"{NET}.{i + 1}:0",
                    "--ledger",
                    str(tmp_path / f"node-{i:02d}.db"),
                    *common,
                ],
                tmp_path / f"node{i}.log",
            )  # fmt: skip
            for i in range(N)
        ]
        procs += [medium, ground, *nodes]
        outs = [p.communicate(timeout=180)[0] for p in [*nodes, medium, ground]]
        for i, p in enumerate([*nodes, medium, ground]):
            assert p.returncode == 0, (
                (tmp_path / f"node{i}.log").read_text()[-1500:] if i < N else i
            )
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
        hosts.remove()
    reports = [json.loads(o) for o in outs[:N]]
    med, gnd = json.loads(outs[N]), json.loads(outs[N + 1])
    assert med["bound"] == N + 1 and med["nodes_heard"] == N
    assert gnd["tasks"] == sum(r["uploads"] for r in reports) > 0
    heads = {(r["ledger_head"]["height"], r["ledger_head"]["hash"]) for r in reports}
    assert len(heads) == 1 and next(iter(heads))[0] >= 0
    for r in reports:
        assert r["first_slot"] == 0 and r["setpoint_hz"] >= 0.95 * sc.flight.setpoint_hz
        assert r["tasks"] == r["uploads"] and r["vehicle_landed"]
    assert any(o[4] != r["node"] and o[5] for r in reports for o in r["outcomes"])
