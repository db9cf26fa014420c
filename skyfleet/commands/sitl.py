"""`skyfleet sitl --vehicles N [--base-port P] [--speedup X | --lockstep] [--scenario NAME]
[--autopilot ardupilot|px4]`.

Resolves the scenario, places the N aircraft where the fast path would (`initial_uav_positions`),
converts those ENU positions to geodetic with the scenario's origin, and runs the `sitl` launcher
as a subprocess (`python -m sitl`): skyfleet never imports `sitl`, it only speaks MAVLink to it.
Ctrl-C or SIGTERM stops every vehicle.
"""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys

from skyfleet.cli import UsageError
from skyfleet.commands import add_options
from skyfleet.config import load_scenario
from skyfleet.flight.geo import enu_to_geodetic


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--vehicles",
        type=int,
        default=None,
        metavar="N",
        help="number of vehicles (default: the scenario's n_uav)",
    )
    p.add_argument(
        "--base-port",
        type=int,
        default=14550,
        metavar="P",
        help="UDP port of vehicle 1; vehicle i listens on P + 10 (i - 1) (default 14550)",
    )
    clock = p.add_mutually_exclusive_group()
    clock.add_argument(
        "--speedup",
        type=float,
        default=1.0,
        metavar="X",
        help="sim time per wall time (default 1: real time)",
    )
    clock.add_argument(
        "--lockstep",
        action="store_true",
        help="vehicles share one clock and run as fast as the CPUs allow",
    )
    add_options(p, "scenario", "set")
    p.add_argument("--seed", type=int, default=None, help="layout seed (default: the scenario's)")
    p.add_argument(
        "--out",
        action="append",
        default=[],
        metavar="HOST:PORT",
        help="also stream every vehicle's telemetry to HOST:PORT (e.g. a ground station "
        "listening on 14550 while the vehicles use --base-port 14560)",
    )
    p.add_argument(
        "--autopilot",
        choices=("ardupilot", "px4"),  # python -m sitl's names (skyfleet does not import sitl)
        default="ardupilot",
        help="vehicles speak ArduCopter's modes (default) or PX4's (OFFBOARD, AUTO.*)",
    )
    p.add_argument(
        "--stream-all",
        action="store_true",
        help="stream telemetry unasked (default: as a stock ArduCopter, HEARTBEAT only until "
        "a client asks for messages)",
    )
    p.add_argument(
        "--signing-key",
        metavar="FILE",
        help="every vehicle's MAVLink 2 signing key (32 bytes, raw or 64 hex digits): they "
        "sign what they send and refuse unsigned frames (default: unsigned, as a stock "
        "autopilot, until a SETUP_SIGNING)",
    )
    p.add_argument(
        "--on-ground",
        action="store_true",
        help="spawn disarmed on the ground under the scenario positions, not at altitude",
    )


def sitl_argv(args: argparse.Namespace) -> list[str]:
    """The `python -m sitl` command line for these arguments (checked; raises UsageError)."""
    from skyfleet.lacnet.layout import initial_uav_positions

    overrides = list(args.overrides)
    if args.vehicles is not None and not (1 <= args.vehicles <= 254):
        raise UsageError(f"--vehicles {args.vehicles}: must be in 1..254")
    scenario = load_scenario(args.scenario, overrides)
    n = scenario.n_uav if args.vehicles is None else args.vehicles
    if n > scenario.n_uav:
        # More vehicles than the scenario has aircraft: lay out a scenario of n.
        scenario = load_scenario(args.scenario, [*overrides, f"n_uav={n}"])
    if not (1 <= n <= 254):
        raise UsageError(f"n_uav = {n}: sitl runs 1..254 vehicles")
    last_port = args.base_port + 10 * (n - 1)
    if args.base_port < 1024 or last_port > 65535:
        raise UsageError(
            f"--base-port {args.base_port}: ports {args.base_port}..{last_port} "
            "must lie in 1024..65535"
        )
    if not args.lockstep and not (0.01 <= args.speedup <= 1000.0):
        raise UsageError(f"--speedup {args.speedup}: must be in [0.01, 1000]")
    f = scenario.flight
    # Vehicle i flies the scenario's aircraft i: with fewer vehicles than aircraft, the first n
    # positions of the scenario's own layout (so a 2-vehicle run sits where UAVs 1-2 would).
    enu = initial_uav_positions(scenario, args.seed)[:n]
    argv = [
        sys.executable,
        "-m",
        "sitl",
        "--vehicles",
        str(n),
        "--base-port",
        str(args.base_port),
        "--home",
        f"{f.origin_lat_deg!r},{f.origin_lon_deg!r},{f.origin_alt_m!r}",
        "--fence",
        f"{f.origin_lat_deg!r},{f.origin_lon_deg!r},{f.area_x_m!r},{f.area_y_m!r}",
        "--v-max",
        repr(float(f.v_max_mps)),
        "--autopilot",
        args.autopilot,
    ]
    argv += ["--lockstep"] if args.lockstep else ["--speedup", repr(float(args.speedup))]
    for o in args.out:
        host, _, port = o.rpartition(":")
        if not host or not port.isdigit() or not (1 <= int(port) <= 65535):
            raise UsageError(f"--out {o!r}: expected HOST:PORT")
        argv += ["--out", o]
    if args.signing_key:
        from skyfleet.flight.mavlink_fleet import read_signing_key

        try:
            read_signing_key(args.signing_key)
        except (OSError, ValueError) as err:
            why = err.strerror if isinstance(err, OSError) else err
            raise UsageError(f"--signing-key = {args.signing_key!r}: {why}") from None
        argv += ["--signing-key", args.signing_key]
    if args.stream_all:
        argv.append("--stream-all")
    for east_m, north_m, up_m in enu:
        lat, lon, _ = enu_to_geodetic(
            float(east_m), float(north_m), 0.0, f.origin_lat_deg, f.origin_lon_deg, f.origin_alt_m
        )
        agl = 0.0 if args.on_ground else float(up_m)
        argv += ["--at", f"{lat!r},{lon!r},{agl!r}"]
    return argv


def main(args: argparse.Namespace) -> int:
    argv = sitl_argv(args)
    proc = subprocess.Popen(argv)

    def forward(signum, _frame):
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)

    old = {s: signal.signal(s, forward) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        while True:
            try:
                return proc.wait()
            except KeyboardInterrupt:  # pragma: no cover - handler above takes SIGINT
                forward(signal.SIGINT, None)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
