"""MCAP round trip: a mission flown on the real store and scan log, exported, read back with mcap's reader."""

from __future__ import annotations

import base64
import json
import sqlite3
from collections import Counter
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from coopsar import protocol as proto
from gcs.recording import UnknownMission, export_mission
from gcs.recording.mcap_export import mission_events
from gcs.scanlog import ScanLog
from tests.gcs.recording.conftest import Recorded


def read(path: Path) -> tuple[dict, list[tuple]]:
    """(summary, [(schema, channel, message)] in file order) of an MCAP file."""
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        messages = list(reader.iter_messages(log_time_order=False))
    return summary, messages


def test_round_trip_channels_schemas_and_counts(recorded: Recorded, tmp_path: Path) -> None:
    out = tmp_path / "m1.mcap"
    stats = export_mission(recorded.store, recorded.scans, "m1", out)
    summary, messages = read(out)
    topics = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
    assert all(c.message_encoding == "json" for c in summary.channels.values())
    assert all(s.encoding == "jsonschema" for s in summary.schemas.values())
    uavs = recorded.scans.uavs("m1")
    assert uavs == ["uav1", "uav2"]
    want = {"/events": "foxglove.Log", "/tf": "foxglove.FrameTransform", "/graph": "foxglove.SceneUpdate"}
    want["/tasks"] = "foxglove.SceneUpdate"
    for u in uavs:
        want |= {f"/uav/{u}/scan": "foxglove.PointCloud", f"/uav/{u}/pose": "foxglove.PoseInFrame"}
        want[f"/uav/{u}/path"] = "foxglove.PosesInFrame"
    want["/telemetry"] = "coopsar.TelemetrySummary"
    assert {t: s.name for t, s in topics.items()} == want
    for s in summary.schemas.values():
        assert json.loads(s.data)["title"] == s.name

    counts = Counter(ch.topic for _s, ch, _m in messages)
    assert counts == Counter(stats.messages)
    events = mission_events(recorded.store, "m1")
    assert counts["/events"] == len(events) > 20
    assert summary.statistics.channel_message_counts  # the summary's statistics agree with what was read
    by_id = {c.id: c.topic for c in summary.channels.values()}
    assert {by_id[k]: v for k, v in summary.statistics.channel_message_counts.items()} == dict(counts)
    for u in uavs:
        assert counts[f"/uav/{u}/scan"] == counts[f"/uav/{u}/pose"] == recorded.scans.count("m1", u) > 3
        assigned = [e for e in events if e.kind == "assignment" and e.uav_id == u]
        assert counts[f"/uav/{u}/path"] == len(assigned)
    assert counts["/tasks"] == sum(1 for e in events if e.kind == "task_completed")
    assert counts["/tf"] == 2 and counts["/graph"] == 1
    assert counts["/telemetry"] == len(recorded.store.telemetry("m1")) == 2

    times = [m.log_time for _s, _c, m in messages]
    assert times == sorted(times), "messages are written in time order"
    assert times[0] == round(events[0].t * 1e9) and times[-1] >= round(events[-1].t * 1e9)


def test_messages_decode_to_what_the_store_and_scan_log_hold(recorded: Recorded, tmp_path: Path) -> None:
    out = tmp_path / "m1.mcap"
    export_mission(recorded.store, recorded.scans, "m1", out)
    _summary, messages = read(out)
    events = mission_events(recorded.store, "m1")
    logs = [(m.log_time, json.loads(m.data)) for _s, c, m in messages if c.topic == "/events"]
    assert [d["name"] for _t, d in logs] == [e.kind for e in events]
    assert [t for t, _d in logs] == [round(e.t * 1e9) for e in events]
    level = {d["name"]: d["level"] for _t, d in logs}
    assert level["no_progress"] == 3 and level["task_completed"] == 2

    clouds = [(m.log_time, json.loads(m.data)) for _s, c, m in messages if c.topic == "/uav/uav2/scan"]
    assert len(clouds) == recorded.scans.count("m1", "uav2")
    for seq, (t, cloud) in enumerate(clouds):
        frame = recorded.frames[("uav2", seq)]
        pts = np.frombuffer(base64.b64decode(cloud["data"]), dtype="<f4").reshape(-1, 3)
        assert len(pts) == len(frame.points) and cloud["point_stride"] == 12
        np.testing.assert_array_equal(pts, frame.points)
        assert cloud["frame_id"] == "uav2/odom"
        assert cloud["pose"]["position"]["x"] == pytest.approx(frame.pose[0], abs=1e-5)
        assert cloud["pose"]["orientation"]["z"] == pytest.approx(np.sin(0.15), abs=1e-6)
        # the log time is when the server stored it, not the UAV's stamp (5000 s off here)
        assert abs(t / 1e9 - (frame.stamp - 5000.0)) < 1e-3
        assert cloud["timestamp"]["sec"] == t // 1_000_000_000

    tf = [json.loads(m.data) for _s, c, m in messages if c.topic == "/tf"]
    home = recorded.store.scenario(recorded.store.mission("m1").scenario_id)["uavs"][0]["home"]["position"]
    assert tf[0]["parent_frame_id"] == "world" and tf[0]["child_frame_id"] == "uav1/odom"
    assert [tf[0]["translation"][k] for k in "xyz"] == pytest.approx(home)
    graph = json.loads(next(m.data for _s, c, m in messages if c.topic == "/graph"))
    entity = graph["entities"][0]
    assert len(entity["spheres"]) == len(
        recorded.store.scenario(recorded.store.mission("m1").scenario_id)["graph"]["nodes"]
    )
    assert len(entity["lines"][0]["points"]) % 2 == 0 and entity["lines"][0]["points"]


