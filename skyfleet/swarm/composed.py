"""`skyfleet swarm --nodes processes`: the swarm composed of programs, none of which pulls the
others' strings.

`NodeSwarm(...).run()` does what a user does by hand (docs/swarm.md): the CA issues the kits
(`skyfleet keys issue`), N sitl vehicles run on their own clocks at the speed-up, and the
medium (`skyfleet medium`), the ground gateway (`skyfleet ground`) and one `skyfleet node` per
aircraft start as processes of their own, agreeing on nothing but the start time, the scenario
and the seed. It then waits for them and gathers the same JSON as the lockstep swarm from the
nodes' own reports (`merge`): the tasks are those the nodes settled, the energies those they
spent, the chain what their ledgers hold.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from skyfleet.config import Scenario
from skyfleet.lacnet.chain import ChainTick
from skyfleet.lacnet.world import World
from skyfleet.swarm.kit import issue, node_dir
from skyfleet.swarm.offload import Outcome, Task
from skyfleet.swarm.reporting import add_counts, node_table
from skyfleet.swarm.tally import Tally
from skyfleet.swarm.vehicles import VehicleProcesses, die_with_parent, free_base_port

LEAD_S = 20.0
"""Wall seconds from launching the programs to the swarm's start, plus `LEAD_PER_NODE_S` a
node: every node takes its vehicle over before the start (a late one joins at the next slot)."""
LEAD_PER_NODE_S = 1.5


class NodeSwarm:
    def __init__(
        self,
        sc: Scenario,
        scenario_toml: str,
        seed: int,
        duration_s: float,
        scheme: str,
        policy: str | None = None,
        speedup: float = 1.0,
        keys: str | None = None,
        ledger_dir: str | None = None,
        drain_s: float = 15.0,
    ) -> None:
        self.sc, self.toml, self.seed = sc, scenario_toml, seed
        self.duration_s, self.scheme, self.policy = duration_s, scheme, policy
        self.speedup, self.keys, self.ledger_dir, self.drain_s = speedup, keys, ledger_dir, drain_s
        self.n = sc.n_uav

    def _cli(self, *args: str, log: Path) -> subprocess.Popen:
        """One program of the swarm; it dies with this process, however that dies."""
        return subprocess.Popen(
            [sys.executable, "-m", "skyfleet", *args],
            stdout=subprocess.PIPE,
            stderr=log.open("w"),
            stdin=subprocess.DEVNULL,
            text=True,
            preexec_fn=die_with_parent,
        )

    def run(self) -> dict:
        with tempfile.TemporaryDirectory(prefix="skyfleet-nodes-") as tmp:
            d = Path(tmp)
            (d / "scenario.toml").write_text(self.toml)
            issue(self.sc, self.n, self.seed, self.keys, d / "kits")
            world = World.draw(self.sc, self.seed)
            vehicles = VehicleProcesses(
                self.sc, world.pos_enu_m, float(self.speedup), signed=True, run_dir=d
            )
            ledgers = Path(self.ledger_dir or d)
            ledgers.mkdir(parents=True, exist_ok=True)
            with vehicles:
                reports, medium, ground, cpu = self._programs(d, vehicles, ledgers)
                vehicle_cpu = vehicles.cpu_s()
        out = merge(self.sc, self.seed, reports, ground, medium)
        out["cpu_s_per_node"] = cpu
        out["cpu_s_per_vehicle"] = [round(x, 2) for x in vehicle_cpu]
        return out

    def _warm_up(self, d: Path) -> None:
        """One short fast-path episode of the scenario first: it compiles (and caches) the
        kernels every node calls, so that N nodes do not compile them at once (≈ 30 s of CPU
        each on a fresh install) while their start comes closer."""
        subprocess.run(
            [sys.executable, "-m", "skyfleet", "run", "--scenario", str(d / "scenario.toml"),
             "--seed", str(self.seed), "--slots", "2", "--scheme", "greedy"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=600, check=False,
            preexec_fn=die_with_parent,
        )  # fmt: skip

    def _programs(self, d: Path, vehicles: VehicleProcesses, ledgers: Path):
        self._warm_up(d)
        mesh = free_base_port(self.n + 2, stride=1)  # the medium: PORT, PORT + 1 + j
        start = time.time() + LEAD_S + LEAD_PER_NODE_S * self.n
        common = ["--scenario", str(d / "scenario.toml"), "--seed", str(self.seed)]
        common += ["--start", repr(start), "--speedup", repr(float(self.speedup))]
        common += ["--duration", repr(float(self.duration_s))]
        drain = ["--drain", repr(float(self.drain_s))]
        kits = d / "kits"
        medium = self._cli(
            "medium", "--keys", str(kits / "medium"), "--listen", f"127.0.0.1:{mesh}",
            *common, *drain, "--json", log=d / "medium.log",
        )  # fmt: skip
        ground = self._cli(
            "ground", "--keys", str(kits / "ground"), "--mesh", f"127.0.0.1:{mesh}",
            *common, *drain, "--json", log=d / "ground.log",
        )  # fmt: skip
        nodes = [
            self._cli(*self._node_args(i, url, key, kits, mesh, ledgers), *common, *drain,
                      log=d / f"node{i}.log")
            for i, (url, key) in enumerate(self._vehicles(vehicles))
        ]  # fmt: skip
        procs = [*nodes, medium, ground]
        wait_s = LEAD_S + LEAD_PER_NODE_S * self.n + (self.duration_s + self.drain_s) / self.speedup
        try:
            outs = [p.communicate(timeout=wait_s + 120.0)[0] for p in procs]
        finally:
            for p in procs:
                if p.poll() is None:
                    p.kill()
        names = [f"node{i}" for i in range(self.n)] + ["medium", "ground"]  # their logs' names
        bad = [name for name, p in zip(names, procs, strict=True) if p.returncode != 0]
        if bad:
            tail = (d / f"{bad[0]}.log").read_text()[-1500:]
            raise RuntimeError(f"{', '.join(bad)} failed:\n{tail}")
        reports = [json.loads(o) for o in outs[: self.n]]
        cpu = [r.get("cpu_s", math.nan) for r in reports]
        return reports, json.loads(outs[self.n]), json.loads(outs[self.n + 1]), cpu

    @staticmethod
    def _vehicles(vehicles: VehicleProcesses) -> list[tuple[str, Path]]:
        """Each vehicle's URL and signing key file."""
        return [
            (f"udpout:{host}:{port}", vehicles.log_dir / f"vehicle{i + 1}.key")
            for i, (host, port) in enumerate(vehicles.addresses)
        ]

    def _node_args(
        self, i: int, url: str, key: Path, kits: Path, mesh: int, ledgers: Path
    ) -> list[str]:
        """`skyfleet node`'s arguments for aircraft i (the clock's are common to all)."""
        policy = ["--policy", self.policy] if self.policy else []
        return ["node", "--id", str(i), "--keys", str(kits / node_dir(i)), "--vehicle", url,
                "--vehicle-key", str(key), "--mesh", f"127.0.0.1:{mesh}",
                "--ledger", str(ledgers / f"node-{i:02d}.db"), "--scheme", self.scheme, *policy,
                "--on-exit", "hold", "--json"]  # fmt: skip


