"""The SITL's ArduCopter-like profile (``--firmware ardupilot``) with pymavlink as the client.

ArduCopter behaviour the profile follows (ardupilot.org "Guided Mode", "Copter Commands in
Guided Mode"): ARDUPILOTMEGA heartbeats with ArduCopter mode numbers, GUIDED entered
without a setpoint stream, take-off only by NAV_TAKEOFF in GUIDED, velocity setpoints
ignored on the ground and dropped after GUID_TIMEOUT (the vehicle stops, stays GUIDED),
RTL home and land; parameters by ArduPilot names, C-cast encoded.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from tests.sim.sitl.vehicle_proc import sitl_vehicle

pytestmark = pytest.mark.integration

GUIDED, LOITER, RTL, LAND = 4, 5, 6, 9


@pytest.fixture(scope="module")
def gcs() -> Iterator[Any]:
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    mavutil.set_dialect("common")
    with sitl_vehicle("--firmware", "ardupilot", speed=2.0) as info:
        assert info["firmware"] == "ardupilot"
        m = mavutil.mavlink_connection(f"udpout:127.0.0.1:{info['mavlink']['port']}", source_system=255)
        m.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        assert m.wait_heartbeat(timeout=20) is not None
        yield m
        m.close()


def _wait(m: Any, types: list[str], pred: Callable[[Any], bool], timeout: float = 15.0, pump: Callable | None = None):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pump is not None:
            pump()
        msg = m.recv_match(type=types, blocking=True, timeout=0.05)
        if msg is not None and pred(msg):
            return msg
    return None


def _cmd(m: Any, command: int, *params: float) -> int:
    p = [*params, *[0.0] * (7 - len(params))]
    m.mav.command_long_send(1, 1, command, 0, *p)
    ack = _wait(m, ["COMMAND_ACK"], lambda a: a.command == command, timeout=10)
    assert ack is not None, f"no ack for {command}"
    return ack.result


def _mode(m: Any, custom: int) -> int:
    from pymavlink import mavutil

    return _cmd(m, mavutil.mavlink.MAV_CMD_DO_SET_MODE, mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom)


def test_guided_takeoff_velocity_timeout_and_rtl(gcs: Any) -> None:
    from pymavlink import mavutil

    mav, m = mavutil.mavlink, gcs
    hb = _wait(m, ["HEARTBEAT"], lambda h: h.get_srcSystem() == 1)
    assert hb.autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA and hb.custom_mode == LOITER
    assert m.flightmode == "LOITER"
    start = _wait(m, ["LOCAL_POSITION_NED"], lambda _p: True)

    assert _cmd(m, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    assert _cmd(m, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, 1.0) == mav.MAV_RESULT_DENIED
    assert _mode(m, GUIDED) == mav.MAV_RESULT_ACCEPTED  # no setpoint stream needed
    assert _wait(m, ["HEARTBEAT"], lambda h: h.custom_mode == GUIDED) is not None

    last = [0.0]
    vel = [0.0, 0.0, -0.5]  # NED: up

    def stream() -> None:
        if time.monotonic() - last[0] > 0.05:
            last[0] = time.monotonic()
            ignore = 0b0000_1101_1100_0111
            m.mav.set_position_target_local_ned_send(
                0, 1, 1, mav.MAV_FRAME_LOCAL_NED, ignore, 0, 0, 0, *vel, 0, 0, 0, 0, 0
            )

    # velocity on the ground is ignored: it does not climb
    t0 = time.monotonic()
    _wait(m, ["LOCAL_POSITION_NED"], lambda _p: time.monotonic() - t0 > 1.5, pump=stream)
    here = _wait(m, ["EXTENDED_SYS_STATE"], lambda _s: True)
    assert here.landed_state == mav.MAV_LANDED_STATE_ON_GROUND

    assert _cmd(m, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, 1.0) == mav.MAV_RESULT_ACCEPTED
    assert _wait(m, ["LOCAL_POSITION_NED"], lambda p: p.z < start.z - 0.9, timeout=20) is not None
    assert _wait(m, ["HEARTBEAT"], lambda h: h.custom_mode == GUIDED) is not None

    vel[:] = [0.0, 0.6, 0.0]  # east
    moved = _wait(m, ["LOCAL_POSITION_NED"], lambda p: p.y - start.y > 1.0, timeout=20, pump=stream)
    assert moved is not None, "did not fly the velocity setpoint in GUIDED"
    # stop streaming: after GUID_TIMEOUT (3 s) it stops, still GUIDED (no offboard-loss failsafe)
    time.sleep(3.5 / 2.0 + 0.5)
    still = _wait(m, ["LOCAL_POSITION_NED"], lambda p: abs(p.vy) < 0.05, timeout=5)
    assert still is not None
    assert _wait(m, ["HEARTBEAT"], lambda h: True).custom_mode == GUIDED

    assert _mode(m, RTL) == mav.MAV_RESULT_ACCEPTED
    assert _wait(m, ["HEARTBEAT"], lambda h: h.custom_mode == RTL) is not None
    landed = _wait(m, ["EXTENDED_SYS_STATE"], lambda s: s.landed_state == mav.MAV_LANDED_STATE_ON_GROUND, timeout=40)
    assert landed is not None
    end = _wait(m, ["LOCAL_POSITION_NED"], lambda _p: True)
    assert math.hypot(end.x - start.x, end.y - start.y) < 0.35


def test_ardupilot_parameters_are_c_cast(gcs: Any) -> None:
    from pymavlink import mavutil

    mav, m = mavutil.mavlink, gcs
    m.mav.param_request_read_send(1, 1, b"SYSID_THISMAV", -1)
    pv = _wait(m, ["PARAM_VALUE"], lambda p: p.param_id == "SYSID_THISMAV")
    assert pv is not None and pv.param_value == 1.0 and pv.param_type == mav.MAV_PARAM_TYPE_INT32
    m.mav.param_request_read_send(1, 1, b"GUID_TIMEOUT", -1)
    pv = _wait(m, ["PARAM_VALUE"], lambda p: p.param_id == "GUID_TIMEOUT")
    assert pv is not None and pv.param_value == pytest.approx(3.0)
    m.mav.command_long_send(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION, *[0] * 6)
    av = _wait(m, ["AUTOPILOT_VERSION"], lambda _a: True)
    assert av.capabilities & mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    assert not av.capabilities & mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
