"""The vehicle link's foundations: geodesy by hand and the lockstep file against the vehicles'
own code.
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from skyfleet.config import FlightConfig
from skyfleet.flight.geo import enu_to_geodetic, geodetic_to_enu
from skyfleet.flight.lockstep import TICK_S, LockstepDriver, create_lockstep_file

CFG = FlightConfig()
ORIGIN = (CFG.origin_lat_deg, CFG.origin_lon_deg, CFG.origin_alt_m)


# ===================================================================================== geodesy
def test_geo_hand_values_at_the_equator():
    # One degree of latitude / longitude at the equator: a(1 − e²)·π/180 and a·π/180.
    lat, lon, alt = enu_to_geodetic(111_319.4908, 110_574.2758, 5.0, 0.0, 0.0, 100.0)
    assert lat == pytest.approx(1.0, abs=1e-9)
    assert lon == pytest.approx(1.0, abs=1e-9)
    assert alt == 105.0
    e, n, u = geodetic_to_enu(1.0, 1.0, 105.0, 0.0, 0.0, 100.0)
    assert (e, n, u) == pytest.approx((111_319.4908, 110_574.2758, 5.0), abs=1e-3)


def test_geo_round_trip_and_same_as_the_sitl_command():
    from skyfleet.commands.sitl import enu_to_geodetic as command_enu_to_geodetic

    rng = np.random.default_rng(0)
    for east, north, up in rng.uniform([-5000, -5000, -100], [5000, 5000, 500], (200, 3)):
        geo = enu_to_geodetic(east, north, up, *ORIGIN)
        assert geo == command_enu_to_geodetic(east, north, up, *ORIGIN)
        back = geodetic_to_enu(*geo, *ORIGIN)
        assert np.abs(np.subtract(back, (east, north, up))).max() < 1e-3


# ============================================================================== lockstep file
def test_lockstep_file_both_sides_agree(tmp_path):
    from sitl.clock import LockstepClock
    from sitl.clock import create_lockstep_file as sitl_create

    ours, theirs = tmp_path / "ours", tmp_path / "theirs"
    create_lockstep_file(ours, 3)
    sitl_create(theirs, 3)
    assert ours.read_bytes() == theirs.read_bytes()
    assert ours.read_bytes()[:8] == b"SKYCLK01" and len(ours.read_bytes()) == 24 + 3 * 8

    drv = LockstepDriver(theirs)
    clocks = [LockstepClock(theirs, i, quantum_s=0.1) for i in range(3)]
    try:
        assert drv.count == 3 and drv.limit() == math.inf
        np.testing.assert_array_equal(drv.times(), [0.0, 0.0, 0.0])
        clocks[0].publish(0.5)
        clocks[1].publish(0.25)
        clocks[2].publish(0.3)
        np.testing.assert_array_equal(drv.times(), [0.5, 0.25, 0.3])
        assert drv.slowest() == 0.25
        assert clocks[1].allowed_s(0.25) == pytest.approx(0.35)  # quantum ahead of slowest
        drv.set_limit(0.3)
        assert clocks[1].allowed_s(0.25) == 0.3  # the driver's cap binds
        assert not drv.wait_until(0.3, timeout_s=0.01)
        clocks[1].close()  # an exited vehicle reads +inf and no longer holds anyone back
        assert drv.times()[1] == math.inf
        assert drv.wait_until(0.3, timeout_s=0.01)
        assert struct.unpack_from("<d", theirs.read_bytes(), 16)[0] == 0.3
    finally:
        for c in (clocks[0], clocks[2]):
            c.close()
        drv.close()
    assert TICK_S == pytest.approx(0.02)


def test_lockstep_driver_refuses_other_files(tmp_path):
    bad = tmp_path / "bad"
    bad.write_bytes(b"NOTCLOCK" + bytes(40))
    with pytest.raises(ValueError, match="not a lockstep clock file"):
        LockstepDriver(bad)