def merge(sc: Scenario, seed: int, reports: list[dict], ground: dict, medium: dict) -> dict:
    """The swarm's JSON (the lockstep swarm's keys) from the nodes' own reports: their tasks'
    outcomes, the energy they spent, their flight, their ledgers and the frames they refused.
    Uploads the gateway did not send (past their deadline by the end) count as failed."""
    world = World.draw(sc, seed)
    slots = reports[0]["slots"]
    honest = [r for r in reports if r["role"] != "byzantine" and "ledger_head" in r]
    view = min(honest, key=lambda r: r["node"]) if honest else None
    """The honest node whose ledger's reputations the run reports (lowest id)."""
    chained = [r for r in reports if "consensus" in r]
    tally = _tally(sc, world, slots, reports, ground, view)
    if chained:
        tally.chain(_chain_tick(sc, honest, chained))
    m = tally.metrics(slots)
    m.invalid_actions = int(sum(r["invalid_actions"] for r in reports))
    m.fake_jobs = int(sum(r["fake_jobs"] for r in reports))
    out = m.summary(sc.sim.slot_s)
    out["tasks_unsent"] = ground.get("unsent", 0)
    score = view["reputation"] if view is not None else [sc.trust.r_init] * sc.n_uav
    out["nodes"] = node_table(world.adversaries, score)
    out["chain"] = bool(chained)
    out.update(_flight(reports, medium))
    if chained:
        out.update(_ledgers(honest, chained))
    out["timing"] = _timing(reports)
    out["wall_s"] = max(r["wall_s"] for r in reports)
    out["medium"] = medium
    out["ground"] = {k: v for k, v in ground.items() if k != "tasks_per_node"}
    return out


