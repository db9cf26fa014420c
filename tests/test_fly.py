"""`skyfleet fly`: the pure parts by hand (autopilot detection and encodings, PX4's AMSL
take-off, the agent's clock, the fault rules, the observation), then real flights over UDP
against `python -m sitl` vehicles at a 6x speed-up, each run as `python -c` so the test can see
that torch was never imported: ArduCopter from the ground, PX4 taken over in the air, and a
lost link through a UDP proxy that also records every setpoint fly sends.

Tolerances (stated): the test actor asks for a constant (5, 3) m/s, so the fastest horizontal
speed seen is at least hypot(5, 3) − 0.5 = 5.33 m/s and at most 1.5 × 5.83 m/s (the vehicle
overshoots the first step — measured 7.7 m/s — as its guided-velocity leash catches up);
≥ 30 s of decisions at slot 2.5 s is ≥ 12 decisions; after a link is cut, fly declares it lost
within LINK_TIMEOUT_S (1 s wall: the vehicle runs faster than wall time) and from then on
every setpoint it sends is exactly zero — the test allows 0.5 s of slack on top for a loaded
machine.
"""

from __future__ import annotations

import json
import math
import select
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2
from sitl_helpers import REPO, VehicleProcess

from skyfleet.brain.export import load_actor, save_actor
from skyfleet.brain.policy import bundled_path
from skyfleet.cli import main as cli_main
from skyfleet.config import FlightConfig, load_scenario
from skyfleet.flight.autopilots import (
    ARDUPILOT,
    PX4,
    detect,
    home_amsl_from_position,
    px4_mode,
    takeoff_param7,
)
from skyfleet.flight.geo import enu_to_geodetic
from skyfleet.flight.mavlink_fleet import TelemetryState
from skyfleet.lacnet.world import Hardware
from skyfleet.swarm.faults import (
    FLY,
    HOLD,
    LAND,
    LINK_TIMEOUT_S,
    FaultMonitor,
    check_bounds,
    check_controls,
)
from skyfleet.swarm.solo import OwnObservation, VehicleClock

CFG = FlightConfig()
SPEEDUP = 6.0
V_TEST = (5.0, 3.0)
"""The test actor's constant velocity (east, north), m/s."""


# ============================================================================ autopilots
def _hb(autopilot: int, custom_mode: int, armed: bool = False):
    base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    base |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
    return mavlink2.MAVLink_heartbeat_message(2, autopilot, base, custom_mode, 4, 3)


def test_autopilot_detected_from_the_heartbeat():
    assert detect(mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA) is ARDUPILOT
    assert detect(mavlink2.MAV_AUTOPILOT_PX4) is PX4
    assert detect(mavlink2.MAV_AUTOPILOT_GENERIC) is ARDUPILOT  # the link's old default
    assert detect(mavlink2.MAV_AUTOPILOT_INVALID) is None  # a GCS or a camera
    st = TelemetryState(CFG, 2)
    st.update(0, _hb(mavlink2.MAV_AUTOPILOT_PX4, px4_mode(6), armed=True), 1.0)
    st.update(1, _hb(mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, 4), 1.0)
    assert [ap.name for ap in st.autopilot] == ["px4", "ardupilot"]
    # another component's heartbeat (autopilot INVALID) changes nothing
    st.update(0, _hb(mavlink2.MAV_AUTOPILOT_INVALID, 0), 1.1)
    assert st.mode[0] == 393216 and st.armed[0] and st.autopilot[0] is PX4


def test_encoding_tables_by_hand():
    # PX4: main << 16 | sub << 24 (docs/sitl.md's table)
    assert (PX4.guided, PX4.hold, PX4.rtl, PX4.land) == (393216, 50593792, 84148224, 100925440)
    assert PX4.mode_command(PX4.guided) == (1.0, 6.0, 0.0)
    assert PX4.mode_command(PX4.hold) == (1.0, 4.0, 3.0)
    assert PX4.is_mode(PX4.guided | 0xABCD, PX4.guided)  # reserved bytes ignored
    assert PX4.is_mode(px4_mode(6, 3), PX4.guided)  # a sub mode outside AUTO is ignored
    assert not PX4.is_mode(PX4.hold, PX4.guided) and not PX4.is_mode(-1, PX4.guided)
    assert PX4.stream_before_guided and not ARDUPILOT.stream_before_guided
    assert (ARDUPILOT.guided, ARDUPILOT.hold, ARDUPILOT.rtl, ARDUPILOT.land) == (4, 5, 6, 9)
    assert ARDUPILOT.mode_command(4) == (1.0, 4.0, 0.0)


