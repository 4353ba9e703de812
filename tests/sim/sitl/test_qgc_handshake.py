"""A QGroundControl-like first connection with pymavlink against a real SITL vehicle process.

What QGC does on connect, in order: heartbeat, AUTOPILOT_VERSION, the full parameter list,
the mission, fence and rally lists; then its flight display needs VFR_HUD and
GLOBAL_POSITION_INT. Beyond the handshake: mission uploads accepted and refused with the
right MISSION_ACK, SET_GPS_GLOBAL_ORIGIN moving the geodetic reports, and the documented
stream rates measured in vehicle time.
"""

from __future__ import annotations

import os
import struct
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from tests.sim.sitl.vehicle_proc import sitl_vehicle

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def qgc() -> Iterator[Any]:
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    mavutil.set_dialect("common")
    with sitl_vehicle(speed=2.0) as info:
        m = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{info['mavlink']['port']}", source_system=255, source_component=190
        )
        m.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        assert m.wait_heartbeat(timeout=20) is not None, "no HEARTBEAT from the vehicle"
        yield m
        m.close()


def _wait(m: Any, types: list[str], pred: Callable[[Any], bool] = lambda _m: True, timeout: float = 10.0) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = m.recv_match(type=types, blocking=True, timeout=0.1)
        if msg is not None and pred(msg):
            return msg
    return None


def _drain(m: Any) -> None:
    while m.recv_match(blocking=False) is not None:
        pass


