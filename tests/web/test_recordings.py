"""The MCAP download on a real server: a mission with scans over real drone links, then the file."""

from __future__ import annotations

import io
import json
import time
from collections import Counter

import numpy as np
import pytest
from mcap.reader import make_reader
from websockets.sync.client import connect

from coopsar import protocol as proto
from tests.web.conftest import Api
from tests.web.server_proc import UAV_TOKENS, VIEWER

pytestmark = pytest.mark.integration


def test_recording_download_and_unknown_mission(api: Api, server) -> None:
    mid = api.post("/api/missions", {"mission": "mapping"}).json()["id"]
    links = []
    for uid in ("uav1", "uav2"):
        ws = connect(f"{server.ws_url}/ws/uav", max_size=None, open_timeout=5)
        hello = {"type": "hello", "uav_id": uid, "token": UAV_TOKENS[uid], "version": proto.PROTOCOL_VERSION}
        ws.send(json.dumps(hello))
        assert proto.parse_server_message(ws.recv(timeout=5)).type == "welcome"
        links.append((uid, ws))
    assert api.post(f"/api/missions/{mid}/start").status_code == 200
    sizes = {"uav1": [40, 70, 90], "uav2": [55]}
    for uid, ws in links:
        for seq, n in enumerate(sizes[uid]):
            pts = np.random.default_rng(seq).uniform(-5, 5, (n, 3)).astype(np.float32)
            ws.send(proto.encode_scan(proto.ScanFrame(uid, seq, 0.0, (0.5 * seq, 0.0, 1.0, 0.0), pts)))
        acks = 0
        while acks < len(sizes[uid]):
            acks += isinstance(proto.parse_server_message(ws.recv(timeout=10)), proto.ScanAck)
    assert api.post(f"/api/missions/{mid}/abort").status_code == 200
    for _, ws in links:
        ws.close()

    # the links' own closing events may land at any moment around the download, so the file's
    # event log must hold every event stored before it and be a prefix of those stored after
    before = api.get(f"/api/missions/{mid}/events", params={"limit": 10000}).json()
    r = api.get(f"/api/missions/{mid}/recording.mcap", token=VIEWER)
    assert r.status_code == 200, r.text
    assert f'filename="coopsar_{mid}.mcap"' in r.headers["content-disposition"]
    reader = make_reader(io.BytesIO(r.content))
    messages = list(reader.iter_messages())
    counts = Counter(c.topic for _s, c, _m in messages)
    assert counts["/uav/uav1/scan"] == 3 and counts["/uav/uav2/scan"] == 1
    events = api.get(f"/api/missions/{mid}/events", params={"limit": 10000}).json()
    logged = [json.loads(m.data)["name"] for _s, c, m in messages if c.topic == "/events"]
    assert len(before) > 0 and len(before) <= len(logged) <= len(events)
    assert logged == [e["kind"] for e in events[: len(logged)]]
    clouds = [json.loads(m.data) for _s, c, m in messages if c.topic == "/uav/uav1/scan"]
    assert [len(c["data"]) * 3 // 4 // 12 for c in clouds] == sizes["uav1"]
    assert {s.name for s, _c, _m in messages} >= {"foxglove.Log", "foxglove.PointCloud", "foxglove.PoseInFrame"}
    # the scans sit on the mission's timeline (server clock), not at the UAVs' stamp 0
    scan_t = [m.log_time for _s, c, m in messages if c.topic.endswith("/scan")]
    assert min(scan_t) >= round(events[0]["t"] * 1e9)
    folder = server.settings.data_dir / "recordings"
    end = time.time() + 10
    while any(folder.glob("*.mcap")) and time.time() < end:
        time.sleep(0.05)
    assert not any(folder.glob("*.mcap")), "the per-request file is removed once sent"

    # a corrupt segment row: the file lacks that scan and the operator gets a warning saying so
    seg = server.settings.data_dir / "scans" / mid / "uav2.seg"
    with seg.open("r+b") as f:
        f.seek(60)
        byte = f.read(1)
        f.seek(60)
        f.write(bytes([byte[0] ^ 0xFF]))
    r = api.get(f"/api/missions/{mid}/recording.mcap", token=VIEWER)
    assert r.status_code == 200
    topics = Counter(c.topic for _s, c, _m in make_reader(io.BytesIO(r.content)).iter_messages())
    assert topics["/uav/uav2/scan"] == 0 and topics["/uav/uav1/scan"] == 3
    warned = api.get(f"/api/missions/{mid}/events", params={"kind": "scans_unreadable"}).json()
    assert (
        len(warned) == 1
        and warned[0]["severity"] == "warning"
        and "lacks 1 stored scans" in warned[0]["data"]["message"]
    )

    missing = api.get("/api/missions/m9999/recording.mcap", token=VIEWER)
    assert missing.status_code == 404 and "no mission 'm9999'" in missing.json()["detail"]
    assert api.get(f"/api/missions/{mid}/recording.mcap", token=None).status_code == 401
