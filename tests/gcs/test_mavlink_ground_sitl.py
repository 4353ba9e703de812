"""The ground station's own ``rtl`` command against the real SITL vehicle: home, then landed.

The vehicle (a ``coopsar sim vehicle`` process) sends to the station's UDP port as PX4 SITL
sends to a GCS on 14550. A separate pymavlink pilot arms it, takes off and flies it away
in OFFBOARD; then :meth:`GroundStation.command` sends ``rtl`` and the station's own view of
the vehicle shows it acknowledged, in AUTO.RTL, back over its take-off point and landed.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable

import pytest

from gcs.mavlink_ground import GroundStation
from tests.sim.sitl.vehicle_proc import sitl_vehicle

pytestmark = pytest.mark.integration

RTL_MODE = (4 << 16) | (5 << 24)  # PX4 AUTO.RTL


def _until(pred: Callable[[], bool], timeout: float, what: str, pump: Callable[[], None] | None = None) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pump is not None:
            pump()
        if pred():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def test_ground_station_rtl_returns_the_sitl_home_and_lands_it() -> None:
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    mav = mavutil.mavlink
    with GroundStation(port=0) as station, sitl_vehicle(mavlink=f"udpout:127.0.0.1:{station.port}") as info:
        _until(lambda: 1 in station.vehicles and station.vehicles[1].position is not None, 20, "the vehicle at the GCS")
        home = station.vehicles[1].position
        assert home is not None

        pilot = mavutil.mavlink_connection(f"udpout:127.0.0.1:{info['mavlink']['port']}", source_system=250)
        pilot.mav.heartbeat_send(mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        assert pilot.wait_heartbeat(timeout=20) is not None
        last = [0.0]

        def stream() -> None:
            pilot.recv_match(blocking=False)
            if time.monotonic() - last[0] > 0.05:
                last[0] = time.monotonic()
                ignore = 0b0000_1101_1100_0111  # velocity only, hold yaw
                pilot.mav.set_position_target_local_ned_send(
                    0, 1, 1, mav.MAV_FRAME_LOCAL_NED, ignore, 0, 0, 0, 0.0, 0.6, 0.0, 0, 0, 0, 0, 0
                )

        try:
            pilot.mav.command_long_send(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            _until(lambda: station.vehicles[1].armed, 10, "armed")
            nan = math.nan
            pilot.mav.command_long_send(1, 1, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, nan, nan, nan, 1.0)
            _until(lambda: station.vehicles[1].position[2] > home[2] + 0.8, 20, "the climb")
            t0 = time.monotonic()
            _until(lambda: time.monotonic() - t0 > 0.8, 5, "a second of setpoint stream", pump=stream)
            pilot.mav.command_long_send(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)  # OFFBOARD
            _until(lambda: station.vehicles[1].custom_mode == 6 << 16, 10, "OFFBOARD", pump=stream)
            _until(lambda: station.vehicles[1].position[0] > home[0] + 2.0, 20, "flying 2 m east", pump=stream)

            assert station.command("rtl", 1) == [1]
            _until(lambda: station.vehicles[1].custom_mode == RTL_MODE, 10, "AUTO.RTL", pump=stream)
        finally:
            pilot.close()
        v = station.vehicles[1]
        assert v.acks[mav.MAV_CMD_NAV_RETURN_TO_LAUNCH] == mav.MAV_RESULT_ACCEPTED
        _until(lambda: station.vehicles[1].landed == "on_ground", 40, "the landing at home")
        _until(lambda: not station.vehicles[1].armed, 15, "auto-disarm")
        end = station.vehicles[1].position
        assert end is not None
        assert math.hypot(end[0] - home[0], end[1] - home[1]) < 0.35, f"landed at {end}, home {home}"
