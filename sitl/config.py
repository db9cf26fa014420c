"""What a vehicle is told on its command line (`VehicleConfig`, `Fence`) and the loop rates."""

from __future__ import annotations

from dataclasses import dataclass

TICK_HZ = 50.0
"""Rate of mode logic, failsafes and telemetry scheduling (= the velocity loop)."""
LOCKSTEP_QUANTUM_S = 0.1
"""Under lockstep a vehicle may run this far (5 ticks) ahead of the slowest one."""
AUTOPILOT_NAMES = ("ardupilot", "px4")
READY_AFTER_S = 4.0
"""Boot to ready on the ground (home set, 3D fix, pre-arm checks pass), sim s: a stock
ArduCopter SITL refuses to arm for its first seconds ("AHRS: waiting for home")."""
"""`--autopilot` choices: whose mode encoding and mode rules the vehicle speaks."""


@dataclass(frozen=True)
class Fence:
    """The scenario area as a geofence: a rectangle east × north from a geodetic corner."""

    corner_lat_deg: float
    corner_lon_deg: float
    size_east_m: float
    size_north_m: float

    def __post_init__(self) -> None:
        if not (self.size_east_m > 0 and self.size_north_m > 0):
            raise ValueError(
                f"fence size {self.size_east_m} x {self.size_north_m} m: both must be > 0"
            )


@dataclass(frozen=True)
class VehicleConfig:
    """Everything a vehicle process is told on its command line."""

    instance: int = 0
    """Instance number I: port = base_port + 10 I, sysid = I + 1."""
    base_port: int = 14550
    bind_host: str = "127.0.0.1"
    lat_deg: float = 47.397742
    """Spawn point (and home) latitude, deg."""
    lon_deg: float = 8.545594
    """Spawn point (and home) longitude, deg."""
    ground_alt_m: float = 488.0
    """Terrain altitude AMSL at the spawn point, m."""
    spawn_agl_m: float = 0.0
    """0: spawn disarmed on the ground; > 0: spawn armed, hovering at this height in LOITER."""
    yaw_deg: float = 0.0
    """Initial heading, deg from north."""
    physics_hz: float = 250.0
    speedup: float = 1.0
    """Sim time per wall time (ignored under lockstep)."""
    lockstep_file: str | None = None
    lockstep_index: int = 0
    v_max_mps: float = 25.0
    """v_max: the largest accepted velocity setpoint and the speed limit, m/s."""
    fence: Fence | None = None
    extra_out: tuple[tuple[str, int], ...] = ()
    """Extra destinations that always get telemetry (ArduPilot SITL's --out)."""
    autopilot: str = "ardupilot"
    """Whose mode encoding and mode rules: one of AUTOPILOT_NAMES."""
    stream_all: bool = False
    """Stream the default telemetry set to every peer unasked (the old, lenient behaviour).
    False: as a stock ArduCopter, nothing but HEARTBEAT until a client asks (SET_MESSAGE_INTERVAL,
    REQUEST_DATA_STREAM, MAV_CMD_REQUEST_MESSAGE); a PX4-encoded vehicle streams PX4's
    defaults either way."""
    ready_after_s: float = READY_AFTER_S
    """Sim seconds after boot before a vehicle on the ground has its home and a 3D fix and may
    arm (as ArduCopter's EKF and GPS settle); a vehicle spawned in the air is ready at once."""
    tcp_port: int | None = None
    """Also take MAVLink over TCP connections on this port (ArduPilot SITL's serial0, 5760)."""
    params: tuple[tuple[str, float], ...] = ()
    """Parameter values at boot (name, value), as ArduPilot SITL's ``--defaults`` file."""
    signing_key: bytes | None = None
    """MAVLink 2 signing key (32 bytes): sign what is sent, refuse what is not signed with it
    (`sitl.signing`); None: an unsigned link until a SETUP_SIGNING sets one."""

    def __post_init__(self) -> None:
        if not (0.0 <= self.ready_after_s <= 600.0):
            raise ValueError(f"ready_after_s = {self.ready_after_s}: must be in [0, 600] s")
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise ValueError(f"signing key of {len(self.signing_key)} bytes: expected 32")
        if not (0 <= self.instance <= 254):
            raise ValueError(
                f"instance = {self.instance}: must be in 0..254 (sysid = instance + 1)"
            )
        port = self.base_port + 10 * self.instance
        if not (1024 <= self.base_port and port <= 65535):
            raise ValueError(
                f"base_port = {self.base_port}, instance {self.instance}: "
                f"port {port} outside 1024..65535"
            )
        if not (-90 < self.lat_deg < 90 and -180 <= self.lon_deg <= 180):
            raise ValueError(f"spawn ({self.lat_deg}, {self.lon_deg}) is not a lat/lon in degrees")
        if not (0.0 <= self.spawn_agl_m <= 1000.0):
            raise ValueError(f"spawn_agl_m = {self.spawn_agl_m}: must be in [0, 1000] m")
        if not (0.0 < self.v_max_mps <= 100.0):
            raise ValueError(f"v_max_mps = {self.v_max_mps}: must be in (0, 100] m/s")
        if self.autopilot not in AUTOPILOT_NAMES:
            raise ValueError(f"autopilot {self.autopilot!r}: one of {', '.join(AUTOPILOT_NAMES)}")
        if self.physics_hz % TICK_HZ:
            raise ValueError(f"physics_hz = {self.physics_hz} must be a multiple of {TICK_HZ:g} Hz")

    @property
    def port(self) -> int:
        return self.base_port + 10 * self.instance

    @property
    def sysid(self) -> int:
        return self.instance + 1
