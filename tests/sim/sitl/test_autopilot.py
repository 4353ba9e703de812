"""The PX4-like autopilot state machine, without sockets."""

from __future__ import annotations

import numpy as np
import pytest

from sim.sitl.autopilot import Autopilot, AutopilotParams, CommandResult, Setpoint, SetpointKind
from sim.sitl.link import LinkAddress
from sim.sitl.modes import Mode, custom_mode, decode_custom_mode, mode_from_px4

Z = np.zeros(3)


def test_px4_mode_encoding() -> None:
    assert Mode.OFFBOARD.custom_mode == 6 << 16
    assert Mode.HOLD.custom_mode == (4 << 16) | (3 << 24)
    assert decode_custom_mode(custom_mode(4, 6)) == (4, 6)
    assert mode_from_px4(4, 6) == Mode.LAND
    assert mode_from_px4(1, 0) is None
    assert mode_from_px4(4, 5) == Mode.RTL and Mode.RTL.custom_mode == (4 << 16) | (5 << 24)


def test_arming_rules() -> None:
    ap = Autopilot()
    assert ap.arm(0.0, landed=False) == CommandResult.DENIED
    assert ap.arm(0.0, landed=True) == CommandResult.ACCEPTED
    assert ap.disarm(landed=False) == CommandResult.DENIED
    assert ap.disarm(landed=False, force=True) == CommandResult.ACCEPTED
    ap.crash()
    assert ap.arm(0.0, landed=True) == CommandResult.DENIED
    assert ap.takeoff(0.0, Z, 0.0, 1.0) == CommandResult.DENIED


def test_takeoff_climbs_then_holds() -> None:
    ap = Autopilot(AutopilotParams(takeoff_alt=1.0))
    ap.arm(0.0, landed=True)
    assert ap.takeoff(0.0, Z, 0.0, float("nan")) == CommandResult.ACCEPTED
    assert ap.mode == Mode.TAKEOFF
    cmd = ap.update(0.1, Z, 0.0, 0.0, landed=True)
    assert cmd[2] > 0.05
    cmd = ap.update(3.0, np.array([0.0, 0.0, 0.99]), 0.0, 0.0, landed=False)
    assert ap.mode == Mode.HOLD


def test_offboard_needs_stream_and_failsafe_holds_then_lands() -> None:
    p = AutopilotParams(offboard_loss_s=0.5, failsafe_land_s=2.0)
    ap = Autopilot(p)
    ap.arm(0.0, landed=True)
    air = np.array([1.0, 2.0, 1.0])
    assert ap.set_mode(Mode.OFFBOARD, 1.0, air, 0.0) == CommandResult.TEMPORARILY_REJECTED
    ap.setpoint(Setpoint(SetpointKind.VELOCITY, (0.5, 0.0, 0.0), 0.2), 0.05)
    ap.setpoint(Setpoint(SetpointKind.VELOCITY, (0.5, 0.0, 0.0), 0.2), 0.5)
    ap.setpoint(Setpoint(SetpointKind.VELOCITY, (0.5, 0.0, 0.0), 0.2), 1.0)
    assert ap.set_mode(Mode.OFFBOARD, 1.1, air, 0.0) == CommandResult.ACCEPTED
    fwd, left, up, yr = ap.update(1.2, air, 0.0, np.pi / 2, landed=False)
    # world +x velocity seen from a vehicle facing +y is to its right
    assert (fwd, left, up, yr) == pytest.approx((0.0, -0.5, 0.0, 0.2), abs=1e-9)
    ap.update(1.45, air, 0.0, 0.0, landed=False)
    assert ap.mode == Mode.OFFBOARD
    ap.update(1.51, air, 0.0, 0.0, landed=False)
    assert ap.mode == Mode.HOLD and ap.failsafe
    assert any("Failsafe" in m for m in ap.drain_messages())
    ap.update(3.4, air, 0.0, 0.0, landed=False)
    assert ap.mode == Mode.HOLD
    _, _, up, _ = ap.update(3.6, air, 0.0, 0.0, landed=False)
    assert ap.mode == Mode.LAND and up == pytest.approx(-p.land_speed)


def test_offboard_needs_a_second_of_unbroken_stream() -> None:
    """PX4 enables offboard only after the setpoint signal has been present for more than a second."""
    ap = Autopilot(AutopilotParams(offboard_loss_s=0.5, offboard_stream_s=1.0))
    ap.arm(0.0, landed=True)
    sp = Setpoint(SetpointKind.VELOCITY, (0.0, 0.0, 0.0), 0.0)
    for k in range(10):  # 0.0 .. 0.9 s at 10 Hz: fresh, but not a second old
        ap.setpoint(sp, 0.1 * k)
    assert ap.set_mode(Mode.OFFBOARD, 0.9, Z, 0.0) == CommandResult.TEMPORARILY_REJECTED
    ap.setpoint(sp, 1.0)
    assert ap.offboard_ready(1.0)
    # a gap longer than COM_OF_LOSS_T breaks the stream: the second starts again
    ap.setpoint(sp, 1.6)
    assert not ap.offboard_ready(1.6)
    for k in range(1, 11):
        ap.setpoint(sp, 1.6 + 0.1 * k)
    assert ap.set_mode(Mode.OFFBOARD, 2.6, Z, 0.0) == CommandResult.ACCEPTED


