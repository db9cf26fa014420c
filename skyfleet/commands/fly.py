"""`skyfleet fly`: one agent on one MAVLink autopilot — the numpy actor flying a vehicle.

The command: its options, the policy's checks against the scenario, the connection to the
autopilot (its encoding — ArduPilot GUIDED or PX4 OFFBOARD — from its HEARTBEAT), the flight
(`swarm.solo.Flight`: take off from the ground or take over a vehicle in the air, one actor
decision per slot, the velocity streamed at ≥ 10 Hz, the fault rules of `swarm.faults`, the
landing) and its report.

numpy only: nothing on this path imports torch (a test checks it).
"""

from __future__ import annotations

import argparse
import json
import math
from typing import Any

import numpy as np

from skyfleet.commands import (
    add_options,
    gcs_sysid_from_args,
    number,
    scenario_from_args,
    stop_signals,
    vehicle_key_from_args,
)
from skyfleet.errors import UsageError
from skyfleet.swarm.solo import Flight, MeshWatch, OwnObservation, VehicleClock, progress


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--connect",
        required=True,
        metavar="URL",
        help="the autopilot: udpout:HOST:PORT or HOST:PORT (sent to first), udpin:HOST:PORT "
        "(listen: the autopilot sends first), tcp:HOST:PORT, serial:DEVICE[:BAUD]",
    )
    add_options(p, "policy", policy={"required": True, "help": "an actor .npz or 'bundled'"})
    add_options(p, "scenario", "set")
    p.add_argument(
        "--duration",
        metavar="S",
        help="seconds of actor decisions, vehicle time (default: one episode, slots x slot_s)",
    )
    p.add_argument(
        "--altitude",
        metavar="M",
        help="take-off height above home when on the ground (default: flight.altitude_min_m)",
    )
    p.add_argument("--agent", metavar="I", default="0", help="the actor's agent index (default 0)")
    p.add_argument(
        "--mesh",
        metavar="URL",
        help="HOST:PORT to hear the swarm's beacons on; none for 3 slots is a fault (default: "
        "no mesh: no neighbours, no tasks, no mesh checks)",
    )
    add_options(p, "vehicle-key", "gcs-sysid")
    p.add_argument(
        "--landing-timeout",
        metavar="S",
        default="180",
        help="wall seconds to wait for landed and disarmed (default 180)",
    )
    add_options(p, "json")


def _number(flag: str, text: str | None, default: float, low: float, high: float) -> float:
    v = number(flag, text, low, high)
    return default if v is None else v


def _policy(path: str, agent_text: str, sc: Any) -> tuple[Any, int]:
    """The numpy actor (never torch: only 'bundled' or an .npz) and the agent index."""
    k = sc.comms.neighbor_slots
    from skyfleet.brain.policy import load_policy

    if path != "bundled" and not path.endswith(".npz"):
        raise UsageError(f"--policy = {path!r}: expected an exported actor .npz or 'bundled'")
    actor = load_policy(path)
    from skyfleet.lacnet.observe import ObsLayout

    want = ObsLayout(actor.n_targets - 1).dim
    if actor.obs_dim != want or actor.n_targets - 1 != k:
        raise UsageError(
            f"--policy: observation {actor.obs_dim} for {actor.n_targets - 1} neighbour slots "
            f"does not match the scenario's ({ObsLayout(k).dim} for {k} slots)"
        )
    _check_trajectory(actor, sc)
    return actor, _agent_of(actor, agent_text)


def _check_trajectory(actor: Any, sc: Any) -> None:
    """The scenario's flight.trajectory must be the actor's own: its outputs mean (speed,
    radius) under "orbit" and (v_x, v_y) under "velocity"."""
    mine = actor.decoding.trajectory
    if sc.flight.trajectory != mine:
        raise UsageError(
            f"flight.trajectory = {sc.flight.trajectory!r}: the actor was trained with "
            f"{mine!r} (give --set 'flight.trajectory=\"{mine}\"' or leave it out)"
        )


def _agent_of(actor: Any, agent_text: str) -> int:
    # an actor without agent ids is the same for every agent index
    high = actor.n_agents - 1 if actor.fleet_size else 2**31 - 1
    agent = int(_number("--agent", agent_text, 0, -1, high))
    if agent != float(agent_text):
        raise UsageError(f"--agent = {agent_text!r}: expected an integer")
    return agent


def _connect(url: str, sc: Any, key: bytes | None, gcs_sysid: int) -> tuple[Any, VehicleClock]:
    from skyfleet.flight.mavlink_fleet import FleetError, MavlinkFleet

    clock = VehicleClock()
    try:
        keys = None if key is None else [key]
        fleet = MavlinkFleet(
            [url], sc.flight, clock.now, source_system=gcs_sysid, signing_keys=keys
        )
    except (ValueError, OSError) as err:
        raise UsageError(f"--connect = {url!r}: {err}") from None
    clock.source = lambda: float(fleet.state.vehicle_time_s[0])
    fleet.state.on_text = lambda i, text: progress(f"autopilot: {text}")
    try:
        fleet.connect(timeout_s=10.0)
        fleet.wait_for(fleet.state.known, 10.0, "no position or landed state")
    except FleetError as err:
        fleet.close()
        raise UsageError(f"--connect = {url!r}: {err}") from None
    return fleet, clock


