"""Export one stored mission as an MCAP file that Foxglove opens (``foxglove.*`` JSON schemas).

The recording is built after the fact from what the ground station keeps: the store
(:mod:`gcs.store`: mission, scenario, events, telemetry summaries) and the durable scan log
(:mod:`gcs.scanlog`). Nothing is recorded on the server's hot path, so any past mission can
be exported, also after a restart. Channels (log time = the event's or scan's time, in ns):

- ``/events`` (``foxglove.Log``): every stored event of the mission; the level is the
  event's severity (info -> INFO, warning -> WARNING, critical -> ERROR), ``name`` its kind,
  the message the UAV and the event's data as JSON.
- ``/tf`` (``foxglove.FrameTransform``): ``world`` -> ``<uav>/odom`` for each UAV of the
  scenario, its home pose (the prior that places its odometry frame; the merged map refines
  it), at the mission's first event. ``world`` is the scenario's ENU frame, metres.
- ``/graph`` (``foxglove.SceneUpdate``): the waypoint graph in ``world`` at the first event:
  a sphere per node (task nodes orange, others grey), the edges as one line list, labels.
  ``/tasks`` (``foxglove.SceneUpdate``): at each ``task_completed`` /
  ``delivery_completed`` event the task's node turns green.
- ``/uav/<id>/path`` (``foxglove.PosesInFrame``): the setpoints: each ``assignment`` event's
  node path in ``world`` (node positions; the yaw is left at 0).
- ``/uav/<id>/pose`` (``foxglove.PoseInFrame``): the UAV's pose at each stored scan (the
  SLAM pose the scan carries) in ``<uav>/odom``.
- ``/uav/<id>/scan`` (``foxglove.PointCloud``): every stored LiDAR scan, the body-frame points
  as float32 ``x y z`` with the scan pose as the cloud's pose, frame ``<uav>/odom``;
  ``/uav/<id>/depth``: the same for the depth-camera frames (protocol 4).
- ``/telemetry`` (``coopsar.TelemetrySummary``, a plain JSON schema): each stored summary
  (count, first/last time, last position, lowest battery, top speed, distance) at its last time.

Not recorded, because the store does not keep them: per-sample telemetry (summaries only,
see :mod:`gcs.store`), raw link messages, roll and pitch. A scan's time is the server clock
when it was stored (``received`` in the scan index); scans stored before that column existed
fall back to the frame's own stamp (the UAV's clock). Messages are written in time order
(per UAV in scan order), zstd-compressed chunks with an index, so viewers can seek.
"""

from __future__ import annotations

import base64
import heapq
import json
import os
import tempfile
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.writer import CompressionType, Writer

from coopsar.graph import WaypointGraph
from coopsar.protocol import SENSOR_DEPTH, ScanFrame
from coopsar.scenario import Scenario, ScenarioError, parse_scenario
from gcs.mission.records import Event, MissionRecord
from gcs.recording.schemas import (
    FLOAT32,
    LINE_LIST,
    LOG_LEVEL,
    UNUSED_PRIMITIVES,
    color,
    pose,
    schema_bytes,
    stamp,
    to_ns,
    vec3,
    yaw_quat,
)
from gcs.scanlog import ReplayStats, ScanLog
from gcs.store import Store

PROFILE = ""
"""MCAP profile: none (the channels use JSON, not ROS messages)."""

_EVENT_PAGE = 5000
_DONE_KINDS = ("task_completed", "delivery_completed")
_EMPTY: dict[str, list[Any]] = {k: [] for k in UNUSED_PRIMITIVES}


class UnknownMission(LookupError):
    """The store has no mission of that id (the message lists the ones it has)."""


@dataclass
class RecordingStats:
    """What an export wrote: messages per topic, and the time span covered (seconds)."""

    mission_id: str
    path: Path
    messages: dict[str, int] = field(default_factory=dict)
    start: float | None = None
    end: float | None = None
    unreadable_scans: int = 0

    @property
    def total(self) -> int:
        return sum(self.messages.values())


_Item = tuple[float, int, str, str, dict[str, Any]]
"""(time s, tie-break, topic, schema name, message): one message to write."""


def mission_events(store: Store, mission_id: str) -> list[Event]:
    """Every stored event of the mission, oldest first (the store pages by sequence number)."""
    out: list[Event] = []
    since = 0
    while True:
        page = store.events(mission_id, since=since, limit=_EVENT_PAGE)
        out.extend(page)
        if len(page) < _EVENT_PAGE:
            return out
        since = page[-1].seq


