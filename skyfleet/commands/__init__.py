"""Subcommands of `skyfleet` (see `skyfleet.cli.COMMANDS`), and the options they share.

`OPTIONS` is the one table of the options more than one command takes: a command names the
ones it wants (`add_options(p, "scenario", "set", "slots", …)`), so a flag, its default and
its help are written once. `scenario_from_args` turns the scenario options into a `Scenario`
and a seed, with one message per bad value, for every command that runs episodes.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import signal
import sys
from typing import Any

from tqdm import tqdm

from skyfleet.errors import UsageError

OPTIONS: dict[str, tuple[str, dict[str, Any]]] = {
    "scenario": (
        "--scenario",
        {"default": "baseline", "help": "shipped name or path to a TOML file"},
    ),
    "set": (
        "--set",
        {
            "dest": "overrides",
            "action": "append",
            "default": [],
            "metavar": "K=V",
            "help": "override a scenario value, e.g. tasks.arrival_rate=0.9 (repeatable)",
        },
    ),
    "slots": ("--slots", {"metavar": "N", "help": "slots per episode (default: the scenario's)"}),
    "seed": ("--seed", {"metavar": "S", "help": "episode seed (default: the scenario's)"}),
    "no-chain": ("--no-chain", {"action": "store_true", "help": "run without the chain"}),
    "chain": (
        "--chain",
        {
            "action": "store_true",
            "help": "run with the scenario's chain even if the scheme does not use it",
        },
    ),
    "policy": (
        "--policy",
        {
            "metavar": "PATH|bundled",
            "help": "weights of a learned scheme: an exported actor .npz, a checkpoint, a "
            "training output directory (its latest checkpoint), or 'bundled'",
        },
    ),
    "keys": (
        "--keys",
        {
            "metavar": "DIR",
            "help": "consortium key store: reuse the keys in DIR, or create it with fresh keys "
            "(default: fresh keys from the OS CSPRNG, not kept)",
        },
    ),
    "vehicle-key": (
        "--vehicle-key",
        {
            "metavar": "FILE",
            "help": "the vehicles' MAVLink 2 signing key (32 bytes, raw or 64 hex digits, as "
            "set on the autopilot by SETUP_SIGNING): sign the link and take only signed "
            "telemetry (default: an unsigned link, with a warning)",
        },
    ),
    "record": ("--record", {"metavar": "FILE.rrd", "help": "write a Rerun recording"}),
    "serve": (
        "--serve",
        {
            "metavar": "PORT",
            "nargs": "?",
            "const": "9876",
            "help": "stream the run live: host a gRPC server on PORT (default 9876, all "
            "interfaces) that `rerun --connect` watches; after the run it serves on until Ctrl-C",
        },
    ),
    "viewer": (
        "--viewer",
        {
            "action": "store_true",
            "help": "spawn the Rerun viewer here and stream the run to it (none can start: one "
            "line, the run goes on)",
        },
    ),
    "gcs-sysid": (
        "--gcs-sysid",
        {
            "metavar": "ID",
            "default": "255",
            "help": "the MAVLink system id this program's GCS heartbeat and commands use "
            "(default 255: ArduPilot's SYSID_MYGCS, whose heartbeats its GCS failsafe watches)",
        },
    ),
    "json": ("--json", {"action": "store_true", "help": "print one JSON object on stdout"}),
    "start": (
        "--start",
        {
            "metavar": "UNIX",
            "required": True,
            "help": "when the swarm's clock reads 0 (Unix seconds, e.g. $(( $(date +%%s) + 30 ))):"
            " the same for every node, the medium and the ground",
        },
    ),
    "clock-speedup": (
        "--speedup",
        {
            "metavar": "X",
            "default": "1",
            "help": "sim seconds per wall second: the rate the vehicles run at (default 1: real "
            "time; the same for every program of the swarm)",
        },
    ),
    "mesh": (
        "--mesh",
        {
            "metavar": "HOST:PORT",
            "default": "127.0.0.1:14600",
            "help": "the medium (`skyfleet medium --listen`): its own port; frames for node j go "
            "to PORT + 1 + j (default 127.0.0.1:14600)",
        },
    ),
    "duration": (
        "--duration",
        {"metavar": "S", "default": "60", "help": "simulated seconds of slots (default 60)"},
    ),
    "drain": (
        "--drain",
        {
            "metavar": "S",
            "default": "15",
            "help": "sim s after the slots while tasks settle and ledgers catch up (default 15; "
            "the same for every node, the medium and the ground)",
        },
    ),
    "kit": (
        "--keys",
        {
            "metavar": "DIR",
            "required": True,
            "help": "this program's kit, as `skyfleet keys issue` wrote it (a node's: "
            "OUT/node-NN; the ground's: OUT/ground; the medium's: OUT/medium)",
        },
    ),
    "progress": (
        "--progress",
        {"action": "store_true", "help": "progress bar on stderr even if it is not a terminal"},
    ),
}
"""name → (flag, argparse keywords) of every option shared between commands."""


def add_options(p: argparse.ArgumentParser, *names: str, **changes: dict[str, Any]) -> None:
    """Add the named shared options to `p`; `changes` ({name with _ for -: {keyword: value}})
    adjusts one option for one command (e.g. `policy={"required": True}`)."""
    for name in names:
        flag, kw = OPTIONS[name]
        p.add_argument(flag, **{**kw, **changes.get(name.replace("-", "_"), {})})


def count(flag: str, text: str | int | None, minimum: int) -> int | None:
    """An integer option's value (None if not given), or one clear line if it is not one."""
    if text is None:
        return None
    want = "a positive integer" if minimum >= 1 else "a non-negative integer"
    try:
        v = int(text)
    except ValueError:
        raise UsageError(f"{flag} = {text!r}: expected {want}") from None
    if v < minimum:
        raise UsageError(f"{flag} = {text!r}: expected {want}")
    return v


