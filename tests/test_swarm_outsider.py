"""An outsider on the swarm's network, over real UDP: a process with no member key floods every
UDP port of a running 4-vehicle swarm — agents, router, vehicles — with unsigned, forged,
replayed, far-future, malformed, MAVLink 1, unknown-id and spoofed frames and autopilot
commands (`tests/outsider.py`). The run is the clean run of the same seed, number for number
and block for block; the flood is counted where it was dropped (the same flood on the swarm
of node programs: tests/test_swarm_nodes.py). And a stranger who reaches an unsigned vehicle
and switches it to LAND is noticed: the swarm reports the take-over and lands that aircraft."""

from __future__ import annotations

import numpy as np
import pytest
from outsider import finish, launch

from skyfleet.brain.schemes import make_scheme
from skyfleet.comms.signing import DROP_REASONS
from skyfleet.config import load_scenario
from skyfleet.swarm.driver import Swarm, SwarmSpec
from skyfleet.trust.keys import DETERMINISTIC_KEYS

SEED, DURATION = 5, 7.5
SAME = ("tasks", "tcr", "offloaded", "blocks", "consensus_msgs", "ledger_height")
"""What a flood must not move. The ledger heads are not among them: the position transactions
carry each vehicle's telemetry position at a round's start, and two clean runs of one seed with
the same keys do not always agree on it to the last bit (three clean runs of the CLI gave two
distinct heads, no flood; the race was not found), so runs are compared on every block's
height and count, and each run's honest ledgers on one head."""


@pytest.fixture(scope="module")
def clean(tmp_path_factory) -> dict:
    sc = load_scenario("baseline", ["n_uav=4"])
    where = tmp_path_factory.mktemp("clean")
    spec = SwarmSpec(
        sc, SEED, DURATION, make_scheme("greedy"), ledger_dir=str(where), keys=DETERMINISTIC_KEYS
    )
    return Swarm(spec).run()


def _gate_drops(out: dict) -> dict:
    return {k: out["dropped_frames"].get(k, 0) for k in DROP_REASONS}


def test_a_flood_from_outside_changes_nothing_in_one_process(clean, tmp_path) -> None:
    sc = load_scenario("baseline", ["n_uav=4"])
    spec = SwarmSpec(
        sc, SEED, DURATION, make_scheme("greedy"), ledger_dir=str(tmp_path), keys=DETERMINISTIC_KEYS
    )
    attack = launch()
    try:
        out = Swarm(spec).run()
    finally:
        report = finish(attack)
    assert len(report["ports"]) >= 4 + 4 + 4 + 1  # endpoints, router, vehicles, vehicle link
    assert report["sent"] > 1000
    for key in SAME:
        assert out[key] == clean[key], key
    assert out["delay_s"] == pytest.approx(clean["delay_s"], abs=1e-6)
    assert clean["blocks"] > 0 and out["ledgers_agree"]
    assert _gate_drops(out) == _gate_drops(clean)  # nothing of the flood reached a gate
    dropped = out["dropped_frames"]
    assert dropped["foreign_source"] > 0 and dropped["medium_unknown_endpoint"] > 0
    assert out["vehicle_faults"] == []  # the signed vehicles obeyed nobody else


def test_a_stranger_switching_an_unsigned_vehicle_to_land_is_noticed_and_it_lands() -> None:
    """Vehicles without signing (as a stock autopilot): a GCS nobody knows sends DO_SET_MODE
    LAND to vehicle 0 mid-run. The swarm notices it left GUIDED, holds it, and — since it does
    not come back within the grace time — lands it; the others fly on."""
    from pymavlink.dialects.v20 import common

    sc = load_scenario("baseline", ["n_uav=4"])
    swarm = Swarm(SwarmSpec(sc, SEED, 12.0, make_scheme("greedy"), sign_vehicles=False))
    stranger = common.MAVLink(None, srcSystem=200, srcComponent=190)
    sent = {"done": False}

    def progress(now_s: float) -> None:
        if now_s >= 4.0 and not sent["done"]:
            import socket

            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            m = stranger.command_long_encode(
                1, 1, common.MAV_CMD_DO_SET_MODE, 0, 1, 9, 0, 0, 0, 0, 0
            )
            for _ in range(3):
                s.sendto(bytes(m.pack(stranger)), swarm.fleet.link.addresses[0])
            s.close()
            sent["done"] = True

    swarm.run_spec = swarm.run_spec.__class__(
        **{**swarm.run_spec.__dict__, "on_progress": progress}
    )
    out = swarm.run()
    faults = out["vehicle_faults"]
    assert [f["kind"] for f in faults] == ["taken_over"] and faults[0]["vehicle"] == 0
    assert 4.0 <= faults[0]["at_s"] <= 5.0 and faults[0]["mode"] == 9
    assert "back_at_s" not in faults[0]
    assert faults[0]["landed_at_s"] == pytest.approx(faults[0]["at_s"] + 3.0, abs=0.11)
    assert not swarm.fleet.engaged[0] and swarm.fleet.engaged[1:].all()
    assert np.isfinite(out["tcr"])


def test_no_default_run_has_keys_that_a_seed_reproduces() -> None:
    """`swarm` and `run --ledger` take fresh keys: none of seeds 0-1999 gives their link keys
    or CA key, while the scenario's test keys are exactly the seed's."""
    from skyfleet.lacnet.env import LacnetEnv
    from skyfleet.swarm.links import link_table
    from skyfleet.swarm.service import AgentChain

    sc = load_scenario("baseline", ["n_uav=4"])
    # what anyone who reads --seed computes: the seed's test consortium and its genesis
    derived = [AgentChain(sc, s, int, DETERMINISTIC_KEYS).consortium for s in range(2000)]
    link0 = {link_table(c)[0] for c in derived}
    cas = {c.ca.public for c in derived}
    for seed in (0, 1, 1999):
        swarm = Swarm(SwarmSpec(sc, seed, 1.0, make_scheme("greedy")))
        assert swarm.link_keys[0] not in link0
        assert swarm.chain.consortium.ca.public not in cas
        env = LacnetEnv(sc, seed=seed)
        env.reset(seed=seed)
        assert env.chain.layer.consortium.ca.public not in cas
    test = Swarm(SwarmSpec(sc, 7, 1.0, make_scheme("greedy"), keys=DETERMINISTIC_KEYS))
    assert test.link_keys[0] == link_table(derived[7])[0]
