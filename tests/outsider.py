"""An outsider on the swarm's network: a process that holds no member key floods every UDP port
on 127.0.0.1 that opened after it started (the swarm's agents, router, vehicles and vehicle
link) with unsigned, forged, replayed, far-future, malformed, MAVLink 1, unknown-id and
spoofed-system-id frames, and autopilot commands (mode LAND, disarm, PARAM_SET).

    python tests/outsider.py --seconds S --rate FRAMES_PER_S

It runs until killed or S seconds pass, then prints {"sent": …, "ports": […]} on stdout
(on SIGTERM too). Used by tests/test_swarm_outsider.py and tests/test_swarm_nodes.py
(`launch` / `finish`).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import time

from pymavlink.dialects.v20 import common

from skyfleet.comms import dialect


def udp_ports() -> set[int]:
    """Local ports of the IPv4 UDP sockets bound on 127.0.0.1 (or any address)."""
    ports = set()
    with open("/proc/net/udp") as f:
        next(f)
        for line in f:
            local = line.split()[1]
            host, port = local.split(":")
            if host in ("0100007F", "00000000"):
                ports.add(int(port, 16))
    return ports


def frames(mod) -> list[bytes]:
    """One round of the attack's frames."""
    out = []
    plain = mod.MAVLink(None, srcSystem=2, srcComponent=191)
    beacon = mod.MAVLink_sky_beacon_message(0, 1, 0, 0, 0, 0, 0, 0, 0, 1e9, 1e9, 0, 0, 0)
    out.append(bytes(beacon.pack(plain)))  # unsigned, claiming node 1
    for sysid, future in ((254, 0.0), (3, 55.0), (2, 0.0)):  # ground gateway; a member
        forger = mod.MAVLink(None, srcSystem=sysid, srcComponent=191)
        forger.signing.secret_key = os.urandom(32)  # no member key: a guess
        forger.signing.sign_outgoing = True
        forger.signing.timestamp = int((time.time() + future - 1_420_070_400) * 100_000)
        task = mod.MAVLink_sky_task_message(0, 7, 0, sysid - 1, 8_000_000, 1_000_000_000, 1.0)
        result = mod.MAVLink_sky_offload_result_message(7, 0, sysid - 1, bytes(32), 0.1)
        for m in (task, result):
            f = bytes(m.pack(forger))
            out += [f, f]  # the second is a replay
            out.append(f[: len(f) // 2])  # truncated
    v1 = common.MAVLink(None, srcSystem=9, srcComponent=1)
    hb = v1.heartbeat_encode(6, 8, 0, 0, 0)
    v1_frame = bytearray(hb.pack(v1))
    v1_frame[0] = 0xFE  # a MAVLink 1 magic on a v2 body: malformed either way
    out.append(bytes(v1_frame))
    out.append(os.urandom(40))  # garbage
    unknown = bytearray(bytes(beacon.pack(plain)))
    unknown[7:10] = (60_000).to_bytes(3, "little")  # a message id nobody defines
    out.append(bytes(unknown))
    gcs = common.MAVLink(None, srcSystem=200, srcComponent=190)
    land = gcs.command_long_encode(0, 0, common.MAV_CMD_DO_SET_MODE, 0, 1, 9, 0, 0, 0, 0, 0)
    disarm = gcs.command_long_encode(
        0, 0, common.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0
    )
    param = gcs.param_set_encode(0, 0, b"ANGLE_MAX", 1000.0, common.MAV_PARAM_TYPE_REAL32)
    out += [bytes(m.pack(gcs)) for m in (land, disarm, param)]
    return out


def launch(rate: float = 3000.0) -> subprocess.Popen:
    """This script as a process, flooding from now on (returns once it is ready)."""
    p = subprocess.Popen(
        [sys.executable, __file__, "--seconds", "600", "--rate", str(rate)],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert p.stdout is not None and p.stdout.readline().strip() == "ready"
    return p


def finish(p: subprocess.Popen) -> dict:
    """Stop a `launch`ed flood; what it sent and the ports it hit."""
    p.terminate()
    out, _ = p.communicate(timeout=30)
    return json.loads(out.strip().splitlines()[-1])


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--rate", type=float, default=300.0, help="frames per second, all ports")
    p.add_argument("--spare", type=int, action="append", default=[], help="a port left alone")
    args = p.parse_args()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    before = udp_ports() | {sock.getsockname()[1]} | set(args.spare)
    mod = dialect.load()
    stop = {"now": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.update(now=True))
    sent, hit = 0, set()
    print("ready", flush=True)
    end = time.monotonic() + args.seconds
    next_scan = 0.0
    targets: list[int] = []
    while not stop["now"] and time.monotonic() < end:
        if time.monotonic() >= next_scan:
            targets = sorted(udp_ports() - before)
            next_scan = time.monotonic() + 0.25
        if not targets:
            time.sleep(0.01)
            continue
        batch = frames(mod)
        for port in targets:
            for f in batch:
                try:
                    sock.sendto(f, ("127.0.0.1", port))
                    sent += 1
                except OSError:
                    pass
            hit.add(port)
        time.sleep(len(batch) * len(targets) / args.rate)
    print(json.dumps({"sent": sent, "ports": sorted(hit)}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
