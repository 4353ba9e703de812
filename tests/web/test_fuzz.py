"""Fuzzing the real server: random drone-link frames (hypothesis) and the REST API (schemathesis).

Whatever arrives, the server answers with a clear error (or a valid reply), keeps the link
open and keeps serving; no request yields a 5xx.
"""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from schemathesis.checks import not_a_server_error
from websockets.sync.client import connect

from coopsar import protocol as proto
from tests.web.server_proc import OPERATOR, UAV_TOKENS

pytestmark = pytest.mark.integration

CODES = {
    "malformed_json",
    "unknown_type",
    "invalid_message",
    "oversized",
    "bad_frame",
    "no_mission",
    "unexpected",
    "seq_conflict",
}


@pytest.fixture(scope="module")
def link(server):
    ws = connect(f"{server.ws_url}/ws/uav", max_size=None, open_timeout=5)
    ws.send(
        json.dumps({"type": "hello", "uav_id": "uav1", "token": UAV_TOKENS["uav1"], "version": proto.PROTOCOL_VERSION})
    )
    assert isinstance(proto.parse_server_message(ws.recv(timeout=5)), proto.Welcome)
    yield ws
    ws.close()


def _alive(ws) -> None:
    ws.send(proto.encode(proto.TaskRequest(request_id=77)))
    for _ in range(5):
        reply = proto.parse_server_message(ws.recv(timeout=5))
        if isinstance(reply, proto.Idle) and reply.request_id == 77:
            return
    raise AssertionError("link stopped answering")


json_leaf = st.none() | st.booleans() | st.integers(-(2**40), 2**40) | st.floats(allow_nan=False) | st.text(max_size=12)
json_value = st.recursive(
    json_leaf, lambda c: st.lists(c, max_size=3) | st.dictionaries(st.text(max_size=8), c, max_size=3), max_leaves=10
)
fields = st.dictionaries(
    st.sampled_from(
        [
            "uav_id",
            "token",
            "version",
            "t",
            "position",
            "velocity",
            "battery",
            "node",
            "request_id",
            "assignment_id",
            "action",
            "mode",
            "armed",
            "landed",
            "extra",
        ]
    ),
    json_value,
    max_size=6,
)
frames = st.one_of(
    st.text(max_size=300),
    st.builds(lambda k, f: json.dumps({**f, "type": k}), st.sampled_from([*proto.UAV_TYPES, "bogus", ""]), fields),
    st.binary(max_size=300),
)


@settings(max_examples=80, deadline=None, suppress_health_check=list(HealthCheck))
@given(frame=frames)
def test_random_frames_get_clear_errors(link, frame: str | bytes) -> None:
    link.send(frame)
    if isinstance(frame, str):
        try:
            msg = proto.parse_uav_message(frame)
        except proto.ProtocolError:
            msg = None
        if isinstance(msg, proto.Telemetry):
            _alive(link)
            return
    reply = proto.parse_server_message(link.recv(timeout=5))
    if isinstance(reply, proto.Error):
        assert reply.code in CODES and reply.message and not reply.fatal
    else:
        assert isinstance(reply, proto.Idle | proto.ScanAck), reply
    _alive(link)


@settings(max_examples=40, deadline=None, suppress_health_check=list(HealthCheck))
@given(noise=st.binary(min_size=1, max_size=16), at=st.integers(0, 80), count=st.integers(0, 300))
def test_mutated_scans_never_break_the_link(link, noise: bytes, at: int, count: int) -> None:
    pts = np.ones((count, 3), np.float32)
    data = bytearray(proto.encode_scan(proto.ScanFrame("uav1", 1000 + at, 0.0, (0, 0, 1, 0), pts)))
    at = min(at, len(data) - 1)
    data[at : at + len(noise)] = noise
    link.send(bytes(data))
    reply = proto.parse_server_message(link.recv(timeout=5))
    assert isinstance(reply, proto.ScanAck | proto.Error), reply
    if isinstance(reply, proto.Error):
        # seq_conflict: the mutation changed a scan whose seq an earlier example already stored
        assert reply.code in {"bad_frame", "oversized", "seq_conflict"} and reply.message
    _alive(link)


def test_header_claims_more_points_than_sent(link) -> None:
    data = bytearray(proto.encode_scan(proto.ScanFrame("uav1", 5, 0.0, (0, 0, 1, 0), np.zeros((2, 3), np.float32))))
    data[40:44] = struct.pack("<I", 1000)  # the point count, last field of the 44-byte header
    link.send(bytes(data))
    reply = proto.parse_server_message(link.recv(timeout=5))
    assert isinstance(reply, proto.Error) and "header implies" in reply.message
    _alive(link)


def test_rest_api_never_fails(server) -> None:
    """Every /api operation, fed schema-generated requests with an operator token: never a 5xx."""
    schema = schemathesis.openapi.from_url(f"{server.url}/openapi.json").include(path_regex="^/api/")
    headers = {"Authorization": f"Bearer {OPERATOR}"}
    ran = 0
    for result in schema.get_all_operations():
        operation = result.ok()

        @settings(max_examples=4, deadline=None, suppress_health_check=list(HealthCheck), database=None)
        @given(case=operation.as_strategy())
        def check(case) -> None:
            case.call_and_validate(headers=headers, checks=[not_a_server_error])

        check()
        ran += 1
    assert ran >= 25