def _tally(sc, world, slots: int, reports: list[dict], ground: dict, view) -> Tally:
    """The nodes' outcomes, spent energy and speeds, the gateway's unsent uploads (failed) and
    the reputations the reporting node saw, in one `Tally`, as the lockstep driver keeps it."""
    n, t_max = sc.n_uav, sc.tasks.deadline_max_s
    tally = Tally(sc, world.adversaries.malicious, world.hardware.cpu_max_hz)
    for r in reports:
        i = r["node"]
        for tid, t0, cycles, provider, target, ok, delay, energy in r["outcomes"]:
            task = Task(int(tid), i, 0.0, float(cycles), float(t0), float(t0) + t_max)
            tally.outcome(
                Outcome(task, int(provider), bool(ok), float(delay), float(energy), int(target))
            )
        for energy, cycles, req, tid in r["spent"]:
            tally.spent(i, float(energy), float(cycles), None if req < 0 else (int(req), int(tid)))
    for req, tid, t0, cycles in ground.get("unsent_tasks", []):
        task = Task(int(tid), int(req), 0.0, float(cycles), float(t0), float(t0) + t_max)
        tally.outcome(Outcome(task, int(req), False, t_max, 0.0, int(req)))
    speeds = np.zeros((slots, n))
    for r in reports:
        for k, v in r["speed_mps"].items():
            if int(k) < slots:
                speeds[int(k), r["node"]] = v
    for k in range(slots):
        tally.flight(k, speeds[k], sc.sim.slot_s)
    if view is not None:
        for k, rep in view["reputation_seen"].items():
            tally.reputation[int(k)] = np.array(rep)
    return tally


def _chain_tick(sc, honest: list[dict], chained: list[dict]) -> ChainTick:
    """What the nodes spent on consensus, as one chain tick of the whole run."""
    e = np.zeros(sc.n_uav)
    for r in chained:
        c = r["consensus"]
        e[r["node"]] = sc.trust.e_validation_j * c["validated"] + c["energy_j"]
    return ChainTick(
        e,
        blocks=max((r["ledger_blocks"] for r in honest), default=0),
        msgs=sum(r["consensus"]["msgs"] for r in chained),
        bytes=sum(r["consensus"]["bytes"] for r in chained),
        view_changes=sum(r["consensus"]["view_changes"] for r in chained),
    )


def _flight(reports: list[dict], medium: dict) -> dict:
    """Frames dropped (by the nodes and the medium), separation, faults, setpoint rates."""
    dropped: dict[str, int] = {}
    for r in reports:
        add_counts(dropped, r["dropped_frames"])
    add_counts(dropped, medium.get("dropped", {}), "medium_")
    seps = [r["min_separation_m"] for r in reports if r["min_separation_m"] is not None]
    hz = [r["setpoint_hz"] for r in reports if r["setpoint_hz"] is not None]
    return {
        "dropped_frames": dropped,
        "min_separation_m": min(seps) if seps else None,
        "vehicle_faults": [
            dict(f, vehicle=r["node"]) for r in reports for f in r["vehicle_faults"]
        ],
        "node_faults": [dict(f, node=r["node"]) for r in reports for f in r["faults"]],
        "setpoint_hz_min": min(hz) if hz else 0.0,
    }


def _ledgers(honest: list[dict], chained: list[dict]) -> dict:
    """The chain as the nodes' ledgers hold it: heads, the height every honest one should
    reach, whether they all did, what consensus and sync cost."""
    t_bc = [r["consensus"]["t_bc_s_last"] for r in chained if r["consensus"]["t_bc_s_last"]]
    honest_heads = {(h["height"], h["hash"]) for r in honest for h in [r["ledger_head"]]}
    want = max((r["consensus"]["chain_height"] for r in honest), default=0)
    sync: dict[str, int] = {}
    for r in chained:
        add_counts(sync, r["ledger_sync"])
    return {
        "engine": "pbft",
        "consensus": "nodes",
        "blocks": max((r["ledger_blocks"] for r in honest), default=0),
        "consensus_msgs": sum(r["consensus"]["msgs"] for r in chained),
        "consensus_bytes": sum(r["consensus"]["bytes"] for r in chained),
        "view_changes": sum(r["consensus"]["view_changes"] for r in chained),
        "t_bc_s_last": float(np.mean(t_bc)) if t_bc else None,
        "ledger_heads": {str(r["node"]): r["ledger_head"] for r in chained},
        "ledger_height": want,
        "ledgers_agree": len(honest_heads) == 1 and all(r["ledger_blocks"] == want for r in honest),
        "ledger_sync": sync,
    }


def _timing(reports: list[dict]) -> dict:
    """How late the nodes' decisions ran and their slot beacons arrived (sim s), and how many
    neighbours their decisions had: the mean of their means, the largest of their maxima."""
    return {
        k: {
            "mean": float(np.mean([r["timing"][k]["mean"] for r in reports if r["timing"][k]])),
            "max": float(max(r["timing"][k]["max"] for r in reports if r["timing"][k])),
        }
        for k in ("decide", "beacon", "neighbours")
        if any(r["timing"][k] for r in reports)
    }


__all__ = ["NodeSwarm", "merge"]