def number(flag: str, text: str | None, low: float = 0.0, high: float = math.inf) -> float | None:
    """A finite number option in (low, high] (None if not given), or one clear line."""
    if text is None:
        return None
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not (low < v <= high and math.isfinite(v)):
        want = (
            "a positive number"
            if (low, high) == (0.0, math.inf)
            else f"a number in ({low:g}, {high:g}]"
        )
        raise UsageError(f"{flag} = {text!r}: expected {want}")
    return v


def scenario_from_args(args: argparse.Namespace, scheme: Any = None, every_scheme: bool = False):
    """(Scenario, seed) from ``--scenario``, ``--set`` and, where the command has them,
    ``--slots``, ``--chain``, ``--no-chain`` and ``--seed`` (default: the scenario's seed).

    A `scheme` that does not use the chain (`uses_chain` False) runs without it, as
    ``--no-chain`` would: a learned one always (drl-nobc, maddpg, a policy trained with
    ``--no-chain``), any scheme when `every_scheme` (`skyfleet run`, as the experiments do).
    ``--chain`` keeps the scenario's chain whatever the scheme."""
    from skyfleet.config import load_scenario, replace

    slots = count("--slots", getattr(args, "slots", None), 1)
    seed = count("--seed", getattr(args, "seed", None), 0)
    forced_on = getattr(args, "chain", False)
    if forced_on and getattr(args, "no_chain", False):
        raise UsageError("--chain and --no-chain: give one")
    sc = load_scenario(args.scenario, args.overrides)
    if slots is not None:
        sc = replace(sc, **{"sim.slots": slots})
    applies = every_scheme or getattr(scheme, "needs_policy", False)
    off = applies and not getattr(scheme, "uses_chain", True) and not forced_on
    if getattr(args, "no_chain", False) or off:
        sc = replace(sc, **{"trust.enabled": False})
    return sc, sc.seed if seed is None else seed


def keys_from_args(args: argparse.Namespace, sc: Any) -> str | None:
    """Where the run's consortium keys come from (`trust.keys.make_consortium`): ``--keys DIR``
    (checked: a directory that is empty, new, or a key store), seed-derived test keys where the
    scenario says ``trust.keys = "deterministic-test-keys"`` (with a warning on stderr: anyone
    who knows the seed holds them), else None — fresh keys from the OS CSPRNG."""
    from pathlib import Path

    from skyfleet.trust.keys import DETERMINISTIC_KEYS

    where = getattr(args, "keys", None)
    test_keys = sc.trust.keys == DETERMINISTIC_KEYS
    if where:
        if test_keys:
            raise UsageError(f'--keys and trust.keys = "{DETERMINISTIC_KEYS}": give one')
        kd = Path(where)
        if kd.exists() and not kd.is_dir():
            raise UsageError(f"--keys = {where!r}: not a directory")
        if kd.is_dir() and any(kd.iterdir()) and not (kd / "ca.key").is_file():
            raise UsageError(f"--keys = {where!r}: not a skyfleet key store (no ca.key)")
        if not kd.resolve().parent.is_dir():
            raise UsageError(f"--keys = {where!r}: its parent directory does not exist")
        return where
    if test_keys:
        print(
            f"skyfleet: warning: trust.keys = {DETERMINISTIC_KEYS!r}: every key follows from "
            "the seed; for tests only, never on a network anyone else can reach",
            file=sys.stderr,
        )
        return DETERMINISTIC_KEYS
    return None


def vehicle_key_from_args(args: argparse.Namespace, what: str) -> bytes | None:
    """The ``--vehicle-key`` file's key, or None with one stderr line that the link to `what`
    is unsigned (anyone who reaches its port can command it)."""
    from skyfleet.flight.mavlink_fleet import read_signing_key

    path = getattr(args, "vehicle_key", None)
    if path is None:
        print(
            f"skyfleet: warning: the link to {what} is unsigned (no --vehicle-key): anyone who "
            "reaches its port can command it",
            file=sys.stderr,
        )
        return None
    try:
        return read_signing_key(path)
    except OSError as err:
        raise UsageError(f"--vehicle-key = {path!r}: {err.strerror}") from None
    except ValueError as err:
        raise UsageError(f"--vehicle-key = {path!r}: {err}") from None