def test_px4_takes_off_to_an_amsl_altitude():
    assert takeoff_param7(ARDUPILOT, 30.0, 488.0) == 30.0
    assert takeoff_param7(PX4, 30.0, 488.0) == 518.0
    with pytest.raises(ValueError, match="home altitude unknown"):
        takeoff_param7(PX4, 30.0, math.nan)
    assert home_amsl_from_position(518_000, 30_000) == pytest.approx(488.0)
    st = TelemetryState(CFG, 1)
    lat, lon, alt = enu_to_geodetic(10.0, 20.0, 30.0, 47.0, 8.0, 500.0)
    gpi = mavlink2.MAVLink_global_position_int_message(
        1000, round(lat * 1e7), round(lon * 1e7), 531_500, 31_000, 0, 0, 0, 0
    )
    st.update(0, gpi, 1.0)
    assert st.home_amsl_m[0] == pytest.approx(500.5)  # alt − relative_alt
    home = mavlink2.MAVLink_home_position_message(0, 0, 499_000, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0, 0)
    st.update(0, home, 1.1)
    st.update(0, gpi, 1.2)
    assert st.home_amsl_m[0] == pytest.approx(499.0)  # HOME_POSITION wins, and stays


# ================================================================================ clock
class FakeTime:
    def __init__(self) -> None:
        self.wall = 100.0
        self.vehicle = math.nan

    def __call__(self) -> float:
        return self.wall


def test_vehicle_clock_follows_the_vehicle_and_runs_on_through_a_silence():
    t = FakeTime()
    clock = VehicleClock(wall=t)
    clock.source = lambda: t.vehicle
    assert clock.now() == 0.0  # nothing heard yet
    for k in range(31):  # a vehicle at 4x, reporting every 0.1 s of its time
        t.wall, t.vehicle = 100.0 + 0.025 * k, 50.0 + 0.1 * k
        assert clock.now() == pytest.approx(t.vehicle)
    assert clock.rate == pytest.approx(4.0)
    t.wall += 0.0125  # half a report period later: interpolated at the measured rate
    assert clock.now() == pytest.approx(53.05)
    t.wall += 10.0  # silent (a stopped vehicle): the clock runs on at 4x
    assert clock.now() == pytest.approx(53.0 + 4.0 * 10.0125)
    t.vehicle = 53.1  # heard again: never backwards, and on from there
    assert clock.now() == pytest.approx(93.05)
    t.wall, t.vehicle = t.wall + 0.025, 53.2
    assert clock.now() == pytest.approx(93.15)
    assert clock.offset_s == pytest.approx(39.95) and clock.rate == pytest.approx(4.0)


# =============================================================================== faults
def test_lost_link_holds_then_lands_once_it_returns():
    mon = FaultMonitor()
    mon.link(0.5, 4.0, at_s=10.0)
    assert mon.action() == FLY
    mon.link(1.01, 4.0, at_s=10.2)  # > 1 s of wall and of vehicle time: lost
    assert mon.action() == HOLD and mon.faults == [{"kind": "lost_link", "at_s": 10.2}]
    mon.link(1.5, 4.0, at_s=10.25)
    assert mon.action() == HOLD and len(mon.faults) == 1  # one fault per outage
    mon.link(0.0, 4.0, at_s=10.3)
    assert mon.action() == LAND  # never flies on after a lost link
    slow = FaultMonitor()
    slow.link(1.5, 0.5, at_s=1.0)  # a vehicle at half speed: 1.5 wall s is 0.75 of its s
    assert slow.action() == FLY
    slow.link(2.1, 0.5, at_s=1.1)
    assert slow.action() == HOLD
    gone = FaultMonitor(give_up_wall_s=5.0)
    gone.link(6.0, 1.0, at_s=3.0)
    assert gone.action() == LAND  # lost too long: land without waiting for it


