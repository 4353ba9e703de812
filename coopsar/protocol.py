"""The drone link wire protocol, shared by the ground station (``web/``) and the onboard agent.

One websocket per UAV carries two kinds of frame:

* **text frames**: one JSON object each, a typed message with a ``type`` field. The UAV
  opens with :class:`Hello` (its id, its link token and :data:`PROTOCOL_VERSION`); the
  server answers :class:`Welcome` or an :class:`Error` with ``fatal=True`` and closes.
* **binary frames**: scans in the format of :func:`encode_scan` / :func:`decode_scan`
  (a 44-byte little-endian header, the UAV id, then ``count * 3`` float32 body-frame
  points), each marked by the sensor that took it (:data:`SENSOR_LIDAR`: a 3-D LiDAR
  sweep, the map's input; :data:`SENSOR_DEPTH`: forward depth-camera points, for the
  search only). Both sensors share the UAV's one ``seq`` space and its acknowledgement.
  The server acknowledges each with :class:`ScanAck` carrying its ``seq`` once the scan is
  durably stored (``duplicate=True`` when an identical copy already was), or
  refuses it with an :class:`Error` whose ``seq`` names the scan (never both).

Scan sequence numbers are 64-bit and never wrap: :data:`MAX_SCAN_SEQ` (2^63-1, what an
SQLite integer holds) is the last valid one; a frame past it is refused, and an agent that
reaches it stops numbering (``seq_exhausted``) instead of starting again at 0.

Conversation of one task (UAV -> server, server -> UAV)::

    hello ->                  <- welcome (resume info if the mission already runs)
    telemetry (any rate) ->
    task_request ->           <- assignment (node path with positions) | idle | return_home
    reached (each node) ->
    ready (on_arrival=ready)  <- hold ... then land (both synchronised UAVs, same instant)
    action_done (after land) ->
    blocked (no progress on an edge) ->   <- assignment (another route) | idle
    abandoned (own failsafe gave it up) ->  <- assignment (from where it is now) | idle
    health (onboard counters grew) ->
                              <- hold | resume | land | return_home | abort (any time)
    scan (binary, any time) ->  <- scan_ack (once stored) | error with its seq (refused)
    link_report (after a reconnect, when loss counts grow) ->

Everything invalid (not JSON, unknown ``type``, wrong field types, oversized frames) gets an
:class:`Error` reply naming the problem, and the connection stays open unless the error is
fatal (refused hello, duplicate connection). The module imports only pydantic and numpy,
so the onboard agent can use it without the server's dependencies.

World frame: ENU, metres, seconds, radians (yaw CCW from +x), as everywhere else.
"""

from __future__ import annotations

import json
import re
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Annotated, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

PROTOCOL_VERSION = 4
"""Version the UAV states in its hello; the server refuses any other.

4: scan format 3, the header's sensor byte (depth-camera points besides LiDAR sweeps).
3: the ``abandoned`` message (a UAV's own failsafe gave up its assignment). 2: scan ``seq``
widened to u64 (scan format 2), ``scan_ack.duplicate``, ``error.seq`` and the
``link_report`` message. 1: the first version (u32 ``seq``)."""

MAX_TEXT_BYTES = 64 * 1024
"""Largest JSON message accepted (bytes of UTF-8)."""

MAX_JSON_DEPTH = 16
"""Deepest nesting of arrays and objects a JSON frame may have (the deepest message needs 4);
a deeper frame is refused with ``too_deep`` before Python's recursive decoder sees it."""

MAX_COORDINATE_M = 100_000.0
"""Largest absolute world coordinate any message may carry, metres: a sanity bound that
refuses absurd values (1e308) at parse time; the server also checks telemetry against the
scenario's arena plus a margin."""

MAX_SCAN_POINTS = 200_000
"""Largest point count one scan frame may carry."""

