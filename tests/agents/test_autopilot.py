"""The autopilot client against a real MAVLink endpoint over UDP (a kinematic PX4-like peer)."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from agents.autopilot import OFFBOARD_ATTEMPTS, Autopilot, AutopilotConfig, AutopilotError, CommandRefused
from tests.agents.mavlink_peer import MavlinkPeer

pytestmark = pytest.mark.integration


@pytest.fixture
def pair() -> Iterator[tuple[Autopilot, MavlinkPeer]]:
    ap = Autopilot(AutopilotConfig(address="udpin:127.0.0.1:0", command_timeout_s=0.5, heartbeat_timeout_s=5))
    port = ap.conn.port.getsockname()[1]
    peer = MavlinkPeer(port)
    try:
        ap.connect()
        yield ap, peer
    finally:
        ap.close()
        peer.close()


def test_connect_learns_ids_and_firmware(pair: tuple[Autopilot, MavlinkPeer]) -> None:
    ap, _ = pair
    assert ap.target_system == 1 and ap.firmware == "px4"
    tel = ap.wait_for(lambda t: np.all(np.isfinite(t.position)), 2.0, "a position")
    assert tel.landed and not tel.armed


def test_no_heartbeat_is_a_clear_error() -> None:
    with (
        Autopilot(AutopilotConfig(address="udpin:127.0.0.1:0")) as ap,
        pytest.raises(AutopilotError, match="heartbeat"),
    ):
        ap.connect(timeout_s=0.3)


def test_arm_offboard_fly_east_and_climb(pair: tuple[Autopilot, MavlinkPeer]) -> None:
    ap, peer = pair
    ap.arm()
    ap.start_offboard()
    assert ap.telemetry().mode == "OFFBOARD"
    ap.set_velocity((1.0, 0.0, 0.5), 0.5)  # ENU: east and up, turning CCW
    time.sleep(1.0)
    tel = ap.telemetry()
    assert tel.position[0] > 0.5 and abs(tel.position[1]) < 0.05 and tel.position[2] > 0.25
    assert peer.ned[1] > 0.5 and peer.ned[2] < -0.25  # NED on the wire: east is +y, up is -z
    assert tel.yaw > 0.2 and peer.yaw < -0.2  # CCW in ENU is negative NED yaw
    assert tel.in_air


def test_stream_rate_keeps_offboard_alive(pair: tuple[Autopilot, MavlinkPeer]) -> None:
    ap, peer = pair
    ap.arm()
    ap.start_offboard()
    n0 = peer.setpoints
    time.sleep(1.0)
    assert peer.setpoints - n0 >= 10
    assert peer.failsafe_events == 0 and ap.telemetry().mode == "OFFBOARD"
    ap.stream(False)
    ap.wait_for(lambda t: t.mode == "HOLD", 2.0, "the peer's offboard-loss failsafe")


def test_offboard_refused_once_is_asked_again_after_more_streaming(pair: tuple[Autopilot, MavlinkPeer]) -> None:
    """A stream gap (a stream thread starved of CPU) makes PX4 deny offboard: stream on and ask again."""
    ap, peer = pair
    ap.arm()
    peer.deny_offboard = 1
    ap.start_offboard()
    assert ap.telemetry().mode == "OFFBOARD" and ap.offboard_retries == 1 and peer.deny_offboard == 0


def test_offboard_denied_every_time_fails_with_the_reason(pair: tuple[Autopilot, MavlinkPeer]) -> None:
    ap, peer = pair
    ap.arm()
    peer.deny_offboard = 10
    with pytest.raises(CommandRefused, match="MAV_CMD_DO_SET_MODE refused by the autopilot: MAV_RESULT_DENIED") as e:
        ap.start_offboard()
    assert e.value.result == mavlink.MAV_RESULT_DENIED
    assert ap.offboard_retries == OFFBOARD_ATTEMPTS - 1 and peer.deny_offboard == 10 - OFFBOARD_ATTEMPTS


def test_a_setpoint_not_renewed_in_time_is_replaced_by_a_hover() -> None:
    """A stalled control loop must not leave the vehicle flying its last velocity blind."""
    ap = Autopilot(
        AutopilotConfig(
            address="udpin:127.0.0.1:0", command_timeout_s=0.5, heartbeat_timeout_s=5, setpoint_max_age_s=0.3
        )
    )
    peer = MavlinkPeer(ap.conn.port.getsockname()[1])
    try:
        ap.connect()
        ap.arm()
        ap.start_offboard()
        ap.set_velocity((1.0, 0.0, 0.0), 0.0)
        time.sleep(0.15)
        assert peer.vel[1] == pytest.approx(1.0)  # renewed in time: flown (NED: east is +y)
        time.sleep(0.6)  # the caller stalls
        assert peer.vel == pytest.approx([0.0, 0.0, 0.0]) and ap.stale_setpoints == 1
        east = peer.ned[1]
        assert 0.05 < east < 0.7  # it flew ~0.3 s of the command (less when the peer is starved), not all 0.75 s
        ap.set_velocity((1.0, 0.0, 0.0), 0.0)  # the loop is back
        time.sleep(0.15)
        assert peer.vel[1] == pytest.approx(1.0) and ap.telemetry().mode == "OFFBOARD"
    finally:
        ap.close()
        peer.close()


def test_body_velocity_rotates_with_yaw(pair: tuple[Autopilot, MavlinkPeer]) -> None:
    ap, peer = pair
    peer.yaw = -math.pi / 2  # NED yaw -90 deg (facing west) is ENU yaw pi (facing -x)
    ap.wait_for(lambda t: abs(abs(t.yaw) - math.pi) < 1e-3, 2.0, "yaw telemetry")
    ap.arm()
    ap.start_offboard()
    ap.set_body_velocity(1.0, 0.0, 0.0, 0.0)
    time.sleep(0.6)
    tel = ap.telemetry()
    assert tel.position[0] < -0.3 and abs(tel.position[1]) < 0.05


def test_land_and_disarm(pair: tuple[Autopilot, MavlinkPeer]) -> None:
    ap, _ = pair
    ap.arm()
    ap.start_offboard()
    ap.set_velocity((0.0, 0.0, 1.0), 0.0)
    ap.wait_for(lambda t: t.position[2] > 0.5, 3.0, "climb")
    ap.land()
    ap.wait_for(lambda t: t.landed and not t.armed, 5.0, "landed and disarmed")


def test_refused_command_names_it(pair: tuple[Autopilot, MavlinkPeer]) -> None:
    ap, peer = pair
    peer.refuse_arm = True
    with pytest.raises(AutopilotError, match="COMPONENT_ARM_DISARM refused"):
        ap.arm()


def test_offboard_refused_without_stream_is_not_our_failure(pair: tuple[Autopilot, MavlinkPeer]) -> None:
    ap, _ = pair
    with pytest.raises(AutopilotError, match="DO_SET_MODE refused"):
        ap.set_mode("offboard")  # no setpoints streamed yet: PX4 refuses too
    ap.start_offboard()  # which is why start_offboard streams first
    assert ap.telemetry().mode == "OFFBOARD"


def test_vision_pose_is_ned_on_the_wire(pair: tuple[Autopilot, MavlinkPeer]) -> None:
    ap, peer = pair
    ap.send_vision_pose((1.0, 2.0, 3.0), yaw=0.0)
    deadline = time.monotonic() + 2.0
    while not peer.vision and time.monotonic() < deadline:
        time.sleep(0.01)
    msg = peer.vision[-1]
    assert (msg.x, msg.y, msg.z) == pytest.approx((2.0, 1.0, -3.0))
    assert msg.yaw == pytest.approx(math.pi / 2)


def test_bad_setpoint_and_mode_are_refused(pair: tuple[Autopilot, MavlinkPeer]) -> None:
    ap, _ = pair
    with pytest.raises(ValueError, match="non-finite"):
        ap.set_velocity((math.nan, 0, 0), 0.0)
    with pytest.raises(ValueError, match="unknown mode role"):
        ap.set_mode("warp")


@pytest.fixture
def sitl() -> Iterator[Autopilot]:
    """The real SITL vehicle (``coopsar sim vehicle``) as a separate process, sensors off."""
    import json
    import subprocess
    import sys

    argv = [sys.executable, "-m", "coopsar", "sim", "vehicle", "--scenario", "sapience", "--uav", "uav1"]
    proc = subprocess.Popen(
        [*argv, "--mavlink", "udpin:127.0.0.1:0", "--sensors", "none", "--mavlink-unsigned"],
        stdout=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        ready = json.loads(proc.stdout.readline())
        port = ready["mavlink"]["port"]
        ap = Autopilot(AutopilotConfig(address=f"udpout:127.0.0.1:{port}", heartbeat_timeout_s=30))
        try:
            ap.connect()
            yield ap
        finally:
            ap.close()
    finally:
        proc.terminate()
        proc.wait(10)


def test_against_the_sitl_vehicle(sitl: Autopilot) -> None:
    """Arm, offboard, climb and fly east on the real SITL; then land and disarm."""
    ap = sitl
    start = ap.wait_for(lambda t: np.all(np.isfinite(t.position)), 10.0, "a position").position
    assert ap.telemetry().landed
    ap.arm()
    ap.start_offboard()
    ap.set_velocity((0.0, 0.0, 0.5), 0.0)
    ap.wait_for(lambda t: t.position[2] > start[2] + 0.6, 10.0, "the climb")
    ap.set_velocity((0.5, 0.0, 0.0), 0.0)
    tel = ap.wait_for(lambda t: t.position[0] > start[0] + 0.5, 10.0, "moving east")
    assert tel.in_air and tel.mode == "OFFBOARD"
    ap.land()
    ap.wait_for(lambda t: t.landed, 20.0, "touchdown")
    ap.disarm()
    assert not ap.telemetry().armed


def test_a_setpoint_past_its_age_is_streamed_as_a_hover() -> None:
    """A control loop that stalls (starved CPU) must not fly blind on its last command."""
    ap = Autopilot(
        AutopilotConfig(
            address="udpin:127.0.0.1:0", command_timeout_s=0.5, heartbeat_timeout_s=5, setpoint_max_age_s=0.3
        )
    )
    peer = MavlinkPeer(ap.conn.port.getsockname()[1])
    try:
        ap.connect()
        ap.arm()
        ap.start_offboard()
        for _ in range(10):  # a live loop: refreshed every 0.1 s, the stream goes on
            ap.set_velocity((1.0, 0.0, 0.0), 0.0)
            time.sleep(0.1)
        assert peer.vel[1] > 0.9 and ap.stale_setpoints == 0  # NED: east is +y
        moving_from = peer.ned[1]
        time.sleep(1.2)  # the loop stalls: no new setpoint
        assert peer.vel == [0.0, 0.0, 0.0], "the stream hovers once the setpoint is 0.3 s old"
        assert peer.ned[1] - moving_from < 0.6 and ap.stale_setpoints > 0
        assert ap.telemetry().mode == "OFFBOARD", "a hover setpoint keeps offboard alive"
        ap.set_velocity((1.0, 0.0, 0.0), 0.0)  # the loop is back
        time.sleep(0.15)
        assert peer.vel[1] > 0.9
    finally:
        ap.close()
        peer.close()


def test_setpoint_max_age_must_be_positive() -> None:
    with pytest.raises(ValueError, match=r"setpoint_max_age_s must be > 0 or None, got 0\.0"):
        AutopilotConfig(address="udpin:127.0.0.1:0", setpoint_max_age_s=0.0)
