"""The autopilot client's fault handling against real MAVLink peers over UDP.

Transient command results (TEMPORARILY_REJECTED retried with backoff, then a clear error;
IN_PROGRESS waited on, not re-sent), pinning one autopilot among several on the network,
and the heartbeat-loss failsafe with its recovery.
"""

from __future__ import annotations

import time
from collections.abc import Iterator

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from agents.autopilot import Autopilot, AutopilotConfig, AutopilotError, AutopilotLinkLost
from tests.agents.mavlink_peer import MavlinkPeer

pytestmark = pytest.mark.integration


def _client(**kw: object) -> Autopilot:
    cfg = {"address": "udpin:127.0.0.1:0", "command_timeout_s": 0.5, "heartbeat_timeout_s": 5, **kw}
    return Autopilot(AutopilotConfig(**cfg))  # type: ignore[arg-type]


def _port(ap: Autopilot) -> int:
    return ap.conn.port.getsockname()[1]


@pytest.fixture
def pair() -> Iterator[tuple[Autopilot, MavlinkPeer]]:
    ap = _client()
    peer = MavlinkPeer(_port(ap))
    try:
        ap.connect()
        yield ap, peer
    finally:
        ap.close()
        peer.close()


def _sends(peer: MavlinkPeer, command: int) -> list[float]:
    return [t for t, c, _ in peer.received if c == command]


def test_temporarily_rejected_is_retried_with_backoff(pair: tuple[Autopilot, MavlinkPeer]) -> None:
    ap, peer = pair
    peer.temp_reject = 2
    ap.arm()
    sends = _sends(peer, mavlink.MAV_CMD_COMPONENT_ARM_DISARM)
    assert len(sends) == 3
    gaps = np.diff(sends)
    assert gaps[0] >= 0.2 and gaps[1] >= 0.4  # backoff doubles from reject_backoff_s


def test_rejected_until_the_retries_run_out_is_a_clear_error() -> None:
    ap = _client(command_retries=3, reject_backoff_s=0.05)
    peer = MavlinkPeer(_port(ap))
    try:
        ap.connect()
        peer.temp_reject = 100
        with pytest.raises(
            AutopilotError, match="COMPONENT_ARM_DISARM gave up: MAV_RESULT_TEMPORARILY_REJECTED 3 of 3"
        ):
            ap.arm()
        assert len(_sends(peer, mavlink.MAV_CMD_COMPONENT_ARM_DISARM)) == 3
    finally:
        ap.close()
        peer.close()


def test_in_progress_is_waited_on_not_resent(pair: tuple[Autopilot, MavlinkPeer]) -> None:
    ap, peer = pair
    peer.in_progress_s = 1.2  # longer than command_timeout_s: the old client re-sent 5 times
    ap.arm()
    ap.takeoff(1.0)
    assert len(_sends(peer, mavlink.MAV_CMD_NAV_TAKEOFF)) == 1


def test_in_progress_without_a_final_ack_is_an_error() -> None:
    ap = _client(in_progress_timeout_s=0.5)
    peer = MavlinkPeer(_port(ap))
    try:
        ap.connect()
        peer.in_progress_s = 30.0
        with pytest.raises(AutopilotError, match="NAV_TAKEOFF stayed MAV_RESULT_IN_PROGRESS"):
            ap.takeoff(1.0)
        assert len(_sends(peer, mavlink.MAV_CMD_NAV_TAKEOFF)) == 1
    finally:
        ap.close()
        peer.close()


def test_a_second_autopilot_on_the_network_is_ignored() -> None:
    ap = _client()
    mine = MavlinkPeer(_port(ap), sysid=1)
    other = None
    try:
        ap.connect()
        other = MavlinkPeer(_port(ap), sysid=2)
        other.ned = [40.0, 30.0, -5.0]
        time.sleep(0.5)  # both heartbeating now
        ap.arm()
        ap.start_offboard()
        ap.set_velocity((0.5, 0.0, 0.0), 0.0)
        for _ in range(20):
            time.sleep(0.05)
            tel = ap.telemetry()
            assert ap.target_system == 1 and ap.target_component == 1
            assert abs(tel.position[0]) < 5.0, "telemetry from the other vehicle leaked in"
        assert mine.setpoints > 20 and other.setpoints == 0
        assert other.received == [] and mine.armed and not other.armed
    finally:
        ap.close()
        mine.close()
        if other is not None:
            other.close()


def test_configured_target_system_is_pinned_even_when_another_speaks_first() -> None:
    ap = _client(target_system=2)
    first = MavlinkPeer(_port(ap), sysid=1)
    second = MavlinkPeer(_port(ap), sysid=2)
    try:
        ap.connect()
        ap.arm()
        assert ap.target_system == 2 and second.armed and not first.armed
    finally:
        ap.close()
        first.close()
        second.close()


def test_heartbeat_loss_stops_commanding_alerts_and_recovers(pair: tuple[Autopilot, MavlinkPeer]) -> None:
    """The autopilot goes silent: what the client then does, step by step."""
    ap, peer = pair
    events: list[tuple[bool, float, float]] = []
    ap.on_link_change(lambda lost, age: events.append((lost, age, time.monotonic())))
    ap.arm()
    ap.start_offboard()
    assert ap.connected and not ap.link_lost

    t_silent = time.monotonic()
    peer.silent = True
    ap.wait_for(lambda _t: ap.link_lost, 10.0, "the heartbeat loss")
    lost, age, t_alert = events[0]
    assert lost and age >= 1.5  # not before heartbeat_loss_s
    print(f"alert {t_alert - t_silent:.2f} s after the autopilot went silent (heartbeat age {age:.2f} s)")
    assert not ap.connected and ap.telemetry().heartbeat_age_s >= 1.5

    # 1. it stops commanding: no setpoints, commands refused at once, setpoints only recorded
    n0 = peer.setpoints
    ap.set_velocity((1.0, 0.0, 0.0), 0.0)
    with pytest.raises(AutopilotLinkLost, match="heartbeat lost"):
        ap.set_mode("hold")
    time.sleep(0.6)
    assert peer.setpoints == n0
    # 2. the autopilot, seeing no setpoints, runs its own offboard-loss failsafe (hold)
    assert peer.mode == (4, 3) and peer.failsafe_events == 1

    # 3. heartbeats return: reported, but the stream is not resumed on its own
    peer.silent = False
    ap.wait_for(lambda _t: not ap.link_lost, 5.0, "the heartbeat to return")
    assert events[-1][0] is False and ap.connected
    time.sleep(0.3)
    assert peer.setpoints == n0
    # 4. the caller decides to fly on: start_offboard streams again and switches back
    ap.start_offboard()
    assert ap.telemetry().mode == "OFFBOARD" and peer.setpoints > n0