def test_bad_output_holds_and_repeated_bad_output_lands():
    mon = FaultMonitor(bad_limit=3)
    mon.output("non-finite output", 2.5)
    assert mon.action() == HOLD
    mon.output(None, 5.0)
    assert mon.action() == FLY
    for k in range(3):
        assert mon.action() != LAND
        mon.output("non-finite output", 7.5 + 2.5 * k)
    assert mon.action() == LAND
    assert [f["kind"] for f in mon.faults] == ["bad_output"] * 4
    assert check_controls(np.array([0.1, -1.0, 1.0, 0.0])) is None
    assert check_controls(np.array([np.nan, 0, 0, 0])) == "non-finite output"
    assert "outside" in check_controls(np.array([1.5, 0, 0, 0]))


def test_a_nodes_decision_is_checked_against_the_control_bounds():
    """A node's decisions are physical controls (`lacnet.controls`): finite and within the
    aircraft's bounds, or a bad output (`fly`'s rule: hold, and land after three in a row)."""
    lo, hi = np.array([-10.0, 0.0, 0.1, 1e8]), np.array([10.0, 200.0, 0.5, 1e9])
    assert check_bounds(np.array([10.0, 200.0, 0.5, 1e9]), lo, hi) is None  # the bounds hold
    assert check_bounds(np.array([0.0, np.inf, 0.3, 5e8]), lo, hi) == "non-finite control"
    assert (
        check_bounds(np.array([0.0, 0.0, 0.6, 5e8]), lo, hi) == "control 2 = 0.6 outside [0.1, 0.5]"
    )


def test_lost_mesh_lands_and_no_mesh_is_never_checked():
    mon = FaultMonitor(mesh_timeout_s=7.5)
    mon.mesh(7.0, 7.0)
    assert mon.action() == FLY
    mon.mesh(7.6, 7.6)
    assert mon.action() == LAND and mon.faults[0]["kind"] == "lost_mesh"
    none = FaultMonitor()
    none.mesh(1e6, 1e6)
    assert none.action() == FLY and not none.faults


def test_own_observation_by_layout_names():
    sc = load_scenario("baseline")
    ob = OwnObservation(sc, sc.comms.neighbor_slots)
    lay = ob.layout
    x = ob.build(np.array([500.0, 1000.0, 40.0]), 30.0, np.array([5.0, -2.5, 0.0]))
    own = {n: float(x[lay.own_index(n)]) for n in lay.own_names}
    assert own["x"] == pytest.approx(0.25) and own["y"] == pytest.approx(0.5)
    assert own["altitude"] == pytest.approx(30.0 / sc.flight.altitude_max_m)
    assert own["vx"] == pytest.approx(0.2) and own["vy"] == pytest.approx(-0.1)
    assert own["backlog"] == 0.0 and own["reputation"] == sc.trust.r_init
    cpu = Hardware.draw(sc, sc.seed).cpu_max_hz[0]  # the scenario's aircraft 0
    assert own["cpu_max"] == pytest.approx(cpu / sc.tasks.cpu_max_hz)
    assert own["f_alloc"] == own["cpu_max"]
    assert not x[lay.own.stop :].any()  # no tasks, no neighbours
    assert ob.mask.tolist() == [1] + [0] * sc.comms.neighbor_slots
    assert x.shape == (load_actor(bundled_path()).obs_dim,)


def test_user_mistakes_are_one_line_exit_2(capsys):
    assert cli_main(["fly", "--connect", "nowhere", "--policy", "bundled"]) == 2
    assert "--connect" in capsys.readouterr().err
    assert cli_main(["fly", "--connect", "127.0.0.1:1", "--policy", "ckpt.pt"]) == 2
    assert "expected an exported actor .npz" in capsys.readouterr().err
    argv = ["fly", "--connect", "127.0.0.1:1", "--policy", "bundled", "--duration", "-3"]
    assert cli_main(argv) == 2
    assert "--duration" in capsys.readouterr().err