SCAN_MAGIC = b"CSCN"
SCAN_VERSION = 3
"""Scan format. 3: the first reserved byte is the sensor (:data:`SENSORS`). 2: u64 ``seq``."""
_SCAN_HEADER = struct.Struct("<4sBBBBQdffffI")
SCAN_HEADER_BYTES = _SCAN_HEADER.size
"""Header: magic, version, id length, sensor (u8), reserved (u8, 0), seq (u64), stamp (f64 s),
x, y, z, yaw (f32), count (u32)."""

SENSOR_LIDAR = 0
"""A 3-D LiDAR sweep: the map's input (merged) and the search's."""
SENSOR_DEPTH = 1
"""Forward depth-camera points (back-projected, thinned): the search's input only, never merged."""
SENSORS = {SENSOR_LIDAR: "lidar", SENSOR_DEPTH: "depth"}
"""Sensor byte -> name."""

MAX_SCAN_SEQ = 2**63 - 1
"""Largest scan sequence number (fits a signed 64-bit integer, as SQLite stores it)."""

MAX_SCAN_BYTES = SCAN_HEADER_BYTES + 255 + MAX_SCAN_POINTS * 12
"""Largest binary frame a decoder accepts."""

Coordinate = Annotated[float, Field(ge=-MAX_COORDINATE_M, le=MAX_COORDINATE_M)]
Vec3 = tuple[Coordinate, Coordinate, Coordinate]

ErrorCode = Literal[
    "malformed_json",
    "unknown_type",
    "invalid_message",
    "oversized",
    "too_deep",
    "bad_frame",
    "not_hello",
    "unknown_uav",
    "bad_token",
    "bad_version",
    "duplicate_connection",
    "no_mission",
    "unexpected",
    "seq_conflict",
    "storage",
    "internal",
]

SCAN_RETRY_CODES = frozenset({"storage", "internal"})
"""Scan refusals caused by the server, not the frame: the agent keeps the scan and re-sends it.
Every other scan error is final for that frame (the agent drops it and counts it refused)."""


class ProtocolError(ValueError):
    """A frame that cannot be accepted. ``code`` is one of :data:`ErrorCode`.

    ``seq`` is the scan's sequence number when a scan frame was refused after its header
    could be read (so the reply can name the scan).
    """

    def __init__(self, code: str, message: str, ref: str | None = None, seq: int | None = None) -> None:
        self.code = code
        self.message = message
        self.ref = ref
        self.seq = seq
        super().__init__(f"{code}: {message}")