def stored_mission(store: Store, mission_id: str) -> tuple[MissionRecord, Scenario]:
    """The stored record of a mission and the scenario it ran (as stored with it).

    Raises:
        UnknownMission: the store has no such mission.
        ValueError: its stored scenario is missing or no longer parses.
    """
    try:
        record = store.mission(mission_id)
    except KeyError:
        have = ", ".join(m.id for m in store.missions()) or "none"
        raise UnknownMission(f"no mission {mission_id!r} in the store; it has: {have}") from None
    try:
        scenario = parse_scenario(store.scenario(record.scenario_id), f"mission {mission_id}")
    except KeyError:
        raise ValueError(f"mission {mission_id}: its scenario {record.scenario_id} is not in the store") from None
    except ScenarioError as exc:
        raise ValueError(f"mission {mission_id}: its stored scenario does not parse: {exc}") from None
    return record, scenario


def _log(e: Event) -> dict[str, Any]:
    who = f"{e.uav_id}: " if e.uav_id else ""
    return {
        "timestamp": stamp(e.t),
        "level": LOG_LEVEL.get(e.severity, 0),
        "message": f"{who}{e.kind} {json.dumps(e.data, sort_keys=True, default=str)}",
        "name": e.kind,
        "file": "",
        "line": 0,
    }


def _graph_items(graph: WaypointGraph, t0: float) -> Iterator[_Item]:
    ts = stamp(t0)
    spheres, texts = [], []
    for node, p in zip(graph.ids, graph.positions, strict=True):
        task = graph.kinds[node] == "task"
        c = color(1.0, 0.6, 0.1) if task else color(0.6, 0.6, 0.6)
        spheres.append({"pose": pose(*p), "size": vec3(0.3, 0.3, 0.3), "color": c})
        texts.append(
            {
                "pose": pose(p[0], p[1], p[2] + 0.35),
                "billboard": True,
                "font_size": 12.0,
                "scale_invariant": True,
                "color": color(1.0, 1.0, 1.0),
                "text": node,
            }
        )
    pts = [vec3(*graph.position(n)) for e in graph.edges for n in (e.a, e.b)]
    line = {
        "type": LINE_LIST,
        "pose": pose(0.0, 0.0, 0.0),
        "thickness": 0.05,
        "scale_invariant": False,
        "points": pts,
        "color": color(0.3, 0.7, 1.0),
        "colors": [],
        "indices": [],
    }
    entity = {
        "timestamp": ts,
        "frame_id": "world",
        "id": "graph",
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "metadata": [{"key": "scenario", "value": graph.scenario.name}],
        "spheres": spheres,
        "lines": [line],
        "texts": texts,
        **_EMPTY,
    }
    yield t0, 0, "/graph", "foxglove.SceneUpdate", {"deletions": [], "entities": [entity]}


def _event_items(events: list[Event], graph: WaypointGraph) -> Iterator[_Item]:
    for e in events:
        yield e.t, 2, "/events", "foxglove.Log", _log(e)
        if e.kind == "assignment" and e.uav_id and isinstance(e.data.get("path"), list):
            nodes = [n for n in e.data["path"] if n in graph.index]
            msg = {"timestamp": stamp(e.t), "frame_id": "world", "poses": [pose(*graph.position(n)) for n in nodes]}
            yield e.t, 2, f"/uav/{e.uav_id}/path", "foxglove.PosesInFrame", msg
        node = e.data.get("node")
        if e.kind in _DONE_KINDS and isinstance(node, str) and node in graph.index:
            entity = {
                "timestamp": stamp(e.t),
                "frame_id": "world",
                "id": f"done/{node}",
                "lifetime": {"sec": 0, "nsec": 0},
                "frame_locked": False,
                "metadata": [{"key": "task", "value": str(e.data.get("task", node))}],
                "spheres": [
                    {"pose": pose(*graph.position(node)), "size": vec3(0.4, 0.4, 0.4), "color": color(0.2, 0.9, 0.3)}
                ],
                "lines": [],
                "texts": [],
                **_EMPTY,
            }
            yield e.t, 2, "/tasks", "foxglove.SceneUpdate", {"deletions": [], "entities": [entity]}


def timed_scans(
    scans: ScanLog, mission_id: str, uav_id: str, unreadable: list[int]
) -> Iterator[tuple[float, ScanFrame]]:
    """One UAV's stored scans in order, each with its time on the mission's timeline.

    The time is the server clock when the scan was stored (``received``), else the frame's
    own stamp (scans indexed before that column existed). Unreadable index rows are skipped;
    their count is appended to ``unreadable`` once the scans are exhausted.
    """
    stats: list[ReplayStats] = []
    for f, received in scans.replay_timed(mission_id, stats, uav_id=uav_id):
        yield (received if received is not None else f.stamp), f
    unreadable.append(stats[0].unreadable if stats else 0)