def test_unknown_mission_is_refused_with_the_known_ones(recorded: Recorded, tmp_path: Path) -> None:
    with pytest.raises(UnknownMission, match=r"no mission 'm9'.*it has: m1"):
        export_mission(recorded.store, recorded.scans, "m9", tmp_path / "x.mcap")
    assert not list(tmp_path.glob("*.mcap*"))


def test_scans_stored_before_the_received_column_use_their_stamp(recorded: Recorded, tmp_path: Path) -> None:
    recorded.scans.close()
    with sqlite3.connect(recorded.db) as db:  # as an index written before the column existed
        db.execute("UPDATE scan_index SET received = NULL WHERE uav_id = 'uav1'")
    recorded.scans = ScanLog(recorded.db, recorded.data_dir)
    out = tmp_path / "m1.mcap"
    export_mission(recorded.store, recorded.scans, "m1", out)
    _summary, messages = read(out)
    t = [m.log_time for _s, c, m in messages if c.topic == "/uav/uav1/scan"]
    assert t[0] == round(recorded.frames[("uav1", 0)].stamp * 1e9)


def test_every_message_validates_against_its_channel_schema(recorded: Recorded, tmp_path: Path) -> None:
    out = tmp_path / "m1.mcap"
    export_mission(recorded.store, recorded.scans, "m1", out)
    _summary, messages = read(out)
    validators = {}
    for schema, _c, m in messages:
        v = validators.get(schema.id)
        if v is None:
            body = json.loads(schema.data)
            jsonschema.Draft202012Validator.check_schema(body)
            v = validators[schema.id] = jsonschema.Draft202012Validator(body)
        v.validate(json.loads(m.data))
    assert len(validators) == 7


def test_depth_camera_frames_have_their_own_topic(recorded: Recorded, tmp_path: Path) -> None:
    """A stored depth-camera frame is exported on ``/uav/<id>/depth``; ``/scan`` keeps the LiDAR's."""
    lidar = recorded.scans.count("m1", "uav1")
    t = recorded.store.events("m1")[-1].t
    for seq in (10_000, 10_001):
        f = proto.ScanFrame("uav1", seq, t, (0.0, 0.0, 1.0, 0.0), np.ones((7, 3), np.float32), proto.SENSOR_DEPTH)
        recorded.scans.append("m1", f, proto.encode_scan(f), received=t)
    export_mission(recorded.store, recorded.scans, "m1", tmp_path / "m1.mcap")
    _summary, messages = read(tmp_path / "m1.mcap")
    counts = Counter(ch.topic for _s, ch, _m in messages)
    assert counts["/uav/uav1/scan"] == lidar and counts["/uav/uav1/depth"] == 2
    assert counts["/uav/uav1/pose"] == lidar + 2 and "/uav/uav2/depth" not in counts
    msg = next(m for _s, ch, m in messages if ch.topic == "/uav/uav1/depth")
    data = base64.b64decode(json.loads(msg.data)["data"])
    np.testing.assert_array_equal(np.frombuffer(data, "<f4").reshape(-1, 3), np.ones((7, 3), np.float32))
