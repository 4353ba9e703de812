"""Drone link protocol: message parsing, error codes, and the binary scan format."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coopsar import protocol as p

finite = st.floats(min_value=-1e4, max_value=1e4, allow_nan=False, allow_infinity=False)
vec3 = st.tuples(finite, finite, finite)
ident = st.text(alphabet=st.characters(min_codepoint=33, max_codepoint=0x2FF), min_size=1, max_size=20)


def test_hello_round_trip() -> None:
    msg = p.Hello(uav_id="uav1", token="secret", version=p.PROTOCOL_VERSION)
    back = p.parse_uav_message(p.encode(msg))
    assert back == msg
    assert json.loads(p.encode(msg))["type"] == "hello"


@given(t=finite, pos=vec3, vel=vec3, yaw=finite, battery=st.floats(0, 1), armed=st.booleans(), landed=st.booleans())
def test_telemetry_round_trip(
    t: float, pos: tuple, vel: tuple, yaw: float, battery: float, armed: bool, landed: bool
) -> None:
    msg = p.Telemetry(t=t, position=pos, velocity=vel, yaw=yaw, battery=battery, armed=armed, landed=landed)
    assert p.parse_uav_message(p.encode(msg)) == msg


@given(
    aid=st.integers(0, 2**31),
    nodes=st.lists(st.tuples(ident, vec3), min_size=1, max_size=8),
    speed=st.floats(0.01, 5),
    arrival=st.sampled_from(["none", "land", "ready", "finish"]),
)
def test_assignment_round_trip(aid: int, nodes: list, speed: float, arrival: str) -> None:
    path = [p.PathPoint(node=n, position=x) for n, x in nodes]
    msg = p.Assignment(assignment_id=aid, mission_id="m", path=path, speed=speed, on_arrival=arrival)
    assert p.parse_server_message(p.encode(msg)) == msg


def test_welcome_carries_resumed_assignment() -> None:
    a = p.Assignment(assignment_id=3, mission_id="m", path=[p.PathPoint(node="T1", position=(1, 2, 3))], speed=0.6)
    w = p.Welcome(uav_id="uav1", server_time=1.0, assignment=a)
    assert p.parse_server_message(p.encode(w)).assignment == a


@pytest.mark.parametrize(
    ("text", "code"),
    [
        ("{not json", "malformed_json"),
        ("[1, 2]", "invalid_message"),
        ('{"no_type": 1}', "invalid_message"),
        ('{"type": 5}', "invalid_message"),
        ('{"type": "fly_to_moon"}', "unknown_type"),
        ('{"type": "telemetry", "t": "soon", "position": [0, 0, 0]}', "invalid_message"),
        ('{"type": "telemetry", "t": 0, "position": [0, 0]}', "invalid_message"),
        ('{"type": "telemetry", "t": 0, "position": [0, 0, NaN]}', "invalid_message"),
        ('{"type": "telemetry", "t": 0, "position": [0, 0, 0], "battery": 3}', "invalid_message"),
        ('{"type": "task_request", "request_id": 1, "extra": true}', "invalid_message"),
        ('{"type": "assignment", "assignment_id": 1}', "unknown_type"),
    ],
)
def test_bad_messages_get_named_errors(text: str, code: str) -> None:
    with pytest.raises(p.ProtocolError) as exc:
        p.parse_uav_message(text)
    assert exc.value.code == code
    assert exc.value.message


def test_wrong_field_error_names_the_field() -> None:
    with pytest.raises(p.ProtocolError) as exc:
        p.parse_uav_message('{"type": "reached", "assignment_id": "x", "node": "T1"}')
    assert "assignment_id" in exc.value.message
    assert exc.value.ref == "reached"


def test_oversized_text_refused() -> None:
    big = json.dumps({"type": "hello", "uav_id": "u", "token": "x" * p.MAX_TEXT_BYTES, "version": 1})
    with pytest.raises(p.ProtocolError) as exc:
        p.parse_uav_message(big)
    assert exc.value.code == "oversized"


@settings(max_examples=100)
@given(st.one_of(st.text(max_size=200), st.binary(max_size=200)))
def test_arbitrary_text_only_raises_protocol_error(data: str | bytes) -> None:
    try:
        p.parse_uav_message(data)
    except p.ProtocolError as exc:
        assert exc.code in {"malformed_json", "invalid_message", "unknown_type", "oversized"}


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | finite | st.text(max_size=10),
    lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=8), c, max_size=4),
    max_leaves=12,
)


@settings(max_examples=100)
@given(kind=st.sampled_from(sorted(p.UAV_TYPES)), fields=st.dictionaries(st.text(max_size=12), json_values, max_size=6))
def test_structured_fuzz_only_raises_protocol_error(kind: str, fields: dict) -> None:
    try:
        msg = p.parse_uav_message(json.dumps({**fields, "type": kind}))
    except p.ProtocolError as exc:
        assert exc.code == "invalid_message"
        assert exc.ref == kind
    else:
        assert msg.type == kind


points_strategy = st.integers(0, 64).flatmap(
    lambda k: st.lists(vec3, min_size=k, max_size=k).map(lambda rows: np.array(rows, dtype=np.float32).reshape(-1, 3))
)


@given(
    uav=ident,
    seq=st.integers(0, p.MAX_SCAN_SEQ),
    stamp=finite,
    pose=st.tuples(finite, finite, finite, finite),
    pts=points_strategy,
    sensor=st.sampled_from(sorted(p.SENSORS)),
)
def test_scan_round_trip(uav: str, seq: int, stamp: float, pose: tuple, pts: np.ndarray, sensor: int) -> None:
    frame = p.ScanFrame(uav_id=uav, seq=seq, stamp=stamp, pose=pose, points=pts, sensor=sensor)
    data = p.encode_scan(frame)
    assert len(data) == p.SCAN_HEADER_BYTES + len(uav.encode()) + 12 * len(pts)
    back = p.decode_scan(data)
    assert (back.uav_id, back.seq, back.stamp, back.sensor) == (uav, seq, stamp, sensor)
    np.testing.assert_allclose(back.pose, np.float32(pose))
    assert back.points.dtype == np.float32
    np.testing.assert_array_equal(back.points, pts)


def _frame(n: int = 4) -> bytes:
    pts = np.arange(n * 3, dtype=np.float32).reshape(n, 3)
    return p.encode_scan(p.ScanFrame("uav1", 7, 1.5, (1.0, 2.0, 3.0, 0.5), pts))


def test_scan_header_layout() -> None:
    data = _frame()
    magic, version, id_len, sensor, _r, seq, stamp, x, y, z, yaw, count = struct.unpack_from("<4sBBBBQdffffI", data)
    assert (magic, version, id_len, sensor, seq, stamp, count) == (b"CSCN", 3, 4, p.SENSOR_LIDAR, 7, 1.5, 4)
    assert (x, y, z, yaw) == (1.0, 2.0, 3.0, 0.5)
    assert p.SCAN_HEADER_BYTES == 44
    depth = p.encode_scan(p.ScanFrame("uav1", 8, 1.5, (1.0, 2.0, 3.0, 0.5), np.zeros((2, 3), np.float32), 1))
    assert depth[6] == p.SENSOR_DEPTH == 1 and depth[7] == 0  # the sensor byte, then the reserved one


def test_scan_version_step() -> None:
    """Protocol 4 speaks scan format 3 (the sensor byte); a format-2 frame (protocol 3's, whose
    byte 6 was reserved) is refused by name, with its seq, and so is an unknown sensor."""
    assert (p.PROTOCOL_VERSION, p.SCAN_VERSION) == (4, 3)
    old = bytearray(_frame())
    old[4] = 2
    with pytest.raises(p.ProtocolError) as exc:
        p.decode_scan(bytes(old))
    assert exc.value.code == "bad_frame" and exc.value.seq is None
    assert "scan format version 2, expected 3" in exc.value.message and "sensor" in exc.value.message
    bad = bytearray(_frame())
    bad[6] = 7
    with pytest.raises(p.ProtocolError) as exc:
        p.decode_scan(bytes(bad))
    assert exc.value.code == "bad_frame" and exc.value.seq == 7 and "unknown sensor 7" in exc.value.message
    with pytest.raises(p.ProtocolError, match="unknown sensor 2"):
        p.encode_scan(p.ScanFrame("uav1", 1, 0.0, (0, 0, 0, 0), np.zeros((1, 3), np.float32), 2))


@given(sensor=st.integers(0, 255), reserved=st.integers(0, 255))
def test_sensor_byte_decides_acceptance(sensor: int, reserved: int) -> None:
    """Any header byte pair decodes iff the sensor is known (the reserved byte is not read)."""
    data = bytearray(_frame())
    data[6], data[7] = sensor, reserved
    if sensor in p.SENSORS:
        assert p.decode_scan(bytes(data)).sensor == sensor
    else:
        with pytest.raises(p.ProtocolError, match=f"unknown sensor {sensor}"):
            p.decode_scan(bytes(data))


@pytest.mark.parametrize(
    ("mutate", "code"),
    [
        (lambda d: b"XXXX" + d[4:], "bad_frame"),
        (lambda d: d[:4] + b"\x09" + d[5:], "bad_frame"),
        (lambda d: d[:-1], "bad_frame"),
        (lambda d: d + b"\x00" * 12, "bad_frame"),
        (lambda d: d[:10], "bad_frame"),
        (lambda d: d[:40] + struct.pack("<I", p.MAX_SCAN_POINTS + 1) + d[44:], "oversized"),
        (lambda d: d[:-4] + struct.pack("<f", float("nan")), "bad_frame"),
        (lambda d: d[:5] + b"\x00" + d[6:], "bad_frame"),
    ],
)
def test_corrupt_scans_refused(mutate, code: str) -> None:
    with pytest.raises(p.ProtocolError) as exc:
        p.decode_scan(mutate(_frame()))
    assert exc.value.code == code


def _with_seq(data: bytes, seq: int) -> bytes:
    return data[:8] + struct.pack("<Q", seq) + data[16:]


def test_seq_is_64_bit_and_never_wraps() -> None:
    """Past 2^32 a seq round-trips; past 2^63-1 it is refused by name, on both sides."""
    for seq in (2**32 - 1, 2**32, 2**40 + 3, p.MAX_SCAN_SEQ):
        assert p.decode_scan(_with_seq(_frame(), seq)).seq == seq
    with pytest.raises(p.ProtocolError) as exc:
        p.decode_scan(_with_seq(_frame(), p.MAX_SCAN_SEQ + 1))
    assert exc.value.code == "bad_frame" and "never wraps" in exc.value.message
    assert exc.value.seq == p.MAX_SCAN_SEQ + 1
    pts = np.zeros((1, 3), np.float32)
    with pytest.raises(p.ProtocolError, match="2\\^63"):
        p.encode_scan(p.ScanFrame("uav1", p.MAX_SCAN_SEQ + 1, 0.0, (0, 0, 0, 0), pts))


def test_refused_scan_names_its_seq() -> None:
    """Once the header is readable, every refusal carries the scan's seq (for the error reply)."""
    data = _frame()
    for bad in (data[:-4] + struct.pack("<f", float("nan")), data[:-1], data + b"\x00" * 12):
        with pytest.raises(p.ProtocolError) as exc:
            p.decode_scan(bad)
        assert exc.value.seq == 7 and exc.value.ref == "scan"
    with pytest.raises(p.ProtocolError) as exc:
        p.decode_scan(data, max_bytes=len(data) - 1)
    assert exc.value.code == "oversized" and exc.value.seq == 7
    with pytest.raises(p.ProtocolError) as exc:
        p.decode_scan(b"XXXX" + data[4:])
    assert exc.value.seq is None  # not a scan frame: its seq means nothing