class _Msg(BaseModel):
    """Base of every message: unknown fields refused, no NaN/inf. Frames are parsed in strict
    mode (:func:`_parse`): ``"armed": "yes"`` or a ``false`` inside a position is an error,
    not a coerced value; code building messages in Python may still pass lists for tuples."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


# --------------------------------------------------------------------------- UAV -> server


class Hello(_Msg):
    """First message of a connection: who the UAV is and which protocol it speaks."""

    type: Literal["hello"] = "hello"
    uav_id: str = Field(min_length=1, max_length=64)
    token: str = Field(max_length=256, description="The UAV's link token from the server settings.")
    version: int = Field(description="Protocol version the UAV speaks; must equal PROTOCOL_VERSION.")
    agent: str = Field("", max_length=128, description="Free-form software name and version, for logs.")


class Telemetry(_Msg):
    """State of the airframe, sent at any rate (the agent sends about 10-20 Hz)."""

    type: Literal["telemetry"] = "telemetry"
    t: float = Field(description="UAV clock, seconds.")
    position: Vec3
    velocity: Vec3 = (0.0, 0.0, 0.0)
    yaw: float = 0.0
    battery: float = Field(1.0, ge=0.0, le=1.0, description="Remaining charge as a fraction.")
    mode: str = Field("", max_length=32, description="Autopilot mode name (OFFBOARD, GUIDED, LAND...).")
    armed: bool = False
    landed: bool = True
    node: str | None = Field(None, max_length=64, description="Graph node the UAV is at, if any.")


class TaskRequest(_Msg):
    """Ask for the next task; sent at take-off and after each finished assignment."""

    type: Literal["task_request"] = "task_request"
    request_id: int = Field(ge=0, description="Echoed in the reply so the UAV can match it.")
    node: str | None = Field(None, max_length=64, description="Node the UAV is at (default: the server's record).")


class Reached(_Msg):
    """The UAV reached a node of its current path (intermediate or goal)."""

    type: Literal["reached"] = "reached"
    assignment_id: int = Field(ge=0)
    node: str = Field(min_length=1, max_length=64)


class Ready(_Msg):
    """Hovering at the goal of an ``on_arrival="ready"`` assignment, waiting to land in sync."""

    type: Literal["ready"] = "ready"
    assignment_id: int = Field(ge=0)
    node: str = Field(min_length=1, max_length=64)


class ActionDone(_Msg):
    """The on-arrival action finished (landed for the duration and took off again)."""

    type: Literal["action_done"] = "action_done"
    assignment_id: int = Field(ge=0)
    action: Literal["land"] = "land"
    node: str = Field(min_length=1, max_length=64)


class LinkReport(_Msg):
    """What the agent's link lost or had refused, cumulative since ``agent_started``.

    Sent after each (re)connect and whenever a count grows, so an outage that overflowed the
    scan buffer is reported once the link is back. The server turns growth into warning
    events (``scan_buffer_overflow``) the operator sees.
    """

    type: Literal["link_report"] = "link_report"
    agent_started: float = Field(description="Wall clock when this agent process started (identifies the counts).")
    scans_dropped: int = Field(0, ge=0, description="Scans dropped unsent because the bounded buffer overflowed.")
    scans_refused: int = Field(0, ge=0, description="Scans the server refused with an error.")
    messages_dropped: int = Field(0, ge=0, description="Control messages dropped because the outbox overflowed.")
    dropped_seqs: tuple[int, int] | None = Field(None, description="Lowest and highest seq dropped so far.")


class Blocked(_Msg):
    """The UAV made no progress on one edge of its path for a while: it is blocked.

    The server marks the edge ``from_node``-``to_node`` blocked for this UAV's class,
    cancels the assignment, and re-plans (another route, or the task goes to another UAV);
    the UAV hovers where it is until the new assignment (or an ``idle``) arrives.
    """

    type: Literal["blocked"] = "blocked"
    assignment_id: int = Field(ge=0)
    from_node: str = Field(min_length=1, max_length=64, description="Last node passed (the edge's start).")
    to_node: str = Field(min_length=1, max_length=64, description="The node it could not reach.")
    position: Vec3 = Field(description="Where the UAV is, world frame.")
    stalled_s: float = Field(ge=0.0, description="Flying time without progress, seconds.")


class Abandoned(_Msg):
    """The UAV gave up an assignment on its own: its link-loss failsafe flew it home or landed it.

    Sent when the link is back after the failsafe fired (the ground station restarted, or
    the link was down longer than the agent's ``link_loss_timeout_s``). The server cancels
    the assignment, puts its task back in the pool and plans the UAV again from ``node``,
    with an operator alert; without it the server would send the old leg again, from a
    place the UAV no longer is.
    """

    type: Literal["abandoned"] = "abandoned"
    assignment_id: int = Field(ge=0)
    reason: str = Field(min_length=1, max_length=200, description="What gave it up (e.g. the failsafe's action).")
    node: str | None = Field(
        None, max_length=64, description="The graph node the UAV is at or last passed (default: nearest by position)."
    )
    position: Vec3 = Field(description="Where the UAV is, world frame.")
    landed: bool = Field(description="On the ground now (the next assignment starts with a take-off).")


class Health(_Msg):
    """Onboard health counters, sent when one of them grows (at most about once a second).

    The counters are cumulative since the agent started, so a lost or repeated message
    loses nothing: the server raises an alert for each increase it sees.
    """

    type: Literal["health"] = "health"
    t: float = Field(description="UAV clock, seconds.")
    tick_overruns: int = Field(0, ge=0, description="Control ticks that ran over 3 budgets (cumulative).")
    tick_max_ms: float = Field(0.0, ge=0.0, description="Longest control tick so far, milliseconds.")
    scans_dropped: int = Field(0, ge=0, description="Scans lost when the bounded scan buffer overflowed (cumulative).")
    autopilot_lost: bool = Field(
        False, description="The autopilot's heartbeat is missing now (the agent stopped commanding)."
    )
    autopilot_losses: int = Field(0, ge=0, description="Times the autopilot's heartbeat was lost (cumulative).")
    offboard_losses: int = Field(
        0,
        ge=0,
        description="Times the autopilot left offboard control while the agent flew it (cumulative): its "
        "offboard-loss failsafe after a setpoint-stream gap, or a mode change made by somebody else.",
    )


UavMessage = Annotated[
    Hello | Telemetry | TaskRequest | Reached | Ready | ActionDone | LinkReport | Blocked | Abandoned | Health,
    Field(discriminator="type"),
]


# --------------------------------------------------------------------------- server -> UAV


class PathPoint(_Msg):
    """One node of an assignment's path, with its world position."""

    node: str
    position: Vec3


class Welcome(_Msg):
    """Hello accepted. ``assignment`` is the UAV's unfinished assignment when resuming."""

    type: Literal["welcome"] = "welcome"
    uav_id: str
    version: int = PROTOCOL_VERSION
    server_time: float
    mission_id: str | None = None
    mission_state: str | None = None
    node: str | None = Field(None, description="Node the server has the UAV at.")
    assignment: Assignment | None = None


class Assignment(_Msg):
    """Fly ``path`` node by node (reporting :class:`Reached` at each), then do ``on_arrival``.

    ``path[0]`` is the node the UAV is at; the goal is ``path[-1]``. ``start_delay_s``
    delays take-off (the paper held UAV 1 for 10 s to synchronise with UAV 2).
    """

    type: Literal["assignment"] = "assignment"
    assignment_id: int = Field(ge=0)
    mission_id: str
    request_id: int | None = None
    kind: Literal["task", "delivery", "return"] = "task"
    task: str | None = Field(None, description="Task or delivery node id; None for a return.")
    path: list[PathPoint] = Field(min_length=1)
    speed: float = Field(gt=0.0, description="Cruise speed to plan with, m/s.")
    on_arrival: Literal["none", "land", "ready", "finish"] = "none"
    land_duration_s: float = Field(0.0, ge=0.0)
    landing_height: float | None = Field(None, description="World z when landed at the goal.")
    start_delay_s: float = Field(0.0, ge=0.0)


class Idle(_Msg):
    """No task available right now; ask again after ``retry_after_s`` (or on a server push)."""

    type: Literal["idle"] = "idle"
    request_id: int | None = None
    reason: str
    retry_after_s: float = 1.0


class Hold(_Msg):
    """Hover in place (at ``node`` if given) until ``resume``, ``land`` or a new assignment."""

    type: Literal["hold"] = "hold"
    reason: str
    node: str | None = None
    assignment_id: int | None = None


class Resume(_Msg):
    """Continue the current assignment after a hold."""

    type: Literal["resume"] = "resume"
    assignment_id: int | None = None
    reason: str = ""


class Land(_Msg):
    """Land now where you are. Synchronised landings carry the same ``sync_id`` and ``issued_at``."""

    type: Literal["land"] = "land"
    reason: str
    assignment_id: int | None = None
    node: str | None = None
    duration_s: float | None = Field(None, ge=0.0, description="Stay landed this long then take off; None: stay.")
    landing_height: float | None = None
    sync_id: str | None = None
    issued_at: float = Field(description="Server clock when the command was issued, seconds.")


class ReturnHome(_Msg):
    """Fly ``path`` home (or to the mission's final node) and land; sent when all tasks are done."""

    type: Literal["return_home"] = "return_home"
    assignment_id: int = Field(ge=0)
    request_id: int | None = None
    reason: str
    path: list[PathPoint] = Field(min_length=1)
    speed: float = Field(gt=0.0)


class Abort(_Msg):
    """Stop the mission: hover, then land at once unless told otherwise."""

    type: Literal["abort"] = "abort"
    reason: str
    land: bool = True


class ScanAck(_Msg):
    """The scan ``seq`` is durably stored: the UAV may drop it from its buffer.

    ``stored`` is True in every ack the server sends (a scan it cannot keep is refused with
    an :class:`Error` instead). ``duplicate`` is True when this frame was a re-send of one
    stored earlier (also across a server restart): acknowledged again, not stored twice.
    """

    type: Literal["scan_ack"] = "scan_ack"
    seq: int
    stored: bool
    duplicate: bool = False


class MissionComplete(_Msg):
    """The mission is over for this UAV (it is home); no more requests are needed."""

    type: Literal["mission_complete"] = "mission_complete"
    mission_id: str
    reason: str = ""
    request_id: int | None = Field(None, description="Set when it answers a task_request.")


class Error(_Msg):
    """A refused frame or request. ``fatal`` errors are followed by the server closing the link."""

    type: Literal["error"] = "error"
    code: str
    message: str
    ref: str | None = Field(None, description="Type of the message that caused it, when known.")
    fatal: bool = False
    seq: int | None = Field(None, description="The refused scan's seq (``ref='scan'``), when its header was readable.")


Welcome.model_rebuild()

ServerMessage = Annotated[
    Welcome | Assignment | Idle | Hold | Resume | Land | ReturnHome | Abort | ScanAck | MissionComplete | Error,
    Field(discriminator="type"),
]

_UAV_ADAPTER: TypeAdapter[UavMessage] = TypeAdapter(UavMessage)
_SERVER_ADAPTER: TypeAdapter[ServerMessage] = TypeAdapter(ServerMessage)
UAV_TYPES: frozenset[str] = frozenset(
    ["hello", "telemetry", "task_request", "reached", "ready", "action_done", "link_report", "blocked", "health"]
)
SERVER_TYPES: frozenset[str] = frozenset(
    [
        "welcome",
        "assignment",
        "idle",
        "hold",
        "resume",
        "land",
        "return_home",
        "abort",
        "scan_ack",
        "mission_complete",
        "error",
    ]
)


_STRING = re.compile(r'"(?:[^"\\]|\\.)*"')
_BRACKET = re.compile(r"[\[\]{}]")


def json_depth(text: str | bytes) -> int:
    """Deepest nesting of arrays/objects in ``text`` (strings skipped), without recursion."""
    if isinstance(text, bytes):
        text = text.decode("utf-8", errors="replace")
    depth = deepest = 0
    for b in _BRACKET.findall(_STRING.sub('""', text)):
        if b in "[{":
            depth += 1
            deepest = max(deepest, depth)
        else:
            depth -= 1
    return deepest


def _parse(text: str | bytes, adapter: TypeAdapter, known: frozenset[str], side: str) -> BaseModel:
    size = len(text) if isinstance(text, bytes) or len(text) * 4 <= MAX_TEXT_BYTES else len(text.encode())
    if size > MAX_TEXT_BYTES:
        raise ProtocolError("oversized", f"message of {size} bytes exceeds the {MAX_TEXT_BYTES}-byte limit")
    try:
        return adapter.validate_json(text, strict=True)  # fast path (its parser is iterative); errors diagnosed below
    except ValidationError as exc:
        first = exc
    depth = json_depth(text)
    if depth > MAX_JSON_DEPTH:
        raise ProtocolError("too_deep", f"JSON nested {depth} deep exceeds the limit of {MAX_JSON_DEPTH}")
    try:
        data = json.loads(text)
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as exc:
        raise ProtocolError("malformed_json", f"not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise ProtocolError("invalid_message", f"a message must be a JSON object, got {type(data).__name__}")
    kind = data.get("type")
    if not isinstance(kind, str):
        raise ProtocolError("invalid_message", "missing or non-string 'type' field")
    if kind not in known:
        raise ProtocolError("unknown_type", f"unknown {side} message type {kind!r}; expected one of {sorted(known)}")
    parts = []
    for e in first.errors(include_url=False, include_context=False):
        loc = ".".join(str(p) for p in e["loc"][1:]) or "(message)"
        parts.append(f"{loc}: {e['msg']}")
    raise ProtocolError("invalid_message", f"bad {kind!r} message: " + "; ".join(parts), ref=kind) from None


def parse_uav_message(
    text: str | bytes,
) -> Hello | Telemetry | TaskRequest | Reached | Ready | ActionDone | LinkReport | Blocked | Health:
    """Parse one text frame a UAV sent.

    Raises:
        ProtocolError: with code ``oversized``, ``malformed_json``, ``invalid_message`` or
            ``unknown_type`` and a message naming what was wrong.
    """
    return _parse(text, _UAV_ADAPTER, UAV_TYPES, "UAV")  # type: ignore[return-value]


def parse_server_message(text: str | bytes) -> BaseModel:
    """Parse one text frame the server sent (used by the onboard agent).

    Raises:
        ProtocolError: as :func:`parse_uav_message`.
    """
    return _parse(text, _SERVER_ADAPTER, SERVER_TYPES, "server")


def encode(message: BaseModel) -> str:
    """Serialise a message as the JSON text of one frame."""
    return message.model_dump_json()


def path_points(nodes: list[str], position: Callable[[str], Sequence[float]]) -> list[PathPoint]:
    """Build an assignment path from node ids and a function node id -> world position."""
    return [PathPoint(node=n, position=(float(p[0]), float(p[1]), float(p[2]))) for n in nodes for p in [position(n)]]


# --------------------------------------------------------------------------- binary scans


@dataclass(frozen=True)
class ScanFrame:
    """One scan: body-frame points, the pose they were taken at and the sensor that took them.

    Attributes:
        uav_id: the sending UAV.
        seq: per-UAV sequence number (0..:data:`MAX_SCAN_SEQ`), the key for acknowledgement
            and de-duplication (with the mission and the UAV).
        stamp: UAV clock when the scan was taken, seconds.
        pose: ``(x, y, z, yaw)`` of the body in the world frame.
        points: ``(K, 3)`` float32 points in the body frame (x forward, y left, z up).
        sensor: :data:`SENSOR_LIDAR` (default) or :data:`SENSOR_DEPTH`.
    """

    uav_id: str
    seq: int
    stamp: float
    pose: tuple[float, float, float, float]
    points: NDArray[np.float32]
    sensor: int = SENSOR_LIDAR


def encode_scan(frame: ScanFrame) -> bytes:
    """Pack a scan into one binary frame.

    Raises:
        ProtocolError: ``bad_frame`` when a field does not fit the format.
    """
    uid = frame.uav_id.encode()
    if not 1 <= len(uid) <= 255:
        raise ProtocolError("bad_frame", f"uav id must be 1..255 UTF-8 bytes, got {len(uid)}")
    if not 0 <= frame.seq <= MAX_SCAN_SEQ:
        raise ProtocolError("bad_frame", f"seq {frame.seq} outside 0..2^63-1")
    pts = np.ascontiguousarray(frame.points, dtype="<f4")
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ProtocolError("bad_frame", f"points must be (K, 3), got {pts.shape}")
    if len(pts) > MAX_SCAN_POINTS:
        raise ProtocolError("oversized", f"{len(pts)} points exceed the {MAX_SCAN_POINTS}-point limit")
    if frame.sensor not in SENSORS:
        raise ProtocolError("bad_frame", f"unknown sensor {frame.sensor!r}; known: {_sensor_list()}")
    x, y, z, yaw = (float(v) for v in frame.pose)
    header = _SCAN_HEADER.pack(
        SCAN_MAGIC, SCAN_VERSION, len(uid), frame.sensor, 0, frame.seq, frame.stamp, x, y, z, yaw, len(pts)
    )
    return header + uid + pts.tobytes()


def decode_scan(data: bytes, max_bytes: int = MAX_SCAN_BYTES) -> ScanFrame:
    """Unpack and check one binary scan frame.

    Raises:
        ProtocolError: ``oversized`` past ``max_bytes``; ``bad_frame`` for a wrong magic or
            version, a length that disagrees with the header, or non-finite values.
    """
    if len(data) < SCAN_HEADER_BYTES:
        if len(data) > max_bytes:
            raise ProtocolError("oversized", f"scan frame of {len(data)} bytes exceeds the {max_bytes}-byte limit")
        raise ProtocolError("bad_frame", f"scan frame of {len(data)} bytes is shorter than its header")
    magic, version, id_len, sensor, _reserved, seq, stamp, x, y, z, yaw, count = _SCAN_HEADER.unpack_from(data)
    known = seq if magic == SCAN_MAGIC and version == SCAN_VERSION else None

    def refuse(code: str, message: str) -> ProtocolError:
        return ProtocolError(code, message, "scan", known)

    if len(data) > max_bytes:
        raise refuse("oversized", f"scan frame of {len(data)} bytes exceeds the {max_bytes}-byte limit")
    if magic != SCAN_MAGIC:
        raise refuse("bad_frame", f"bad magic {magic!r}, expected {SCAN_MAGIC!r}")
    if version != SCAN_VERSION:
        raise refuse(
            "bad_frame",
            f"scan format version {version}, expected {SCAN_VERSION} (protocol {PROTOCOL_VERSION}: format 3 "
            "carries the sensor byte; update the agent)",
        )
    if sensor not in SENSORS:
        raise refuse("bad_frame", f"unknown sensor {sensor} in scan header; known: {_sensor_list()}")
    if seq > MAX_SCAN_SEQ:
        raise refuse("bad_frame", f"seq {seq} exceeds the largest scan sequence number 2^63-1 (seq never wraps)")
    if id_len == 0:
        raise refuse("bad_frame", "empty uav id")
    if count > MAX_SCAN_POINTS:
        raise refuse("oversized", f"{count} points exceed the {MAX_SCAN_POINTS}-point limit")
    expected = SCAN_HEADER_BYTES + id_len + count * 12
    if len(data) != expected:
        raise refuse("bad_frame", f"frame is {len(data)} bytes but its header implies {expected}")
    try:
        uav_id = data[SCAN_HEADER_BYTES : SCAN_HEADER_BYTES + id_len].decode()
    except UnicodeDecodeError:
        raise refuse("bad_frame", "uav id is not UTF-8") from None
    pose = (x, y, z, yaw)
    if not all(np.isfinite(v) for v in (*pose, stamp)):
        raise refuse("bad_frame", "pose or stamp is not finite")
    points = np.frombuffer(data, dtype="<f4", count=count * 3, offset=SCAN_HEADER_BYTES + id_len).reshape(count, 3)
    if not np.isfinite(points).all():
        raise refuse("bad_frame", "points contain NaN or infinity")
    return ScanFrame(uav_id=uav_id, seq=seq, stamp=stamp, pose=pose, points=points.astype(np.float32), sensor=sensor)


def _sensor_list() -> str:
    return ", ".join(f"{k} {v}" for k, v in SENSORS.items())
