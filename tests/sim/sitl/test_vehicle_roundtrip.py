"""SITL round trip with pymavlink's mavutil as a plain, unmodified GCS client.

The vehicle runs as a real process (``python -m coopsar sim vehicle``); the test is the
external client: it arms, takes off, streams body-frame velocity setpoints in OFFBOARD,
sees LOCAL_POSITION_NED move, then stops streaming and watches the failsafe hold, land and
auto-disarm. It also reads the sensor channel with the subscriber the onboard agent uses.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from sim.channel import SensorSubscriber
from tests.sim.sitl.vehicle_proc import sitl_vehicle

pytestmark = pytest.mark.integration

SPEED = 2.0


@pytest.fixture(scope="module")
def vehicle() -> Iterator[dict]:
    with sitl_vehicle("--failsafe-land", "1.0", "--cloud-hz", "2", speed=SPEED, sensors=None) as info:
        yield info


@pytest.fixture(scope="module")
def gcs(vehicle: dict):
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    mavutil.set_dialect("common")
    m = mavutil.mavlink_connection(f"udpout:127.0.0.1:{vehicle['mavlink']['port']}", source_system=255)
    m.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    hb = m.wait_heartbeat(timeout=20)
    assert hb is not None, "no HEARTBEAT from the vehicle"
    yield m
    m.close()


def _wait(m, pred: Callable[[object], bool], types: list[str], timeout: float = 20.0, pump: Callable | None = None):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pump is not None:
            pump()
        msg = m.recv_match(type=types, blocking=True, timeout=0.05)
        if msg is not None and pred(msg):
            return msg
    return None


def _ack(m, command: int, timeout: float = 10.0):
    return _wait(m, lambda a: a.command == command, ["COMMAND_ACK"], timeout)


def test_full_flight_with_failsafe(vehicle: dict, gcs) -> None:
    from pymavlink import mavutil

    mav = mavutil.mavlink
    m = gcs
    assert m.messages["HEARTBEAT"].autopilot == mav.MAV_AUTOPILOT_PX4
    assert m.flightmode == "LOITER"
    assert _wait(m, lambda s: s.landed_state == mav.MAV_LANDED_STATE_ON_GROUND, ["EXTENDED_SYS_STATE"])
    for t in ("SYS_STATUS", "BATTERY_STATUS", "ATTITUDE", "DISTANCE_SENSOR", "LOCAL_POSITION_NED"):
        assert _wait(m, lambda _msg: True, [t]) is not None, f"no {t}"

    # a mode nobody can fly without RC is refused
    m.mav.command_long_send(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 1, 0, 0, 0, 0, 0)
    assert _ack(m, mav.MAV_CMD_DO_SET_MODE).result == mav.MAV_RESULT_UNSUPPORTED

    m.arducopter_arm()
    assert _ack(m, mav.MAV_CMD_COMPONENT_ARM_DISARM).result == mav.MAV_RESULT_ACCEPTED
    assert _wait(m, lambda h: h.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED, ["HEARTBEAT"])

    m.mav.command_long_send(1, 1, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, float("nan"), 0, 0, 1.2)
    assert _ack(m, mav.MAV_CMD_NAV_TAKEOFF).result == mav.MAV_RESULT_ACCEPTED
    lp = _wait(m, lambda p: p.z < -1.0, ["LOCAL_POSITION_NED"], timeout=30)
    assert lp is not None, "did not climb"
    assert _wait(m, lambda s: s.landed_state == mav.MAV_LANDED_STATE_IN_AIR, ["EXTENDED_SYS_STATE"], timeout=20)
    ds = _wait(m, lambda d: d.current_distance > 90, ["DISTANCE_SENSOR"])
    assert ds is not None and ds.orientation == mav.MAV_SENSOR_ROTATION_PITCH_270

    # AUTO.RTL by DO_SET_MODE is flown (already over home: it starts descending), then back to hold
    m.mav.command_long_send(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 5, 0, 0, 0, 0)
    assert _ack(m, mav.MAV_CMD_DO_SET_MODE).result == mav.MAV_RESULT_ACCEPTED
    assert _wait(m, lambda _h: m.flightmode == "RTL", ["HEARTBEAT"])
    m.mav.command_long_send(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 3, 0, 0, 0, 0)
    assert _ack(m, mav.MAV_CMD_DO_SET_MODE).result == mav.MAV_RESULT_ACCEPTED
    assert _wait(m, lambda _h: m.flightmode == "LOITER", ["HEARTBEAT"])

    # offboard is refused without a setpoint stream, accepted with one
    m.set_mode("OFFBOARD")
    assert _ack(m, mav.MAV_CMD_DO_SET_MODE).result == mav.MAV_RESULT_TEMPORARILY_REJECTED
    start = m.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=5)
    last = [0.0]

    def stream() -> None:
        if time.monotonic() - last[0] > 0.05:
            last[0] = time.monotonic()
            ignore = 0b0000_0101_1100_0111  # position, accel, yaw ignored: velocity + yaw rate
            m.mav.set_position_target_local_ned_send(
                0, 1, 1, mav.MAV_FRAME_BODY_NED, ignore, 0, 0, 0, 0.6, 0, 0, 0, 0, 0, 0, 0
            )

    for _ in range(16):  # 0.8 s of wall time = 1.6 s of vehicle time: PX4 wants > 1 s of stream
        stream()
        time.sleep(0.05)
    m.set_mode("OFFBOARD")
    assert _wait(m, lambda a: a.command == mav.MAV_CMD_DO_SET_MODE, ["COMMAND_ACK"], pump=stream).result == 0
    assert _wait(m, lambda _h: m.flightmode == "OFFBOARD", ["HEARTBEAT"], pump=stream)
    moved = _wait(m, lambda p: p.y - start.y > 1.0, ["LOCAL_POSITION_NED"], timeout=20, pump=stream)
    # uav1 faces world +x (east): forward flight increases NED y (east), x (north) stays
    assert moved is not None, "position did not change under the velocity setpoint"
    assert abs(moved.x - start.x) < 0.2
    assert moved.vy > 0.3

    # stop streaming: hold (LOITER) after 0.5 s, land after 1 s more, then auto-disarm
    t_stop = time.monotonic()
    assert _wait(m, lambda _h: m.flightmode == "LOITER", ["HEARTBEAT"], timeout=10)
    assert (time.monotonic() - t_stop) * SPEED >= 0.4
    text = _wait(m, lambda s: "Failsafe" in s.text, ["STATUSTEXT"], timeout=5)
    assert text is not None
    assert _wait(m, lambda _h: m.flightmode == "LAND", ["HEARTBEAT"], timeout=15)
    assert _wait(m, lambda s: s.landed_state == mav.MAV_LANDED_STATE_ON_GROUND, ["EXTENDED_SYS_STATE"], timeout=30)
    assert _wait(m, lambda h: not h.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED, ["HEARTBEAT"], timeout=15)


def test_vision_pose_replaces_slam_then_crash_into_wall(vehicle: dict, gcs) -> None:
    from pymavlink import mavutil

    mav = mavutil.mavlink
    m = gcs
    here = m.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=5)
    assert here is not None
    # a companion pose 0.5 m higher than the estimate (NED z is down): the report follows it
    target_z = here.z - 0.5

    def vision() -> None:
        m.mav.vision_position_estimate_send(int(time.monotonic() * 1e6), here.x, here.y, target_z, 0, 0, 0)

    seen = _wait(m, lambda p: abs(p.z - target_z) < 0.05, ["LOCAL_POSITION_NED"], timeout=10, pump=vision)
    assert seen is not None, "VISION_POSITION_ESTIMATE was not used"
    time.sleep(1.0)
    back = _wait(m, lambda p: abs(p.z - here.z) < 0.25, ["LOCAL_POSITION_NED"], timeout=10)
    assert back is not None, "estimate did not fall back to SLAM after the vision stream stopped"

    # fly north (LOCAL_NED +x) at 1 m/s into the building's north wall: crash state
    _wait(m, lambda h: not h.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED, ["HEARTBEAT"], timeout=15)
    m.arducopter_arm()
    assert _ack(m, mav.MAV_CMD_COMPONENT_ARM_DISARM).result == mav.MAV_RESULT_ACCEPTED
    m.mav.command_long_send(1, 1, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, float("nan"), 0, 0, 1.0)
    assert _wait(m, lambda p: p.z < -0.9, ["LOCAL_POSITION_NED"], timeout=30) is not None
    last = [0.0]

    def stream() -> None:
        if time.monotonic() - last[0] > 0.05:
            last[0] = time.monotonic()
            ignore = 0b0000_1101_1100_0111  # velocity only, yaw and yaw rate ignored (hold yaw)
            m.mav.set_position_target_local_ned_send(
                0, 1, 1, mav.MAV_FRAME_LOCAL_NED, ignore, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0, 0
            )

    for _ in range(16):  # 0.8 s of wall time = 1.6 s of vehicle time: PX4 wants > 1 s of stream
        stream()
        time.sleep(0.05)
    m.set_mode("OFFBOARD")
    assert _wait(m, lambda a: a.command == mav.MAV_CMD_DO_SET_MODE, ["COMMAND_ACK"], pump=stream).result == 0
    crash = _wait(m, lambda h: h.system_status == mav.MAV_STATE_EMERGENCY, ["HEARTBEAT"], timeout=30, pump=stream)
    assert crash is not None, "no crash state"
    assert not crash.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    m.arducopter_arm()
    assert _ack(m, mav.MAV_CMD_COMPONENT_ARM_DISARM).result == mav.MAV_RESULT_DENIED


def test_parameters_and_capabilities(vehicle: dict, gcs) -> None:
    from pymavlink import mavutil

    mav = mavutil.mavlink
    m = gcs
    m.mav.param_request_read_send(1, 1, b"COM_OF_LOSS_T", -1)
    pv = _wait(m, lambda p: p.param_id == "COM_OF_LOSS_T", ["PARAM_VALUE"])
    assert pv is not None and pv.param_value == pytest.approx(0.5)
    m.mav.command_long_send(
        1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0
    )
    av = _wait(m, lambda _a: True, ["AUTOPILOT_VERSION"])
    assert av is not None and av.capabilities & mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    m.mav.command_long_send(1, 1, 31337, 0, 0, 0, 0, 0, 0, 0, 0)
    assert _ack(m, 31337).result == mav.MAV_RESULT_UNSUPPORTED


def test_survives_garbage_and_bad_parameters(vehicle: dict, gcs) -> None:
    import socket

    from pymavlink import mavutil

    mav = mavutil.mavlink
    m = gcs
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for blob in (b"", b"\xfd\x09garbage", bytes(range(256)), b"\xfe" * 300):
            s.sendto(blob, ("127.0.0.1", vehicle["mavlink"]["port"]))
    nan = float("nan")
    m.mav.command_long_send(1, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, nan, nan, 0, 0, 0, 0, 0)
    assert _ack(m, mav.MAV_CMD_SET_MESSAGE_INTERVAL).result == mav.MAV_RESULT_DENIED
    m.mav.command_long_send(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, nan, nan, nan, 0, 0, 0, 0)
    assert _ack(m, mav.MAV_CMD_DO_SET_MODE).result == mav.MAV_RESULT_DENIED
    # MAVSDK-style NaN in every unused parameter: used ones still work, a NaN arm flag is refused
    m.mav.command_long_send(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, mav.MAVLINK_MSG_ID_HOME_POSITION, *[nan] * 6)
    assert _ack(m, mav.MAV_CMD_REQUEST_MESSAGE).result == mav.MAV_RESULT_ACCEPTED
    m.mav.command_long_send(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, nan, nan, nan, nan, nan, nan, nan)
    assert _ack(m, mav.MAV_CMD_COMPONENT_ARM_DISARM).result == mav.MAV_RESULT_DENIED
    m.mav.command_int_send(
        1, 1, 0, mav.MAV_CMD_REQUEST_MESSAGE, 0, 0, mav.MAVLINK_MSG_ID_VFR_HUD, nan, nan, nan, 0, 0, nan
    )
    assert _ack(m, mav.MAV_CMD_REQUEST_MESSAGE).result == mav.MAV_RESULT_ACCEPTED
    assert _wait(m, lambda _h: True, ["HEARTBEAT"], timeout=5) is not None
    assert vehicle["proc"].poll() is None


def test_sensor_channel_bundle(vehicle: dict) -> None:
    sub = SensorSubscriber(f"127.0.0.1:{vehicle['sensors']['port']}")
    try:
        bundle = None
        for _ in range(40):
            bundle = sub.read_bundle(timeout_s=2.0)
            if bundle is not None and "cloud" in bundle.messages:
                break
        assert bundle is not None
        for topic in ("slam", "depth", "scan", "down", "truth", "imu"):
            assert topic in bundle.messages, topic
        assert bundle.messages["truth"].is_truth and not bundle.messages["slam"].is_truth
        depth = bundle.array("depth", "depth")
        assert depth is not None and depth.shape == (48, 64) and depth.dtype == np.float32
        assert bundle.array("scan", "ranges").shape == (72,)
        pose = bundle.array("slam", "pose")
        truth = bundle.array("truth", "pos")
        assert np.linalg.norm(pose[:2] - truth[:2]) < 0.1
        cloud = bundle.array("cloud", "points")
        assert cloud is not None and cloud.ndim == 2 and cloud.shape[1] == 3 and len(cloud) > 100
    finally:
        sub.close()