def test_link_report_and_ack_fields() -> None:
    r = p.parse_uav_message(
        json.dumps({"type": "link_report", "agent_started": 1.0, "scans_dropped": 3, "dropped_seqs": [5, 9]})
    )
    assert isinstance(r, p.LinkReport) and r.scans_dropped == 3 and r.dropped_seqs == (5, 9)
    with pytest.raises(p.ProtocolError):
        p.parse_uav_message(json.dumps({"type": "link_report", "agent_started": 1.0, "scans_dropped": -1}))
    ack = p.parse_server_message(p.encode(p.ScanAck(seq=2**40, stored=True, duplicate=True)))
    assert isinstance(ack, p.ScanAck) and ack.duplicate and ack.seq == 2**40
    err = p.parse_server_message(p.encode(p.Error(code="bad_frame", message="x", ref="scan", seq=4)))
    assert isinstance(err, p.Error) and err.seq == 4


def test_scan_byte_limit() -> None:
    with pytest.raises(p.ProtocolError) as exc:
        p.decode_scan(_frame(100), max_bytes=200)
    assert exc.value.code == "oversized"


@settings(max_examples=100)
@given(st.binary(max_size=256))
def test_random_bytes_only_raise_protocol_error(data: bytes) -> None:
    try:
        p.decode_scan(data)
    except p.ProtocolError as exc:
        assert exc.code in {"bad_frame", "oversized"}