# ========================================================================== integration
@pytest.fixture(scope="module")
def moving_actor(tmp_path_factory):
    """The bundled actor's shapes with a continuous head that always asks for V_TEST."""
    actor = load_actor(bundled_path())
    arrays = {k: v.copy() for k, v in actor.arrays.items()}
    w, b = "cont_head.layers.1.weight", "cont_head.layers.1.bias"
    arrays[w][:] = 0.0
    v_max = actor.decoding.v_max_mps
    arrays[b][..., 0] = math.atanh(V_TEST[0] / v_max)
    arrays[b][..., 1] = math.atanh(V_TEST[1] / v_max)
    # the velocity action, whatever the bundled actor flies: u is (v_x, v_y) / v_max
    meta = dict(
        actor.meta, hover=False, decoding={**actor.meta["decoding"], "trajectory": "velocity"}
    )
    return str(save_actor(tmp_path_factory.mktemp("actor") / "moving.npz", arrays, meta))


FLY_CODE = (
    "import sys, skyfleet.commands.fly\n"
    "from skyfleet.cli import main\n"
    "rc = main(sys.argv[1:])\n"
    "print('TORCH', 'torch' in sys.modules, file=sys.stderr)\n"
    "sys.exit(rc)\n"
)


def vehicle(agl_m: float, *extra: str) -> VehicleProcess:
    lat, lon, alt = enu_to_geodetic(500.0, 500.0, 0.0, 47.397742, 8.545594, 488.0)
    argv = ["--home", f"{lat!r},{lon!r},{alt!r}", "--spawn-agl-m", str(agl_m), *extra]
    return VehicleProcess(*argv, speedup=SPEEDUP)


VELOCITY = 'flight.trajectory="velocity"'
"""The moving actor's trajectory: fly refuses a scenario whose trajectory is not the actor's."""


