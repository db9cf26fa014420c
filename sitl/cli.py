"""Command line of `python -m sitl`.

    python -m sitl --instance I [--home LAT,LON,ALT] [--spawn-agl-m H] ...   one vehicle
    python -m sitl --vehicles N [--home LAT,LON,ALT] [--spacing-m D] ...     N vehicles on a grid
    python -m sitl --vehicles N --at LAT,LON,AGL --at ...                    N vehicles, placed

sitl takes everything on its command line (it never reads skyfleet's scenarios; `skyfleet
sitl` does that and calls this). Mistakes print one line and exit 2.
"""

from __future__ import annotations

import argparse
import math
import sys

from sitl.config import AUTOPILOT_NAMES

PX4_HOME = (47.397742, 8.545594, 488.0)
"""Default home: the PX4/ArduPilot SITL default field near Zurich (also the scenarios' origin)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, no usage dump
        self.exit(2, f"{self.prog}: error: {message}\n")


class UsageError(Exception):
    """A mistake on the command line: one line on stderr, exit status 2."""


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m sitl", description="JSBSim F450 vehicles behind MAVLink endpoints")
    who = p.add_mutually_exclusive_group()
    who.add_argument("--instance", type=int, help="run one vehicle: port base+10*I, sysid I+1")
    who.add_argument("--vehicles", type=int, help="launch N vehicle processes (default 1)")
    p.add_argument(
        "--base-port", type=int, default=14550, help="UDP port of instance 0 (default 14550)"
    )
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument(
        "--home",
        default=None,
        metavar="LAT,LON,ALT",
        help="spawn point / grid corner and its terrain altitude AMSL (default PX4 SITL's)",
    )
    p.add_argument(
        "--at",
        action="append",
        default=[],
        metavar="LAT,LON,AGL",
        help="launcher: one vehicle's spawn point and height above ground (repeat N times)",
    )
    p.add_argument(
        "--spacing-m", type=float, default=10.0, help="launcher grid spacing, m (default 10)"
    )
    p.add_argument(
        "--spawn-agl-m",
        type=float,
        default=0.0,
        help="0: spawn on the ground, disarmed; > 0: armed and hovering this high in LOITER",
    )
    p.add_argument("--yaw-deg", type=float, default=0.0, help="initial heading, deg from north")
    _add_clock_options(p)
    p.add_argument(
        "--fence",
        metavar="LAT,LON,EAST_M,NORTH_M",
        help="geofence: rectangle EAST_M x NORTH_M from its south-west corner LAT,LON",
    )
    p.add_argument("--v-max", type=float, default=25.0, help="v_max, m/s (default 25)")
    p.add_argument(
        "--autopilot",
        choices=AUTOPILOT_NAMES,
        default="ardupilot",
        help="whose mode encoding and mode rules to speak: ArduCopter's (default) or PX4's",
    )
    p.add_argument("--physics-hz", type=float, default=250.0, help="JSBSim rate, Hz (default 250)")
    p.add_argument(
        "--out",
        action="append",
        default=[],
        metavar="HOST:PORT",
        help="also stream telemetry to HOST:PORT, e.g. a ground station listening on 14550 "
        "(ArduPilot SITL's --out; repeatable)",
    )
    return p


def _add_clock_options(p: argparse.ArgumentParser) -> None:
    clock = p.add_mutually_exclusive_group()
    clock.add_argument(
        "--speedup", type=float, default=1.0, help="sim time per wall time (default 1)"
    )
    clock.add_argument(
        "--lockstep",
        action="store_true",
        help="launcher: vehicles share one clock and run as fast as the CPUs allow",
    )
    p.add_argument(
        "--tcp-port",
        type=int,
        metavar="PORT",
        help="with --instance: also listen for MAVLink over TCP on PORT (as ArduPilot SITL's "
        "serial0, tcp:5760)",
    )
    p.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="a parameter's value at boot, e.g. WPNAV_SPEED=2500 (repeatable; ArduPilot "
        "SITL's --defaults)",
    )
    p.add_argument(
        "--stream-all",
        action="store_true",
        help="stream the default telemetry to every peer unasked (default: as a stock "
        "ArduCopter, nothing but HEARTBEAT until asked; PX4-encoded vehicles stream PX4's "
        "defaults either way)",
    )
    p.add_argument(
        "--signing-key",
        metavar="FILE",
        help="MAVLink 2 signing key (32 bytes, raw or 64 hex digits): sign everything sent and "
        "refuse unsigned frames but RADIO_STATUS (default: unsigned until a SETUP_SIGNING)",
    )
    p.add_argument("--lockstep-file", help=argparse.SUPPRESS)
    p.add_argument("--lockstep-index", type=int, default=0, help=argparse.SUPPRESS)


def _floats(text: str, n: int, what: str) -> tuple[float, ...]:
    parts = text.split(",")
    try:
        vals = tuple(float(x) for x in parts)
    except ValueError:
        vals = ()
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise UsageError(f"{what} {text!r}: expected {n} comma-separated numbers")
    return vals


def _host_port(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit() or not (1 <= int(port) <= 65535):
        raise UsageError(f"--out {text!r}: expected HOST:PORT")
    return host, int(port)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.instance is not None:
            return _run_vehicle(args)
        return _run_launcher(args)
    except (UsageError, ValueError) as err:
        print(f"python -m sitl: error: {err}", file=sys.stderr)
        return 2


def _fence(args):
    from sitl.vehicle import Fence

    if not args.fence:
        return None
    lat, lon, e, n = _floats(args.fence, 4, "--fence")
    return Fence(lat, lon, e, n)


def _params(items: list[str]) -> tuple[tuple[str, float], ...]:
    out = []
    for item in items:
        name, _, value = item.partition("=")
        try:
            out.append((name.strip(), float(value)))
        except ValueError:
            raise UsageError(f"--param {item!r}: expected NAME=VALUE, a number") from None
    return tuple(out)


def _signing_key(path: str | None) -> bytes | None:
    from sitl.signing import read_key

    if path is None:
        return None
    try:
        return read_key(path)
    except OSError as err:
        raise UsageError(f"--signing-key {path!r}: {err.strerror}") from None
    except ValueError as err:
        raise UsageError(f"--signing-key {path!r}: {err}") from None


def _run_vehicle(args) -> int:
    import socket

    from sitl.vehicle import Vehicle, VehicleConfig

    lat, lon, alt = _floats(args.home, 3, "--home") if args.home else PX4_HOME
    outs = []
    for o in args.out:
        outs.append(_host_port(o))
    if args.speedup is not None and not (0.01 <= args.speedup <= 1000):
        raise UsageError(f"--speedup {args.speedup}: must be in [0.01, 1000]")
    cfg = VehicleConfig(
        instance=args.instance,
        base_port=args.base_port,
        bind_host=args.host,
        lat_deg=lat,
        lon_deg=lon,
        ground_alt_m=alt,
        spawn_agl_m=args.spawn_agl_m,
        yaw_deg=args.yaw_deg,
        physics_hz=args.physics_hz,
        speedup=args.speedup,
        lockstep_file=args.lockstep_file,
        lockstep_index=args.lockstep_index,
        v_max_mps=args.v_max,
        fence=_fence(args),
        extra_out=tuple(outs),
        autopilot=args.autopilot,
        signing_key=_signing_key(args.signing_key),
        stream_all=args.stream_all,
        params=_params(args.param),
        tcp_port=args.tcp_port,
    )
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind((cfg.bind_host, cfg.port))
    except OSError as err:
        sock.close()
        raise UsageError(
            f"cannot listen on udp {cfg.bind_host}:{cfg.port}: {err.strerror}"
        ) from None
    try:
        vehicle = Vehicle(cfg, sock)
    except OSError as err:
        sock.close()
        why = f"cannot listen on tcp {cfg.bind_host}:{cfg.tcp_port}: {err.strerror}"
        raise UsageError(why) from None
    tcp = f", tcp:{cfg.bind_host}:{cfg.tcp_port}" if cfg.tcp_port else ""
    vehicle.install_signal_handlers()
    print(
        f"vehicle {cfg.sysid}: udpout:{cfg.bind_host}:{cfg.port}{tcp} (sysid {cfg.sysid}, "
        f"lat {lat:.7f} lon {lon:.7f}, {args.spawn_agl_m:g} m AGL, "
        f"{'signed' if cfg.signing_key else 'unsigned'})",
        flush=True,
    )
    vehicle.run()
    return 0


def _run_launcher(args) -> int:
    from sitl.geo import GeoOrigin
    from sitl.launcher import Spawn, launch

    n = 1 if args.vehicles is None else args.vehicles
    if not (1 <= n <= 254):
        raise UsageError(f"--vehicles {n}: must be in 1..254")
    if args.base_port + 10 * (n - 1) > 65535 or args.base_port < 1024:
        raise UsageError(
            f"--base-port {args.base_port}: ports up to {args.base_port + 10 * (n - 1)} "
            "must lie in 1024..65535"
        )
    if not args.lockstep and not (0.01 <= args.speedup <= 1000):
        raise UsageError(f"--speedup {args.speedup}: must be in [0.01, 1000]")
    lat, lon, alt = _floats(args.home, 3, "--home") if args.home else PX4_HOME
    if args.at:
        if len(args.at) != n:
            raise UsageError(f"--at given {len(args.at)} times for --vehicles {n}")
        spawns = []
        for a in args.at:
            la, lo, agl = _floats(a, 3, "--at")
            spawns.append(Spawn(la, lo, alt, agl))
    else:
        origin = GeoOrigin(lat, lon, alt)
        side = math.ceil(math.sqrt(n))
        spawns = []
        for i in range(n):
            la, lo, _ = origin.to_geodetic(
                args.spacing_m * (i // side), args.spacing_m * (i % side), 0.0
            )
            spawns.append(Spawn(la, lo, alt, args.spawn_agl_m))
    for s in spawns:
        if not (0 <= s.agl_m <= 1000):
            raise UsageError(f"spawn height {s.agl_m:g} m: must be in [0, 1000]")
    if args.fence:
        _fence(args)  # validate here: one line now rather than N failed children
    for o in args.out:
        _host_port(o)
    _signing_key(args.signing_key)  # one line now rather than N failed children
    from sitl.params import default_params

    default_params(1, 1.0, args.v_max, args.autopilot, _params(args.param))  # and these
    return launch(
        spawns,
        base_port=args.base_port,
        host=args.host,
        speedup=args.speedup,
        lockstep=args.lockstep,
        fence=args.fence,
        v_max_mps=args.v_max,
        physics_hz=args.physics_hz,
        outs=tuple(args.out),
        autopilot=args.autopilot,
        signing_key_file=args.signing_key,
        stream_all=args.stream_all,
        params=tuple(args.param),
    )