@given(st.binary(min_size=1, max_size=80), st.integers(0, 200))
def test_mutated_valid_frames_never_crash(noise: bytes, at: int) -> None:
    data = bytearray(_frame())
    at = min(at, len(data) - 1)
    data[at : at + len(noise)] = noise
    try:
        frame = p.decode_scan(bytes(data))
    except p.ProtocolError:
        return
    assert frame.points.shape[1] == 3


def test_encode_refuses_bad_shapes() -> None:
    with pytest.raises(p.ProtocolError):
        p.encode_scan(p.ScanFrame("u", 1, 0.0, (0, 0, 0, 0), np.zeros((3, 2), np.float32)))
    with pytest.raises(p.ProtocolError):
        p.encode_scan(p.ScanFrame("", 1, 0.0, (0, 0, 0, 0), np.zeros((3, 3), np.float32)))
    with pytest.raises(p.ProtocolError):
        p.encode_scan(p.ScanFrame("u", -1, 0.0, (0, 0, 0, 0), np.zeros((3, 3), np.float32)))


def test_path_points() -> None:
    pos = {"A": (0.0, 1.0, 2.0), "B": (3.0, 4.0, 5.0)}
    pts = p.path_points(["A", "B"], pos.__getitem__)
    assert [q.node for q in pts] == ["A", "B"] and pts[1].position == (3.0, 4.0, 5.0)