def start_fly(port: int | str, policy: str, *extra: str) -> subprocess.Popen:
    url = port if isinstance(port, str) else f"udpout:127.0.0.1:{port}"
    argv = [sys.executable, "-c", FLY_CODE, "fly", "--connect", url]
    argv += ["--policy", policy, "--json", "--set", VELOCITY, *extra]
    return subprocess.Popen(
        argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def finish_fly(proc: subprocess.Popen, timeout_s: float = 90.0) -> dict:
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        pytest.fail(f"fly did not finish in {timeout_s} s: {err[-2000:]}")
    assert "TORCH False" in err, err[-2000:]
    assert proc.returncode == 0, err[-2000:]
    return json.loads(out.strip().splitlines()[-1])


def assert_speed(max_speed_mps: float) -> None:
    v = math.hypot(*V_TEST)
    assert v - 0.5 <= max_speed_mps <= 1.5 * v, max_speed_mps


def test_ardupilot_from_the_ground_flies_30_s_and_lands(moving_actor):
    v = vehicle(0.0)
    try:
        proc = start_fly(v.port, moving_actor, "--duration", "30", "--altitude", "12")
        out = finish_fly(proc)
    finally:
        v.stop()
    assert out["autopilot"] == "ardupilot" and out["took_off"] is True
    assert out["decisions"] >= 12 and out["duration_s"] >= 30.0 - 1e-6
    assert out["faults"] == [] and out["landed"] is True and out["end"] == "done"
    assert_speed(out["max_speed_mps"])
    assert out["setpoint_hz"] >= 10.0 - 0.05


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("transport", ["udpout", "udpin", "tcp"])
@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_a_stock_vehicle_just_started_is_flown_over_each_link(moving_actor, autopilot, transport):
    """A default `python -m sitl` vehicle — streaming nothing unasked (ArduPilot encoding),
    refusing to arm for its first seconds — started just before fly, reached over udpout
    (fly sends first), udpin (fly listens, the vehicle sends to it: `--out`) or tcp (its
    serial0-like listener): fly asks for its telemetry, waits until it is ready, takes off,
    flies and lands it, disarmed."""
    extra = ["--autopilot", autopilot]
    if transport == "udpin":
        port = _free_port(socket.SOCK_DGRAM)
        extra += ["--out", f"127.0.0.1:{port}"]
        url = f"udpin:127.0.0.1:{port}"
    elif transport == "tcp":
        port = _free_port(socket.SOCK_STREAM)
        extra += ["--tcp-port", str(port)]
        url = f"tcp:127.0.0.1:{port}"
    v = vehicle(0.0, *extra)
    try:
        proc = start_fly(v.port if transport == "udpout" else url, moving_actor,
                         "--duration", "8", "--altitude", "4")  # fmt: skip
        out = finish_fly(proc)
    finally:
        v.stop()
    assert out["autopilot"] == autopilot and out["took_off"] is True and out["end"] == "done"
    assert out["landed"] is True and out["faults"] == []
    assert out["decisions"] >= 3
    # the autopilot's own cap read back: sitl's stock WPNAV_SPEED 10 m/s, MPC_XY_VEL_MAX 12
    assert out["autopilot_v_max_mps"] == (10.0 if autopilot == "ardupilot" else 12.0)
    assert out["v_max_mps"] == pytest.approx(out["autopilot_v_max_mps"], rel=1e-4)
    assert out["vehicle_link_timeout_s"] == (3.0 if autopilot == "ardupilot" else 1.0)


def test_px4_in_the_air_taken_over_in_offboard_flies_30_s_and_lands(moving_actor):
    v = vehicle(12.0, "--autopilot", "px4")
    try:
        out = finish_fly(start_fly(v.port, moving_actor, "--duration", "30"))
    finally:
        v.stop()
    assert out["autopilot"] == "px4" and out["took_off"] is False
    assert out["decisions"] >= 12 and out["duration_s"] >= 30.0 - 1e-6
    assert out["faults"] == [] and out["landed"] is True
    assert_speed(out["max_speed_mps"])


class LinkProxy:
    """UDP between fly and a vehicle: forwards both ways, records every velocity setpoint fly
    sends (wall time, |v|), and drops everything either way while the link is cut."""

    def __init__(self, vehicle_port: int) -> None:
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind(("127.0.0.1", 0))
        self.port = self.front.getsockname()[1]
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.back.bind(("127.0.0.1", 0))
        self.vehicle = ("127.0.0.1", vehicle_port)
        self.client: tuple[str, int] | None = None
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True
        self.setpoints: list[tuple[float, float]] = []
        self.cut_from = self.cut_until = -math.inf
        self._stop = False
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def cut(self, seconds: float) -> None:
        self.cut_from = time.monotonic()
        self.cut_until = self.cut_from + seconds

    def _run(self) -> None:
        while not self._stop:
            ready, _, _ = select.select([self.front, self.back], [], [], 0.05)
            cut = self.cut_from <= time.monotonic() < self.cut_until
            for sock in ready:
                data, addr = sock.recvfrom(65535)
                if sock is self.front:
                    self.client = addr
                    self._record(data)
                    if not cut:
                        self.back.sendto(data, self.vehicle)
                elif not cut and self.client is not None:
                    self.front.sendto(data, self.client)

    def _record(self, data: bytes) -> None:
        self.parser.buf, self.parser.buf_index = bytearray(), 0
        for m in self.parser.parse_buffer(data) or []:
            if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
                self.setpoints.append((time.monotonic(), math.hypot(m.vx, m.vy, m.vz)))

    def close(self) -> None:
        self._stop = True
        self.thread.join(2.0)
        self.front.close()
        self.back.close()


def test_lost_link_holds_and_never_flies_on(moving_actor):
    v = vehicle(12.0)
    proxy = LinkProxy(v.port)
    try:
        proc = start_fly(proxy.port, moving_actor, "--duration", "120")
        deadline = time.monotonic() + 60.0
        while not [t for t, s in proxy.setpoints if s > 1.0] and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(1.0)  # flying the actor's velocity for a wall second (6 s of its time)
        proxy.cut(2.0)
        out = finish_fly(proc)
    finally:
        proxy.close()
        v.stop()
    assert [f["kind"] for f in out["faults"]] == ["lost_link"], out["faults"]
    assert out["landed"] is True and out["end"] == "fault" and out["decisions"] >= 1
    before = [s for t, s in proxy.setpoints if t < proxy.cut_from]
    assert max(before) > 5.0  # it was flying
    declared = proxy.cut_from + LINK_TIMEOUT_S + 0.5
    after = [s for t, s in proxy.setpoints if t >= declared]
    assert after, "fly stopped sending setpoints while the link was down"
    assert max(after) == 0.0, "a non-zero velocity was sent after the link was lost"
    during = [t for t, s in proxy.setpoints if declared <= t < proxy.cut_until]
    assert during  # it held (zero setpoints) through the outage, not silence
