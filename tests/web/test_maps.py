"""Scans over the drone link become a merged map at mission end, downloadable as PLY."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest
from websockets.sync.client import connect

from coopsar import protocol as proto
from coopsar.geometry import Boxes, raycast
from coopsar.scenario import Scenario
from tests.web.conftest import Api
from tests.web.server_proc import UAV_TOKENS

pytestmark = pytest.mark.integration


def scan(scenario: Scenario, uav_id: str, odom: tuple[float, float, float, float], n: int = 3000) -> np.ndarray:
    """Body-frame LiDAR returns of the arena seen from odometry pose ``odom`` of ``uav_id``."""
    u = scenario.uav(uav_id)
    yaw0 = u.home.yaw
    c, s = math.cos(yaw0), math.sin(yaw0)
    x, y, z, yaw = odom
    origin = np.array(u.home.position) + np.array([c * x - s * y, s * x + c * y, z])
    rng = np.random.default_rng(abs(hash(uav_id)) % 2**32)
    d = rng.normal(size=(n, 3))
    d[:, 2] *= 0.3
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = raycast(np.broadcast_to(origin, d.shape), d, Boxes.from_scenario(scenario), max_range=30.0)
    keep = np.isfinite(r) & (r > 0.5)
    world = d[keep] * r[keep, None]
    a = -(yaw0 + yaw)
    rot = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    return (world @ rot.T).astype(np.float32)


def test_scans_to_merged_map(api: Api, server, sapience: Scenario) -> None:
    mid = api.post("/api/missions", {"mission": "mapping"}).json()["id"]
    links = []
    for uid in ("uav1", "uav2"):
        ws = connect(f"{server.ws_url}/ws/uav", max_size=None, open_timeout=5)
        ws.send(
            json.dumps({"type": "hello", "uav_id": uid, "token": UAV_TOKENS[uid], "version": proto.PROTOCOL_VERSION})
        )
        assert proto.parse_server_message(ws.recv(timeout=5)).type == "welcome"
        links.append((uid, ws))
    assert api.post(f"/api/missions/{mid}/start").status_code == 200
    for uid, ws in links:
        for seq, pose in enumerate([(0.0, 0.0, 1.0, 0.0), (0.5, 0.0, 1.0, 0.0)]):
            ws.send(proto.encode_scan(proto.ScanFrame(uid, seq, 0.0, pose, scan(sapience, uid, pose))))
        acks = []
        while len(acks) < 2:
            msg = proto.parse_server_message(ws.recv(timeout=10))
            if isinstance(msg, proto.ScanAck):
                acks.append(msg.seq)
        assert acks == [0, 1]
    live = api.get(f"/api/maps/{mid}").json()
    assert set(live["uavs"]) == {"uav1", "uav2"} and live["points"] > 500 and live["merged"] is None
    ply = api.get(f"/api/maps/{mid}/map.ply")
    assert ply.status_code == 200 and ply.content.startswith(b"ply\n")
    assert api.post(f"/api/missions/{mid}/abort").status_code == 200
    end = time.time() + 60
    info = live
    while time.time() < end:
        info = api.get(f"/api/maps/{mid}").json()
        if info["merged"] is not None or info["error"]:
            break
        time.sleep(0.2)
    assert info["error"] is None and info["merged"] is not None, info
    assert info["merged"]["points"]["merged"] > 0
    merged = api.get(f"/api/maps/{mid}/map.ply")
    header = merged.content[:300].split(b"end_header")[0].decode()
    assert "element vertex" in header
    for _, ws in links:
        ws.close()
    kinds = [e["kind"] for e in api.get(f"/api/missions/{mid}/events").json()]
    assert "map_built" in kinds


def test_stored_map_files_download_and_inspection_reads_them_from_disk(api: Api, server) -> None:
    """Runs after ``test_scans_to_merged_map`` (same server): its mission's merged map is on disk."""
    (info,) = [m for m in api.get("/api/maps").json() if m["merged"] is not None]
    mid = info["mission_id"]
    assert set(info["files"]) >= {"merged.ply", "merged.pcd", "uav1.ply", "uav1.pcd", "uav2.pcd"}
    pcd = api.get(info["files"]["merged.pcd"])
    assert pcd.status_code == 200 and b"POINTS" in pcd.content[:400]
    assert f'filename="{mid}_merged.pcd"' in pcd.headers["content-disposition"]
    one = api.get(f"/api/maps/{mid}/files/uav2.ply")
    assert one.status_code == 200 and one.content.startswith(b"ply")
    missing = api.get(f"/api/maps/{mid}/files/uav9.pcd")
    assert missing.status_code == 404 and "it has: merged.pcd, merged.ply" in missing.json()["detail"]
    assert api.get(f"/api/maps/{mid}/files/scenario.json").status_code == 404
    assert api.get("/api/maps/nope/files/merged.pcd").status_code == 404
    # an id is a name, never a path: too long for the file system, or not a safe name (the
    # fuzzer's 500 came from a 300-character Unicode id tried as a directory first)
    for bad in ("x" * 300, "T\u0330o\u035e invoke"):
        r = api.get(f"/api/maps/{bad}")
        assert r.status_code == 404 and "no scans or stored map" in r.json()["detail"], (bad, r.text)
    (past,) = [m for m in api.get("/api/missions/history").json() if m["id"] == mid]
    assert past["has_map"] is True
    from web.scene.map_source import completed_with_maps, mission_map

    rt = server.app.state.runtime
    assert mid in completed_with_maps(rt)
    shown = mission_map(rt, mid)
    assert shown.source == "stored" and set(shown.per_uav) == {"uav1", "uav2"}
    assert len(shown.merged) == info["merged"]["points"]["merged"]
    assert set(shown.normals) >= {"merged", "uav:uav1"} and shown.normals["merged"].shape == shown.merged.shape