def _scan_items(scans: ScanLog, mission_id: str, uav_id: str, unreadable: list[int]) -> Iterator[_Item]:
    frame_id = f"{uav_id}/odom"
    for t, f in timed_scans(scans, mission_id, uav_id, unreadable):
        x, y, z, yaw = f.pose
        p = pose(x, y, z, yaw)
        yield (
            t,
            1,
            f"/uav/{uav_id}/pose",
            "foxglove.PoseInFrame",
            {"timestamp": stamp(t), "frame_id": frame_id, "pose": p},
        )
        data = np.ascontiguousarray(f.points, dtype="<f4").tobytes()
        cloud = {
            "timestamp": stamp(t),
            "frame_id": frame_id,
            "pose": p,
            "point_stride": 12,
            "fields": [{"name": n, "offset": 4 * i, "type": FLOAT32} for i, n in enumerate("xyz")],
            "data": base64.b64encode(data).decode("ascii"),
        }
        # depth-camera points on their own topic: /scan stays the map's LiDAR input
        topic = "depth" if f.sensor == SENSOR_DEPTH else "scan"
        yield t, 1, f"/uav/{uav_id}/{topic}", "foxglove.PointCloud", cloud


def export_mission(store: Store, scans: ScanLog, mission_id: str, path: str | Path) -> RecordingStats:
    """Write mission ``mission_id`` as an MCAP file at ``path`` (atomically: temp file, then rename).

    Raises:
        UnknownMission: the store has no such mission.
        ValueError: its stored scenario is missing or no longer parses.
        OSError: ``path`` cannot be written.
    """
    record, scenario = stored_mission(store, mission_id)
    graph = WaypointGraph(scenario)
    events = mission_events(store, mission_id)
    t0 = events[0].t if events else record.created
    homes = []
    for u in scenario.uavs:
        tf = {
            "timestamp": stamp(t0),
            "parent_frame_id": "world",
            "child_frame_id": f"{u.id}/odom",
            "translation": vec3(*u.home.position),
            "rotation": yaw_quat(u.home.yaw),
        }
        homes.append((t0, 0, "/tf", "foxglove.FrameTransform", tf))
    telemetry = [
        (s.last_t if s.last_t is not None else t0, 3, "/telemetry", "coopsar.TelemetrySummary", _summary(s))
        for s in store.telemetry(mission_id)
    ]
    unreadable: list[int] = []
    streams = [
        iter(homes),
        _graph_items(graph, t0),
        _event_items(events, graph),
        iter(sorted(telemetry, key=lambda i: i[0])),
        *(_scan_items(scans, mission_id, u, unreadable) for u in scans.uavs(mission_id)),
    ]
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    stats = RecordingStats(mission_id, out)
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            _write(f, heapq.merge(*streams, key=lambda i: (i[0], i[1])), stats)
        os.replace(tmp, out)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    stats.unreadable_scans = sum(unreadable)
    return stats


def _summary(s: Any) -> dict[str, Any]:
    d = asdict(s)
    d.pop("mission_id", None)
    d["last_position"] = list(d["last_position"]) if d["last_position"] is not None else None
    return d


def _write(f: Any, items: Iterator[_Item], stats: RecordingStats) -> None:
    writer = Writer(f, compression=CompressionType.ZSTD)
    writer.start(profile=PROFILE, library="coopsar")
    schema_ids: dict[str, int] = {}
    channel_ids: dict[str, int] = {}
    seqs: dict[str, int] = {}
    for t, _order, topic, schema, msg in items:
        if schema not in schema_ids:
            schema_ids[schema] = writer.register_schema(name=schema, encoding="jsonschema", data=schema_bytes(schema))
        if topic not in channel_ids:
            channel_ids[topic] = writer.register_channel(
                topic=topic, message_encoding="json", schema_id=schema_ids[schema]
            )
        ns = to_ns(t)
        writer.add_message(
            channel_id=channel_ids[topic],
            log_time=ns,
            publish_time=ns,
            data=json.dumps(msg, separators=(",", ":")).encode(),
            sequence=seqs.get(topic, 0),
        )
        seqs[topic] = seqs.get(topic, 0) + 1
        stats.messages[topic] = stats.messages.get(topic, 0) + 1
        stats.start = t if stats.start is None else min(stats.start, t)
        stats.end = t if stats.end is None else max(stats.end, t)
    writer.finish()
