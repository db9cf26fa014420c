"""Fuzz the endpoint: mutated MAVLink frames (CRC recomputed after mutation, so they pass the
CRC check and reach the decoder) and raw garbage. The vehicle must not crash, change state,
or miss heartbeats; bad frames are counted in SYS_STATUS.errors_comm.

A mutated frame that happens to decode as a valid state-changing message addressed to this
vehicle (a real ARM command, say) is something a correct autopilot should obey, so the
generator replaces such frames with garbage; everything else goes out as mutated.
"""

from __future__ import annotations

import random
import socket
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink
from sitl_helpers import VehicleProcess, command, connect, gcs_heartbeat, latest, recv

GUIDED = 4
STATEFUL = {
    "COMMAND_LONG",
    "COMMAND_INT",
    "SET_MODE",
    "PARAM_SET",
    "MISSION_COUNT",
    "MISSION_ITEM",
    "MISSION_ITEM_INT",
    "MISSION_CLEAR_ALL",
    "SET_POSITION_TARGET_LOCAL_NED",
    "SET_POSITION_TARGET_GLOBAL_INT",
    "REQUEST_DATA_STREAM",
    "MISSION_REQUEST_LIST",
    "PARAM_REQUEST_LIST",
    "MISSION_REQUEST_INT",
    "MISSION_REQUEST",
    "PARAM_REQUEST_READ",
}
"""Types that change state (or make the vehicle answer in bulk) when well-formed and for us."""


def _seed_frames() -> list[bytes]:
    mav = mavlink.MAVLink(None, 255, 190)
    nan = float("nan")
    msgs = [
        mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0),
        mav.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0),
        mav.command_long_encode(1, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 30),
        mav.command_int_encode(1, 1, 6, mavlink.MAV_CMD_DO_SET_MODE, 0, 0, 1, 6, 0, 0, 0, 0, 0),
        mav.set_mode_encode(1, 1, 9),
        mav.param_set_encode(1, 1, b"GUID_TIMEOUT", 1.0, mavlink.MAV_PARAM_TYPE_REAL32),
        mav.set_position_target_local_ned_encode(
            0, 1, 1, 1, 0xDC7, 0, 0, 0, 5, 0, 0, 0, 0, 0, 0, 0
        ),
        mav.set_position_target_local_ned_encode(
            0, 1, 1, 1, 0xDC7, 0, 0, 0, nan, 0, 0, 0, 0, 0, 0, 0
        ),
        mav.set_position_target_global_int_encode(
            0, 1, 1, 6, 0xDF8, 473977420, 85455940, 20, 0, 0, 0, 0, 0, 0, 0, 0
        ),
        mav.mission_count_encode(1, 1, 3, 0),
        mav.mission_item_int_encode(1, 1, 0, 6, 16, 0, 1, 0, 0, 0, 0, 473977420, 85455940, 20, 0),
        mav.request_data_stream_encode(1, 1, 0, 50, 1),
        mav.param_request_read_encode(1, 1, b"RTL_ALT", -1),
        mav.timesync_encode(0, 42),
        mav.statustext_encode(6, b"hello"),
    ]
    return [bytes(m.pack(mav)) for m in msgs]


def _crc(frame: bytearray, msgid: int, payload_end: int) -> bytes:
    entry = mavlink.mavlink_map.get(msgid)
    extra = entry.crc_extra if entry is not None else random.randrange(256)
    crc = mavlink.x25crc(frame[1:payload_end])
    crc.accumulate(bytes([extra]))
    return crc.crc.to_bytes(2, "little")


def _mutate(rng: random.Random, seed: bytes) -> bytes:
    f = bytearray(seed)
    kind = rng.random()
    if kind < 0.15:  # raw garbage, sometimes starting like a frame
        n = rng.randrange(0, 300)
        g = bytearray(rng.randbytes(n))
        if g and rng.random() < 0.5:
            g[0] = rng.choice((0xFD, 0xFE))
        return bytes(g)
    if kind < 0.25:  # truncated or extended, CRC untouched (so: bad CRC or wrong length)
        return (
            bytes(f[: rng.randrange(1, len(f))])
            if rng.random() < 0.6
            else bytes(f + rng.randbytes(8))
        )
    # byte flips anywhere in header and payload, then a CRC that matches the mutated frame
    body = f[:-2]
    for _ in range(rng.randrange(1, 5)):
        i = rng.randrange(1, len(body))
        body[i] = rng.randrange(256) if rng.random() < 0.7 else body[i] ^ (1 << rng.randrange(8))
    if rng.random() < 0.2:  # lie about the length
        body[1] = rng.randrange(256)
    if body[0] == 0xFD and len(body) >= 10:
        msgid = body[7] | body[8] << 8 | body[9] << 16
        plen = body[1]
        body = body[: 10 + plen] + bytearray(max(0, 10 + plen - len(body)))
        if rng.random() < 0.1:
            body[2] = rng.choice((1, 2, 0x80))  # incompat flags: signed or unknown
        return bytes(body + _crc(body, msgid, len(body)))
    return bytes(body + rng.randbytes(2))