def _mesh(url: str) -> MeshWatch:
    try:
        return MeshWatch(url)
    except OSError as err:
        raise UsageError(f"--mesh = {url!r}: cannot listen there ({err.strerror})") from None


def main(args: argparse.Namespace) -> int:
    sc, _ = scenario_from_args(args)
    episode_s = sc.sim.slots * sc.sim.slot_s
    duration = _number("--duration", args.duration, episode_s, 0.0, 1e6)
    altitude = _number("--altitude", args.altitude, sc.flight.altitude_min_m, 0.0, 1e4)
    landing_timeout = _number("--landing-timeout", args.landing_timeout, 180.0, 0.0, 1e5)
    actor, agent = _policy(args.policy, args.agent, sc)
    obs = OwnObservation(sc, sc.comms.neighbor_slots, agent)
    mesh = _mesh(args.mesh) if args.mesh else None
    key = vehicle_key_from_args(args, args.connect)
    gcs = gcs_sysid_from_args(args)
    fleet, clock = _connect(args.connect, sc, key, gcs)
    try:
        return _fly(
            args,
            sc,
            fleet,
            clock,
            Flight(fleet, clock, actor, obs, sc, agent, mesh),
            duration,
            altitude,
            landing_timeout,
        )
    finally:
        fleet.close()
        if mesh is not None:
            mesh.close()


def _fly(
    args: argparse.Namespace,
    sc: Any,
    fleet: Any,
    clock: VehicleClock,
    flight: Flight,
    duration: float,
    altitude: float,
    landing_timeout: float,
) -> int:
    from skyfleet.flight.mavlink_fleet import FleetError

    ap = fleet.autopilot[0]
    on_ground = bool(fleet.landed[0])
    progress(f"{args.connect}: {ap} autopilot, {'on the ground' if on_ground else 'in the air'}")
    cap, v_max = float(fleet.autopilot_v_max_mps[0]), float(fleet.shaper.v_lim_mps[0])
    progress(
        f"flying within {sc.flight.v_max_mps:g} m/s (the scenario's v_max)"
        if not math.isfinite(cap)
        else f"flying within {min(cap, sc.flight.v_max_mps):g} m/s: min(scenario v_max "
        f"{sc.flight.v_max_mps:g}, the autopilot's {cap:g})"
    )
    timeout = float(fleet.link_timeout_s[0])
    if math.isfinite(timeout):
        progress(f"the autopilot flies on {timeout:g} s without a setpoint before it brakes")
    took_off = False
    with stop_signals("fly: stop requested: holding, then landing") as stop:
        try:
            progress(f"taking off to {altitude:g} m" if on_ground else "taking over in the air")
            fleet.take_off([altitude], timeout_s=120.0)
            took_off = on_ground  # the take-off height reached (take_off returned)
        except FleetError as err:
            progress(f"take-off failed: {err}")
            flight.end = "takeoff_failed"
            flown = 0.0
        else:
            progress(f"in {'OFFBOARD' if ap == 'px4' else 'GUIDED'}: flying for {duration:g} s")
            flown = flight.run(duration, stop)
        landed, landing_s = flight.finish(landing_timeout)
    out = {
        "connect": args.connect,
        "autopilot": ap,
        "took_off": took_off,
        "v_max_mps": round(v_max, 3),
        "autopilot_v_max_mps": round(cap, 3) if math.isfinite(cap) else None,
        "vehicle_link_timeout_s": round(timeout, 3) if math.isfinite(timeout) else None,
        "decisions": flight.decisions,
        "duration_s": round(flown, 3),
        "max_speed_mps": round(flight.max_speed_mps, 3),
        "faults": flight.monitor.faults,
        "end": flight.end,
        "landed": landed,
        "landing_s": None if landing_s is None else round(landing_s, 3),
        "setpoint_hz": float(np.nan_to_num(fleet.setpoint_hz()[0])),
        "policy": args.policy,
        "scenario": sc.name,
    }
    print(json.dumps(out) if args.json else format_summary(out), flush=True)
    if flight.end == "interrupted":
        return 130
    return 0 if landed and flight.end != "takeoff_failed" else 1


def format_summary(out: dict[str, Any]) -> str:
    faults = ", ".join(f"{x['kind']} at {x['at_s']:g} s" for x in out["faults"]) or "none"
    landing = "n/a" if out["landing_s"] is None else f"{out['landing_s']:.1f} s"
    return "\n".join(
        [
            f"fly {out['connect']}  autopilot {out['autopilot']}  policy {out['policy']}",
            f"  decisions      {out['decisions']} over {out['duration_s']:.1f} s ({out['end']})",
            f"  max speed      {out['max_speed_mps']:.2f} m/s",
            f"  setpoints      {out['setpoint_hz']:.1f} Hz",
            f"  faults         {faults}",
            f"  landed         {'yes' if out['landed'] else 'NO'} (landing {landing})",
        ]
    )