def record_spec_from_args(args: argparse.Namespace):
    """The `RecordSpec` of ``--record``, ``--serve`` and ``--viewer`` (false when none is
    given), or one clear line: a file name that does not end in .rrd or whose directory does
    not exist, a port that is not one or is taken."""
    import socket
    from pathlib import Path

    from skyfleet.record import RecordSpec

    path = getattr(args, "record", None)
    if path and not path.endswith(".rrd"):
        raise UsageError(f"--record = {path!r}: expected a file name ending in .rrd")
    if path and not Path(path).resolve().parent.is_dir():
        raise UsageError(f"--record = {path!r}: its directory does not exist")
    port = count("--serve", getattr(args, "serve", None), 1)
    if port is not None:
        if port > 65535:
            raise UsageError(f"--serve = {port}: expected a port number (1-65535)")
        with socket.socket() as s:
            try:
                s.bind(("0.0.0.0", port))
            except OSError as err:
                raise UsageError(
                    f"--serve = {port}: cannot listen there ({err.strerror})"
                ) from None
    return RecordSpec(path=path or None, serve_port=port, viewer=bool(getattr(args, "viewer", 0)))


def address(flag: str, text: str, any_port: bool = False) -> tuple[str, int]:
    """HOST:PORT, or one clear line (`any_port`: port 0, "any free one", too)."""
    low = 0 if any_port else 1
    host, sep, port = str(text).rpartition(":")
    if not sep or not host or not port.isdigit() or not low <= int(port) < 65536:
        raise UsageError(f"{flag} = {text!r}: expected HOST:PORT (a port {low}-65535)")
    return host, int(port)


def swarm_clock_from_args(args: argparse.Namespace):
    """The `SwarmClock` of ``--start`` and ``--speedup``, or one clear line."""
    from skyfleet.swarm.radio import SwarmClock

    start = number("--start", args.start)
    speedup = number("--speedup", args.speedup)
    if speedup is None or not speedup > 0:
        raise UsageError(f"--speedup = {args.speedup!r}: expected a number > 0")
    assert start is not None
    return SwarmClock(start, speedup)


def run_length_from_args(args: argparse.Namespace, sc: Any) -> tuple[float, int, float]:
    """(duration s, slots, drain s) of ``--duration`` and ``--drain``, or one clear line."""
    duration, drain = number("--duration", args.duration), number("--drain", args.drain)
    assert duration is not None and drain is not None
    return duration, max(1, round(duration / sc.sim.slot_s)), drain


class StopRequest:
    """Whether SIGINT / SIGTERM asked the program to stop (call it). While `at_once` is set —
    a blocking step with nothing to wind down yet, such as taking a vehicle over — a signal
    aborts at once; otherwise the first asks for a stop at the program's next turn and a
    second one aborts."""

    def __init__(self, message: str | None = None) -> None:
        self.asked = False
        self.at_once = False
        self.message = message
        """Said on stderr when the first signal asks for a stop."""

    def __call__(self) -> bool:
        return self.asked

    def handle(self, signum, frame) -> None:
        if self.asked or self.at_once:
            raise KeyboardInterrupt
        self.asked = True
        if self.message:
            print(self.message, file=sys.stderr, flush=True)


@contextlib.contextmanager
def stop_signals(message: str | None = None):
    """SIGINT / SIGTERM caught as a `StopRequest` while the block runs (`message`: what the
    first one makes the program say)."""
    stop = StopRequest(message)
    old = {s: signal.signal(s, stop.handle) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def kit_from_args(args: argparse.Namespace, node: int | None = None):
    """The program's kit (`swarm.kit.load`) from ``--keys``, or one clear line."""
    from skyfleet.swarm.kit import load

    try:
        return load(args.keys, node)
    except ValueError as err:
        raise UsageError(f"--keys: {err}") from None


def gcs_sysid_from_args(args: argparse.Namespace) -> int:
    """``--gcs-sysid``: a MAVLink system id, 1..255, or one clear line."""
    v = count("--gcs-sysid", getattr(args, "gcs_sysid", "255"), 1)
    if v is None or v > 255:
        raise UsageError(f"--gcs-sysid = {args.gcs_sysid!r}: expected a system id in 1..255")
    return v


def scheme_from_args(args: argparse.Namespace):
    """The scheme of ``--scheme`` (and ``--policy`` for a learned one), or one clear line."""
    from skyfleet.brain.schemes import make_scheme, scheme_class, scheme_names

    if args.scheme not in scheme_names():
        raise UsageError(f"--scheme = {args.scheme!r}: expected one of {', '.join(scheme_names())}")
    learned = getattr(scheme_class(args.scheme), "needs_policy", False)
    if args.policy and not learned:
        raise UsageError(f"--policy: scheme {args.scheme!r} does not take trained weights")
    if learned and args.policy:
        return make_scheme(args.scheme, policy=args.policy)
    return make_scheme(args.scheme)


def progress_bar(total: int, unit: str, enabled: bool) -> tqdm:
    """A progress bar on stderr (off when not `enabled`)."""
    return tqdm(total=total, unit=unit, disable=not enabled, file=sys.stderr, dynamic_ncols=True)
