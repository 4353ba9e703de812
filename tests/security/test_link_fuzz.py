"""Drone-link fuzzer against a real ``coopsar serve`` process.

Malformed frames of every kind (garbage text, non-objects, unknown types, wrong types,
coerced values, absurd and non-finite numbers, deep nesting, oversized text, replayed
hellos, binary garbage and broken scan headers) are sent pipelined on one link. Every frame
must get exactly one non-fatal :class:`~coopsar.protocol.Error` reply (no frame of this
mix is dropped silently: the server documents no silent drop for a connected link), the
link must stay open, and the server's RSS must grow by less than 50 MB.

It sends 10,000 frames (in ``make test``; pipelined in batches of 100).
"""

from __future__ import annotations

import json
import random
import struct
from collections.abc import Callable
from pathlib import Path

import pytest
from websockets.sync.client import connect

from coopsar import protocol as proto
from tests.security.helpers import rss_mb, settled_rss_mb
from tests.web.server_proc import UAV_TOKENS, ServerProcess, write_config

pytestmark = pytest.mark.integration

CODES = {"malformed_json", "unknown_type", "invalid_message", "oversized", "too_deep", "bad_frame", "unexpected",
         "no_mission"}  # fmt: skip
BATCH = 100


def _text(r: random.Random) -> str:
    return "".join(chr(r.randrange(32, 0x2FF)) for _ in range(r.randrange(1, 80)))


def _garbage(r: random.Random) -> str:
    return r.choice(["{", "}", "[1,2", '{"type": "telemetry",', "nul", "\x00\x01", "{'a': 1}"]) + _text(r)


def _non_object(r: random.Random) -> str:
    return json.dumps(r.choice([[1, 2], 3, "hello", None, True, [{"type": "telemetry"}]]))


def _unknown_type(r: random.Random) -> str:
    return json.dumps({"type": r.choice(["", "welcome", "assignment", "x" * 40, "HELLO"]), "t": r.random()})


def _no_type(r: random.Random) -> str:
    return json.dumps({"t": 1.0, "position": [0, 0, 0], "kind": r.choice([1, "telemetry", None])})


_BAD_FIELDS: list[tuple[str, object]] = [
    ("armed", "yes"),
    ("armed", 1),
    ("position", [0, 0, False]),
    ("position", [0, 0]),
    ("position", [0, 0, 0, 0]),
    ("position", "0,0,0"),
    ("position", [1e308, 0, 0]),
    ("position", [0, -1e300, 0]),
    ("t", "12.5"),
    ("battery", 2.0),
    ("battery", "full"),
    ("velocity", {"x": 1}),
    ("mode", "M" * 100),
    ("extra_field", 1),
]


def _bad_telemetry(r: random.Random) -> str:
    field, value = r.choice(_BAD_FIELDS)
    return json.dumps({"type": "telemetry", "t": r.random(), "position": [1.0, 1.0, 1.0], field: value})


def _non_finite(r: random.Random) -> str:
    lit = r.choice(["NaN", "Infinity", "-Infinity", "1e400"])
    return '{"type": "telemetry", "t": 0, "position": [' + lit + ", 0, 0]}"


def _bad_request(r: random.Random) -> str:
    return json.dumps(r.choice([
        {"type": "task_request", "request_id": -1},
        {"type": "task_request", "request_id": 1.5},
        {"type": "task_request", "request_id": "7"},
        {"type": "reached", "assignment_id": 0, "node": ""},
        {"type": "link_report", "agent_started": "now"},
        {"type": "link_report", "agent_started": 1.0, "dropped_seqs": [1]},
    ]))  # fmt: skip


def _deep(r: random.Random) -> str:
    d = r.choice([17, 50, 1000, 30_000])
    return r.choice(["[" * d + "]" * d, '{"type": "telemetry", "a": ' + "[" * d + "]" * d + "}", "{" * d])


def _oversized(r: random.Random) -> str:
    return json.dumps({"type": "telemetry", "pad": "x" * (proto.MAX_TEXT_BYTES + r.randrange(1, 5000))})


def _second_hello(r: random.Random) -> str:
    hello = {"type": "hello", "uav_id": "uav1", "token": UAV_TOKENS["uav1"], "version": proto.PROTOCOL_VERSION}
    return json.dumps(hello)


def _no_mission(r: random.Random) -> str:
    return json.dumps({"type": "reached", "assignment_id": r.randrange(100), "node": "n1"})


def _scan_garbage(r: random.Random) -> bytes:
    return bytes(r.randrange(256) for _ in range(r.randrange(0, 120)))


def _scan_bad_header(r: random.Random) -> bytes:
    count = r.choice([0xFFFFFFFF, 10, proto.MAX_SCAN_POINTS + 1])
    head = struct.pack("<4sBBBBQdffffI", proto.SCAN_MAGIC, proto.SCAN_VERSION, 4, 0, 0, r.randrange(2**63), 0.0,
                       0, 0, 0, 0, count)  # fmt: skip
    return head + b"uav1" + b"\x00" * r.randrange(0, 64)


GENERATORS: list[Callable[[random.Random], str | bytes]] = [
    _garbage, _non_object, _unknown_type, _no_type, _bad_telemetry, _non_finite, _bad_request, _deep,
    _oversized, _second_hello, _no_mission, _scan_garbage, _scan_bad_header,
]  # fmt: skip


def _fuzz(tmp_path: Path, frames: int, seed: int) -> None:
    srv = ServerProcess(write_config(tmp_path / "cfg.json")).start()
    r = random.Random(seed)
    kinds: dict[str, int] = {}
    try:
        assert srv.proc is not None
        before = settled_rss_mb(srv.proc.pid)
        with connect(srv.ws, max_size=None, open_timeout=10) as ws:
            ws.send(_second_hello(r))
            assert isinstance(proto.parse_server_message(ws.recv(timeout=10)), proto.Welcome)
            for start in range(0, frames, BATCH):
                batch = [r.choice(GENERATORS) for _ in range(min(BATCH, frames - start))]
                for gen in batch:
                    ws.send(gen(r))
                for gen in batch:
                    reply = proto.parse_server_message(ws.recv(timeout=30))
                    assert isinstance(reply, proto.Error), (gen.__name__, reply)
                    assert reply.code in CODES and not reply.fatal, (gen.__name__, reply)
                    kinds[reply.code] = kinds.get(reply.code, 0) + 1
            ws.send(proto.encode(proto.TaskRequest(request_id=1)))
            assert isinstance(proto.parse_server_message(ws.recv(timeout=10)), proto.Idle)  # link still up
        after = rss_mb(srv.proc.pid)
        replies = sum(kinds.values())
        print(f"fuzz: {frames} frames, {replies} error replies {kinds}, RSS {before:.1f} -> {after:.1f} MiB")
        assert replies == frames
        assert after - before < 50.0
        assert not any("Traceback" in line for line in srv.lines), "\n".join(srv.lines[-40:])
    finally:
        srv.stop()


def test_link_fuzz_10000_frames(tmp_path: Path) -> None:
    """About 12 s on a loaded 2-core box, so it runs in ``make test``."""
    _fuzz(tmp_path, 10_000, seed=2)
