"""MAVSDK (the native ``mavsdk`` >= 4 binding, an unmodified MAVLink client) flies the SITL vehicle.

The vehicle is a real ``coopsar sim vehicle`` process; MAVSDK connects to it as a ground
station over UDP and runs the steps a PX4 user would: connect, arm, take off, offboard
velocity (with the setpoint stream started a second before ``Offboard.start``, as PX4
requires), return to launch (flies home and lands), and a second flight that lands on
``Action.land``. Every step is checked on MAVSDK's own telemetry.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from tests.sim.sitl.vehicle_proc import sitl_vehicle

mavsdk = pytest.importorskip("mavsdk", minversion="4")
from mavsdk.plugins.action import Action  # noqa: E402
from mavsdk.plugins.offboard import Offboard, VelocityBodyYawspeed  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, LandedState, Telemetry  # noqa: E402

pytestmark = pytest.mark.integration


def _until(pred: Callable[[], bool], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


@pytest.fixture
def drone() -> Iterator[tuple[Any, Telemetry, Action, Offboard]]:
    with sitl_vehicle(speed=2.0) as info:
        sdk = mavsdk.Mavsdk(mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION))
        try:
            result = sdk.add_any_connection(f"udpout://127.0.0.1:{info['mavlink']['port']}")
            assert result == mavsdk.ConnectionResult.SUCCESS
            system = sdk.first_autopilot(20.0)
            assert system is not None, "MAVSDK found no autopilot"
            yield system, Telemetry(system), Action(system), Offboard(system)
        finally:
            sdk.destroy()


def test_mavsdk_flies_connect_arm_takeoff_offboard_rtl_land(drone: tuple[Any, Telemetry, Action, Offboard]) -> None:
    system, tel, action, offboard = drone
    # connect
    assert system.get_system_id() == 1 and system.autopilot_type() == mavsdk.Autopilot.PX4
    _until(lambda: tel.landed_state() == LandedState.ON_GROUND, 10, "on ground")
    _until(lambda: tel.health().is_home_position_ok, 10, "home position")
    home = tel.home()
    assert abs(home.latitude_deg - 47.397742) < 1e-6 and abs(home.longitude_deg - 8.545594) < 1e-6

    # arm (MAVSDK sends NaN in the unused params: the vehicle must not choke on them)
    action.arm()
    _until(tel.armed, 5, "armed")

    # take off (NAV_TAKEOFF, NaN altitude: MIS_TAKEOFF_ALT = 1 m)
    action.takeoff()
    _until(lambda: tel.position_velocity_ned().position.down_m < -0.8, 20, "the climb")
    _until(lambda: tel.landed_state() == LandedState.IN_AIR, 10, "in air")

    # offboard velocity: stream first (MAVSDK sends at 20 Hz once a setpoint is set), then start
    offboard.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0))
    time.sleep(1.2)
    offboard.start()
    _until(lambda: tel.flight_mode() == FlightMode.OFFBOARD, 5, "OFFBOARD")
    start = tel.position_velocity_ned().position
    offboard.set_velocity_body(VelocityBodyYawspeed(0.6, 0.0, 0.0, 0.0))  # uav1 faces east
    _until(lambda: tel.position_velocity_ned().position.east_m - start.east_m > 1.0, 20, "moving east")
    assert abs(tel.position_velocity_ned().position.north_m - start.north_m) < 0.3

    # return to launch: flies home, lands there and disarms
    action.return_to_launch()
    _until(lambda: tel.flight_mode() == FlightMode.RETURN_TO_LAUNCH, 5, "RETURN_TO_LAUNCH")
    _until(lambda: tel.landed_state() == LandedState.ON_GROUND, 40, "the RTL landing")
    _until(lambda: not tel.armed(), 15, "auto-disarm after the RTL landing")
    end = tel.position_velocity_ned().position
    assert math.hypot(end.north_m, end.east_m) < 0.35, f"landed at {end.north_m:.2f} N {end.east_m:.2f} E"

    # land: a second flight ended by Action.land
    action.arm()
    _until(tel.armed, 5, "armed again")
    action.takeoff()
    _until(lambda: tel.landed_state() == LandedState.IN_AIR, 20, "in air again")
    action.land()
    _until(lambda: tel.flight_mode() == FlightMode.LAND, 5, "LAND")
    _until(lambda: tel.landed_state() == LandedState.ON_GROUND, 30, "touchdown")
    _until(lambda: not tel.armed(), 15, "auto-disarm after landing")
