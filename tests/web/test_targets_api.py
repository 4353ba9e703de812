"""Search results over the real server: REST list, websocket events, operator review, persistence.

The server runs for real (uvicorn, SQLite file, websockets); the detection runs on its own
loop through the service's entry point with a synthetic cloud of the sapience building and
its eight targets, as a UAV's streamed cloud would arrive.
"""

from __future__ import annotations

import asyncio
import json
import math

import pytest
from websockets.sync.client import connect

from coopsar.scenario import load_scenario, shipped_scenario
from tests.gcs.search.synthetic import scene_cloud
from tests.web.conftest import Api
from tests.web.server_proc import VIEWER

pytestmark = pytest.mark.integration


def _search(server, mission_id: str, source: str) -> None:
    s = load_scenario(shipped_scenario("sapience"))
    pts, views = scene_cloud(s, list(s.targets), 0.01, 4)
    rt = server.app.state.runtime
    fut = asyncio.run_coroutine_threadsafe(rt.search.search_cloud(mission_id, source, pts, views, 12.5), rt.loop)
    fut.result(timeout=120)


def test_targets_are_listed_announced_reviewed_and_kept(server, api: Api) -> None:
    ws = connect(f"{server.ws_url}/ws/events", open_timeout=5)
    ws.send(json.dumps({"type": "auth", "token": VIEWER}))
    assert json.loads(ws.recv(timeout=5))["type"] == "hello"
    mid = api.post("/api/missions", {"mission": "mapping"}).json()["id"]
    assert api.get(f"/api/missions/{mid}/targets").json() == []
    _search(server, mid, "uav1")
    found = []
    while len(found) < 8:
        msg = json.loads(ws.recv(timeout=30))
        if msg["type"] == "event" and msg["event"]["kind"] == "target_found":
            found.append(msg["event"])
    assert {e["uav_id"] for e in found} == {"uav1"}
    listed = api.get(f"/api/missions/{mid}/targets", token=VIEWER).json()
    truth = load_scenario(shipped_scenario("sapience")).targets
    assert sorted(t["kind"] for t in listed) == sorted(t.kind for t in truth)
    for t in truth:
        near = min(listed, key=lambda r: math.dist(r["position"], t.position))
        assert math.dist(near["position"], t.position) < 0.08 and near["kind"] == t.kind
        assert near["seen_by"] == ["uav1"] and near["first_seen"] == 12.5 and near["status"] == "detected"

    # a second UAV seeing the same makes them surer: updates, not new targets
    _search(server, mid, "uav2")
    updated = []
    while len(updated) < 8:
        msg = json.loads(ws.recv(timeout=30))
        if msg["type"] == "event":
            assert msg["event"]["kind"] != "target_found"
            if msg["event"]["kind"] == "target_updated":
                updated.append(msg["event"]["data"]["target"])
    assert all(u["seen_by"] == ["uav1", "uav2"] for u in updated)

    m1 = next(t for t in api.get(f"/api/missions/{mid}/targets").json() if t["kind"] == "mannequin")
    review = f"/api/missions/{mid}/targets/{m1['id']}/review"
    assert api.post(review, {"status": "confirmed"}, token=VIEWER).status_code == 403
    r = api.post(f"/api/missions/{mid}/targets/{m1['id']}/review", {"status": "confirmed", "note": "seen on camera"})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["status"] == "confirmed" and body["note"] == "seen on camera"
    assert body["delivery"] is not None and body["delivery"]["landing_height"] == pytest.approx(m1["position"][2] + 0.2)
    other = next(t for t in api.get(f"/api/missions/{mid}/targets").json() if t["id"] != m1["id"])
    rejected = api.post(f"/api/missions/{mid}/targets/{other['id']}/review", {"status": "rejected"})
    assert rejected.json()["status"] == "rejected"
    assert api.post(f"/api/missions/{mid}/targets/nope/review", {"status": "rejected"}).status_code == 404
    assert api.post(f"/api/missions/{mid}/targets/{m1['id']}/review", {"status": "maybe"}).status_code == 422
    assert api.get("/api/missions/nope/targets").status_code == 404

    # the list is folded from the stored events: a fresh read of the SQLite file agrees
    from gcs.store import SqliteStore

    store = SqliteStore(server.settings.db)
    kinds = [e.kind for e in store.events(mid, limit=10_000, kinds=("target_found", "target_reviewed"))]
    store.close()
    assert kinds.count("target_found") == 8 and kinds.count("target_reviewed") == 2
    ws.close()