def _upload(m: Any, mission_type: int, items: list[tuple], timeout: float = 10.0) -> Any:
    """Upload ``items`` (frame, command, x, y, z) like QGC; return the final MISSION_ACK."""
    _drain(m)
    m.mav.mission_count_send(1, 1, len(items), mission_type)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = m.recv_match(type=["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], blocking=True, timeout=0.2)
        if msg is None:
            continue
        assert msg.mission_type == mission_type, f"{msg.get_type()} echoed mission_type {msg.mission_type}"
        if msg.get_type() == "MISSION_ACK":
            return msg
        assert msg.get_type() == "MISSION_REQUEST_INT"
        frame, cmd, x, y, z = items[msg.seq]
        m.mav.mission_item_int_send(1, 1, msg.seq, frame, cmd, 0, 1, 0, 0, 0, 0, x, y, z, mission_type)
    raise AssertionError(f"no MISSION_ACK for the mission_type {mission_type} upload")


def _download(m: Any, mission_type: int) -> list[Any]:
    _drain(m)
    m.mav.mission_request_list_send(1, 1, mission_type)
    count = _wait(m, ["MISSION_COUNT"])
    assert count is not None and count.mission_type == mission_type
    out = []
    for seq in range(count.count):
        m.mav.mission_request_int_send(1, 1, seq, mission_type)
        item = _wait(m, ["MISSION_ITEM_INT"], lambda it, s=seq: it.seq == s)
        assert item is not None and item.mission_type == mission_type
        out.append(item)
    m.mav.mission_ack_send(1, 1, 0, mission_type)
    return out


def test_handshake_version_params_missions_and_display(qgc: Any) -> None:
    from pymavlink import mavutil

    mav, m = mavutil.mavlink, qgc
    hb = m.messages["HEARTBEAT"]
    assert hb.autopilot == mav.MAV_AUTOPILOT_PX4 and hb.type == mav.MAV_TYPE_QUADROTOR

    m.mav.command_long_send(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION, *[0] * 6)
    av = _wait(m, ["AUTOPILOT_VERSION"])
    assert av is not None
    for cap in ("MAVLINK2", "MISSION_INT", "MISSION_FENCE", "MISSION_RALLY", "PARAM_ENCODE_BYTEWISE", "COMMAND_INT"):
        assert av.capabilities & getattr(mav, f"MAV_PROTOCOL_CAPABILITY_{cap}"), cap

    # the full parameter list: every index 0..count-1 exactly once
    _drain(m)
    m.mav.param_request_list_send(1, 1)
    params: dict[int, Any] = {}
    count = None
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and (count is None or len(params) < count):
        pv = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
        if pv is not None:
            count = pv.param_count
            params[pv.param_index] = pv
    assert count is not None and sorted(params) == list(range(count)), "parameter list incomplete"
    by_name = {p.param_id: p for p in params.values()}
    for name in ("SYS_AUTOSTART", "MAV_SYS_ID", "COM_RC_IN_MODE", "COM_OF_LOSS_T", "MIS_TAKEOFF_ALT", "BAT1_N_CELLS"):
        assert name in by_name, name
    autostart = by_name["SYS_AUTOSTART"]
    assert autostart.param_type == mav.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", autostart.param_value))[0] == 4001  # bytewise
    assert by_name["COM_OF_LOSS_T"].param_value == pytest.approx(0.5)

    # writes: a tuning value changes; a read-only one answers with its unchanged value
    m.mav.param_set_send(1, 1, b"MPC_XY_CRUISE", 0.7, mav.MAV_PARAM_TYPE_REAL32)
    pv = _wait(m, ["PARAM_VALUE"], lambda p: p.param_id == "MPC_XY_CRUISE")
    assert pv is not None and pv.param_value == pytest.approx(0.7)
    m.mav.param_set_send(1, 1, b"MAV_SYS_ID", struct.unpack("<f", struct.pack("<i", 9))[0], mav.MAV_PARAM_TYPE_INT32)
    pv = _wait(m, ["PARAM_VALUE"], lambda p: p.param_id == "MAV_SYS_ID")
    assert pv is not None and struct.unpack("<i", struct.pack("<f", pv.param_value))[0] == 1
    m.mav.param_request_read_send(1, 1, b"", 0)
    pv = _wait(m, ["PARAM_VALUE"], lambda p: p.param_index == 0)
    assert pv is not None

    # the three plan lists, each answered with its own mission_type
    for mission_type in (mav.MAV_MISSION_TYPE_MISSION, mav.MAV_MISSION_TYPE_FENCE, mav.MAV_MISSION_TYPE_RALLY):
        assert _download(m, mission_type) == []

    # the flight display
    gp = _wait(m, ["GLOBAL_POSITION_INT"])
    assert gp is not None and abs(gp.lat - 473977420) < 100 and abs(gp.lon - 85455940) < 100
    assert abs(gp.relative_alt) < 500  # mm, on the ground (the estimate drifts a little)
    hud = _wait(m, ["VFR_HUD"])
    assert hud is not None and hud.groundspeed < 0.1 and 0 <= hud.heading < 360
    alt = _wait(m, ["ALTITUDE"])
    assert alt is not None and abs(alt.altitude_amsl - 488.0) < 1.0 and alt.bottom_clearance < 0.2
    home = _wait(m, ["HOME_POSITION"], timeout=5)
    assert home is not None and abs(home.latitude - 473977420) < 10 and home.longitude != 0


def test_mission_fence_rally_upload_download_and_refusals(qgc: Any) -> None:
    from pymavlink import mavutil

    mav, m = mavutil.mavlink, qgc
    rel = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    lat, lon = 473977420, 85455940
    mission = [
        (rel, mav.MAV_CMD_NAV_TAKEOFF, lat, lon, 1.0),
        (rel, mav.MAV_CMD_NAV_WAYPOINT, lat + 200, lon, 1.0),
        (mav.MAV_FRAME_MISSION, mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 0, 0.0),
    ]
    ack = _upload(m, mav.MAV_MISSION_TYPE_MISSION, mission)
    assert ack.type == mav.MAV_MISSION_ACCEPTED
    back = _download(m, mav.MAV_MISSION_TYPE_MISSION)
    assert [(it.frame, it.command, it.x, it.y) for it in back] == [it[:4] for it in mission]

    fence = [
        (rel, mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, lat + dy, lon + dx, 0.0)
        for dx, dy in ((0, 0), (300, 0), (300, 300), (0, 300))
    ]
    assert _upload(m, mav.MAV_MISSION_TYPE_FENCE, fence).type == mav.MAV_MISSION_ACCEPTED
    assert len(_download(m, mav.MAV_MISSION_TYPE_FENCE)) == 4
    rally = [(rel, mav.MAV_CMD_NAV_RALLY_POINT, lat + 50, lon + 50, 1.0)]
    assert _upload(m, mav.MAV_MISSION_TYPE_RALLY, rally).type == mav.MAV_MISSION_ACCEPTED
    assert len(_download(m, mav.MAV_MISSION_TYPE_RALLY)) == 1

    # refusals: each a proper MISSION_ACK, the stored mission untouched
    bad_cmd = [(rel, 31337, lat, lon, 1.0)]
    assert _upload(m, mav.MAV_MISSION_TYPE_MISSION, bad_cmd).type == mav.MAV_MISSION_UNSUPPORTED
    local = [(mav.MAV_FRAME_LOCAL_NED, mav.MAV_CMD_NAV_WAYPOINT, 0, 0, -1.0)]
    assert _upload(m, mav.MAV_MISSION_TYPE_MISSION, local).type == mav.MAV_MISSION_UNSUPPORTED_FRAME
    fence_in_rally = [(rel, mav.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, lat, lon, 0.0)]
    assert _upload(m, mav.MAV_MISSION_TYPE_RALLY, fence_in_rally).type == mav.MAV_MISSION_UNSUPPORTED
    _drain(m)
    m.mav.mission_count_send(1, 1, 60000, mav.MAV_MISSION_TYPE_MISSION)
    ack = _wait(m, ["MISSION_ACK"])
    assert ack is not None and ack.type == mav.MAV_MISSION_NO_SPACE
    assert len(_download(m, mav.MAV_MISSION_TYPE_MISSION)) == 3

    # an out-of-order item is answered by re-requesting the one still needed
    _drain(m)
    m.mav.mission_count_send(1, 1, 2, mav.MAV_MISSION_TYPE_RALLY)
    assert _wait(m, ["MISSION_REQUEST_INT"], lambda r: r.seq == 0) is not None
    m.mav.mission_item_int_send(1, 1, 1, rel, mav.MAV_CMD_NAV_RALLY_POINT, 0, 1, 0, 0, 0, 0, lat, lon, 1.0, 2)
    again = _wait(m, ["MISSION_REQUEST_INT"])
    assert again is not None and again.seq == 0 and again.mission_type == mav.MAV_MISSION_TYPE_RALLY
    m.mav.mission_count_send(1, 1, 0, mav.MAV_MISSION_TYPE_RALLY)  # count 0 clears
    ack = _wait(m, ["MISSION_ACK"])
    assert ack is not None and ack.type == mav.MAV_MISSION_ACCEPTED and ack.mission_type == 2
    assert _download(m, mav.MAV_MISSION_TYPE_RALLY) == []
    # a download past the end
    m.mav.mission_request_int_send(1, 1, 7, mav.MAV_MISSION_TYPE_FENCE)
    ack = _wait(m, ["MISSION_ACK"])
    assert ack is not None and ack.type == mav.MAV_MISSION_INVALID_SEQUENCE and ack.mission_type == 1


def test_set_gps_global_origin_moves_the_geodetic_reports(qgc: Any) -> None:
    from pymavlink import mavutil

    mav, m = mavutil.mavlink, qgc
    _drain(m)
    m.mav.set_gps_global_origin_send(1, -339000000, 1512000000, 20000, 0)
    origin = _wait(m, ["GPS_GLOBAL_ORIGIN"])
    assert origin is not None and (origin.latitude, origin.longitude, origin.altitude) == (
        -339000000,
        1512000000,
        20000,
    )
    gp = _wait(m, ["GLOBAL_POSITION_INT"], lambda g: abs(g.lat + 339000000) < 100)
    assert gp is not None and abs(gp.lon - 1512000000) < 100 and abs(gp.alt - 20000) < 500
    home = _wait(m, ["HOME_POSITION"], lambda h: abs(h.latitude + 339000000) < 10)
    assert home is not None
    m.mav.command_long_send(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, *[0] * 6)
    assert _wait(m, ["GPS_GLOBAL_ORIGIN"]) is not None


def test_stream_rates_in_vehicle_time(qgc: Any) -> None:
    """Documented rates, counted over 6 s of the vehicle's own clock (time_boot_ms)."""
    m = qgc
    _drain(m)
    span_ms = 6000
    stamps: dict[str, list[int]] = {"ATTITUDE": [], "LOCAL_POSITION_NED": [], "GLOBAL_POSITION_INT": [], "VFR_HUD": []}
    alt_us: list[int] = []
    last_ms = None
    t0 = None
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        msg = m.recv_match(type=[*stamps, "ALTITUDE"], blocking=True, timeout=0.2)
        if msg is None:
            continue
        kind = msg.get_type()
        if kind == "ALTITUDE":
            alt_us.append(msg.time_usec)
            continue
        if kind == "VFR_HUD":  # no timestamp of its own: stamp it with the last one seen
            if last_ms is not None:
                stamps[kind].append(last_ms)
            continue
        last_ms = msg.time_boot_ms
        t0 = last_ms if t0 is None else t0
        stamps[kind].append(last_ms)
        if last_ms - t0 > span_ms + 1000:
            break

    assert t0 is not None

    def rate(ts: list[int]) -> float:
        """Messages per vehicle second in [t0 + 0.5 s, t0 + 0.5 s + span)."""
        inside = [t for t in ts if t0 + 500 <= t < t0 + 500 + span_ms]
        return len(inside) / (span_ms / 1000)

    assert rate(stamps["ATTITUDE"]) == pytest.approx(30.0, abs=0.7)
    assert rate(stamps["LOCAL_POSITION_NED"]) == pytest.approx(30.0, abs=0.7)
    assert rate(stamps["GLOBAL_POSITION_INT"]) == pytest.approx(5.0, abs=0.4)
    assert rate(stamps["VFR_HUD"]) == pytest.approx(4.0, abs=0.4)
    alt_ms = [u // 1000 for u in alt_us]
    assert rate(alt_ms) == pytest.approx(10.0, abs=0.4)