def test_rtl_flies_the_route_then_lands_in_rtl() -> None:
    route = [np.array([0.0, 0.0, 1.0]), np.array([2.0, 0.0, 1.0])]
    ap = Autopilot(AutopilotParams(rtl_speed=0.8), planner=lambda _pos: [w.copy() for w in route])
    assert ap.return_to_launch(Z, 0.0) == CommandResult.DENIED  # disarmed
    ap.arm(0.0, landed=True)
    ap.update(0.0, Z, 0.0, 0.0, landed=True)
    assert ap.return_to_launch(Z, 0.0) == CommandResult.DENIED  # on the ground
    pos = np.array([0.0, 0.0, 0.5])
    ap.update(0.1, pos, 0.0, 0.0, landed=False)
    assert ap.set_mode(Mode.RTL, 0.1, pos, 0.0) == CommandResult.ACCEPTED and ap.mode == Mode.RTL
    t = 0.1
    for _ in range(2000):
        t += 0.02
        fwd, left, up, _ = ap.update(t, pos, 0.0, 0.0, landed=False)
        assert np.hypot(fwd, left) <= 0.8 + 1e-9
        pos = pos + 0.02 * np.array([fwd, left, up])
        if not ap.route:
            break
    assert not ap.route and np.linalg.norm(pos[:2] - [2.0, 0.0]) < 0.25
    assert ap.landed_state_hint == "landing" and ap.mode == Mode.RTL
    _, _, up, _ = ap.update(t + 0.02, pos, 0.0, 0.0, landed=False)
    assert up == pytest.approx(-ap.params.land_speed)


def test_rtl_without_a_route_lands_in_place() -> None:
    ap = Autopilot(planner=lambda _pos: None)
    ap.arm(0.0, landed=True)
    ap.update(0.1, Z + 1, 0.0, 0.0, landed=False)
    assert ap.return_to_launch(Z + 1, 0.0) == CommandResult.ACCEPTED
    assert ap.mode == Mode.LAND
    assert any("no clear route" in m for m in ap.drain_messages())


def test_auto_disarm_after_landing_and_preflight() -> None:
    p = AutopilotParams(disarm_land_s=2.0, disarm_preflight_s=10.0)
    ap = Autopilot(p)
    ap.arm(0.0, landed=True)
    ap.update(5.0, Z, 0.0, 0.0, landed=True)
    assert ap.armed
    ap.update(10.5, Z, 0.0, 0.0, landed=True)
    assert not ap.armed
    ap.arm(20.0, landed=True)
    ap.update(21.0, Z + 1, 0.0, 0.0, landed=False)
    ap.update(22.0, Z, 0.0, 0.0, landed=True)
    ap.update(23.5, Z, 0.0, 0.0, landed=True)
    assert ap.armed
    ap.update(24.1, Z, 0.0, 0.0, landed=True)
    assert not ap.armed


def test_hold_corrects_toward_the_estimate_target() -> None:
    ap = Autopilot()
    ap.arm(0.0, landed=True)
    ap.set_mode(Mode.HOLD, 0.0, np.array([0.0, 0.0, 1.0]), 0.0)
    fwd, left, up, _ = ap.update(0.1, np.array([0.2, 0.0, 0.8]), 0.0, 0.0, landed=False)
    assert fwd < 0 and up > 0 and abs(left) < 1e-12


def test_link_address_parsing() -> None:
    assert LinkAddress.parse("127.0.0.1:0") == LinkAddress("udpin", "127.0.0.1", 0)
    assert LinkAddress.parse("udpout:127.0.0.1:14550").mode == "udpout"
    with pytest.raises(ValueError, match="MAVLink address"):
        LinkAddress.parse("serial:/dev/ttyUSB0")
    with pytest.raises(ValueError, match="destination port"):
        LinkAddress.parse("udpout:127.0.0.1:0")
    with pytest.raises(ValueError, match="offboard_loss_s"):
        AutopilotParams(offboard_loss_s=0.0)


def test_guided_profile_takeoff_only_in_guided_and_velocity_ignored_on_ground() -> None:
    """ArduCopter GUIDED: no stream needed, NAV_TAKEOFF only in GUIDED, velocity ignored landed."""
    ap = Autopilot(AutopilotParams(guided=True, guided_timeout_s=3.0, takeoff_alt=1.0))
    ap.arm(0.0, landed=True)
    assert ap.takeoff(0.0, Z, 0.0, 1.0) == CommandResult.DENIED  # in LOITER (HOLD)
    assert ap.set_mode(Mode.OFFBOARD, 0.0, Z, 0.0) == CommandResult.ACCEPTED  # GUIDED, no stream
    ap.setpoint(Setpoint(SetpointKind.VELOCITY, (0.0, 0.0, 1.0), 0.0), 0.1)
    assert ap.update(0.2, Z, 0.0, 0.0, landed=True) == (0.0, 0.0, 0.0, 0.0)
    assert ap.takeoff(0.2, Z, 0.0, 1.0) == CommandResult.ACCEPTED
    ap.update(0.3, Z, 0.0, 0.0, landed=True)
    ap.update(3.0, np.array([0.0, 0.0, 0.99]), 0.0, 0.0, landed=False)
    assert ap.mode == Mode.OFFBOARD  # back in GUIDED, holding
    air = np.array([0.0, 0.0, 1.0])
    ap.setpoint(Setpoint(SetpointKind.VELOCITY, (0.5, 0.0, 0.0), 0.0), 3.1)
    fwd, _, _, _ = ap.update(3.2, air, 0.0, 0.0, landed=False)
    assert fwd == pytest.approx(0.5)
    # GUID_TIMEOUT: a stale velocity stops the vehicle, still in GUIDED, no failsafe
    fwd, left, up, _ = ap.update(6.2, air, 0.0, 0.0, landed=False)
    assert (fwd, left, up) == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
    assert ap.mode == Mode.OFFBOARD and not ap.failsafe