def _is_stateful_for_us(frame: bytes) -> bool:
    p = mavlink.MAVLink(None)
    p.robust_parsing = True
    try:
        msgs = p.parse_buffer(frame) or []
    except Exception:
        return False
    for m in msgs:
        if m.get_type() in STATEFUL and getattr(m, "target_system", 0) in (0, 1):
            return True
    return False


def frames(n: int, seed: int = 1234):
    rng = random.Random(seed)
    seeds = _seed_frames()
    for _ in range(n):
        f = _mutate(rng, rng.choice(seeds))
        while _is_stateful_for_us(f):
            f = bytes(rng.randbytes(rng.randrange(1, 64)))
        yield f


def _snapshot(conn):
    conn.mav.param_request_list_send(1, 1)
    params = {}
    while True:
        m = recv(conn, "PARAM_VALUE", 3.0)
        if m is None:
            break
        params[m.param_id] = m.param_value
        if len(params) == m.param_count:
            break
    conn.mav.mission_request_list_send(1, 1, 0)
    count = recv(conn, "MISSION_COUNT", 3.0).count
    hb = latest(conn, "HEARTBEAT", 3.0)
    pos = latest(conn, "LOCAL_POSITION_NED", 3.0)
    return (
        params,
        count,
        hb.base_mode,
        hb.custom_mode,
        (round(pos.x, 1), round(pos.y, 1), round(pos.z, 1)),
    )


def run_fuzz(n_frames: int, rate_hz: float) -> None:
    v = VehicleProcess(speedup=1.0)
    try:
        conn = connect(v.port)
        before = _snapshot(conn)
        err0 = recv(conn, "SYS_STATUS", 3.0).errors_comm
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        raw.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        beats = []
        t_start = time.monotonic()
        batch = 100
        gen = frames(n_frames)
        sent = 0
        last_gcs = 0.0
        while sent < n_frames:
            for f in [next(gen) for _ in range(min(batch, n_frames - sent))]:
                raw.sendto(f, ("127.0.0.1", v.port))
            sent += batch
            if time.monotonic() - last_gcs > 0.5:
                gcs_heartbeat(conn)
                last_gcs = time.monotonic()
            while (m := conn.recv_match(blocking=False)) is not None:
                if m.get_type() == "HEARTBEAT":
                    beats.append(time.monotonic())
            pause = t_start + sent / rate_hz - time.monotonic()
            if pause > 0:
                time.sleep(pause)
            assert v.alive(), "vehicle process died"
        duration = time.monotonic() - t_start
        end = time.monotonic() + 1.5
        while time.monotonic() < end:
            m = recv(conn, "HEARTBEAT", 0.5)
            if m is not None:
                beats.append(time.monotonic())
        raw.close()
        assert v.alive()
        gaps = [b - a for a, b in zip(beats, beats[1:], strict=False)]
        assert len(beats) >= int(duration) and max(gaps) < 1.6, (len(beats), duration, max(gaps))
        after = _snapshot(conn)
        assert after == before
        assert after[2] & mavlink.MAV_MODE_FLAG_SAFETY_ARMED == 0
        st = recv(conn, "SYS_STATUS", 3.0)
        assert st.errors_comm - err0 > n_frames // 10 or st.errors_comm == 65535
        # Still a working autopilot.
        assert command(conn, 31999).result == mavlink.MAV_RESULT_UNSUPPORTED
        conn.close()
    finally:
        err = v.stop()
    assert "Traceback" not in err, err


def test_generator_mutates_and_recomputes_crc():
    fs = list(frames(2000))
    p = mavlink.MAVLink(None)
    p.robust_parsing = True
    decoded_after_mutation = 0
    for f in fs:
        try:
            ms = p.parse_buffer(f) or []
        except Exception:
            ms = []
        p.buf, p.buf_index = bytearray(), 0
        decoded_after_mutation += sum(m.get_type() not in ("BAD_DATA", "UNKNOWN") for m in ms)
    # A good share pass CRC and decode (so the handlers see them), none is a command for us.
    assert decoded_after_mutation > 100
    assert not any(_is_stateful_for_us(f) for f in fs)


def test_fuzz_5k_frames_no_crash_no_state_change():
    run_fuzz(5_000, rate_hz=2_500.0)


@pytest.mark.slow
def test_fuzz_100k_frames_no_crash_no_state_change():
    run_fuzz(100_000, rate_hz=3_000.0)
