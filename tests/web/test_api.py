"""Operator REST API on a real server: auth and roles, scenario edits, missions, UAVs, OpenAPI."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.web.conftest import Api
from tests.web.server_proc import VIEWER
from tests.web.uav_ws import uav_link

pytestmark = pytest.mark.integration


def _routes(api: Api) -> list[tuple[str, str]]:
    spec = api.get("/openapi.json").json()
    return [(m.upper(), p) for p, ops in spec["paths"].items() for m in ops if p.startswith("/api/")]


def _fill(path: str) -> str:
    return path.replace("{mission_id}", "m0001").replace("{uav_id}", "uav1").replace("{node_id}", "T1") \
        .replace("{a}", "T1").replace("{b}", "T2").replace("{action}", "start")  # fmt: skip


def test_everything_refuses_unauthenticated(api: Api) -> None:
    routes = _routes(api)
    assert len(routes) >= 25
    for method, path in routes:
        r = api.call(method, _fill(path), token=None)
        assert r.status_code == 401, (method, path, r.status_code)
        r = api.call(method, _fill(path), token="not-a-token")
        assert r.status_code == 401, (method, path)


def test_viewer_reads_but_cannot_command(api: Api) -> None:
    assert api.get("/api/whoami", token=VIEWER).json() == {"role": "viewer"}
    assert api.get("/api/uavs", token=VIEWER).status_code == 200
    for method, path in _routes(api):
        if method in ("POST", "PATCH", "DELETE"):
            r = api.call(method, _fill(path), token=VIEWER, json={})
            assert r.status_code == 403, (method, path, r.status_code)
            assert "operator" in r.json()["detail"]


def test_openapi_is_complete(api: Api) -> None:
    spec = api.get("/openapi.json").json()
    for path, ops in spec["paths"].items():
        if not path.startswith("/api/"):
            continue  # the UI's own routes (web.ui) are documented by its engineer
        for method, op in ops.items():
            assert op.get("summary") and op.get("tags"), (method, path)
            assert op.get("description"), (method, path, "routes need a docstring")
            ok = [c for c in op["responses"] if c.startswith("2")]
            assert ok, (method, path)
            assert "401" in op["responses"], (method, path)
    assert "HTTPBearer" in spec["components"]["securitySchemes"]


def test_graph_and_edge_through_wall_refused(api: Api) -> None:
    g = api.get("/api/scenario/graph").json()
    assert {n["id"] for n in g["nodes"]} >= {"H1", "T1", "D3"}
    assert g["edges"] and not g["explicit_edges"]
    r = api.post("/api/scenario/edges", {"a": "T1", "b": "T12"})
    assert r.status_code == 422
    body = r.json()
    assert "wall or obstacle" in body["detail"] and body["problems"][0]["path"].startswith("$.graph.edges")


def test_node_edits_validated_like_loading(api: Api) -> None:
    r = api.post("/api/scenario/nodes", {"position": [4.6, -0.5, 0.5], "kind": "waypoint"})  # inside the debris
    assert r.status_code == 422 and "obstacle" in r.json()["detail"]
    r = api.post("/api/scenario/nodes", {"position": [50, 0, 1]})
    assert r.status_code == 422 and "outside the arena" in r.json()["detail"]
    r = api.post("/api/scenario/nodes", {"position": [1.2, 1.1, 1.0], "kind": "waypoint", "id": "W9"})
    assert r.status_code == 201, r.text
    assert r.json()["node_id"] == "W9"
    moved = api.call("PATCH", "/api/scenario/nodes/W9", json={"position": [1.3, 1.1, 1.0]})
    assert moved.status_code == 200
    assert any(n["id"] == "W9" and n["position"] == [1.3, 1.1, 1.0] for n in moved.json()["graph"]["nodes"])
    gone = api.call("DELETE", "/api/scenario/nodes/W9")
    assert gone.status_code == 200 and all(n["id"] != "W9" for n in gone.json()["graph"]["nodes"])
    r = api.call("DELETE", "/api/scenario/nodes/T1")
    assert r.status_code == 422 and "T1" in r.json()["detail"]
    r = api.post("/api/scenario/edits", {"op": "teleport"})
    assert r.status_code == 422


def test_save_as_new_file(api: Api, server) -> None:
    r = api.post("/api/scenario/save", {"name": "edited_copy"})
    assert r.status_code == 200
    path = Path(r.json()["path"])
    assert path.name == "edited_copy.json" and json.loads(path.read_text())["name"] == "sapience"
    assert api.post("/api/scenario/save", {"name": "../escape"}).status_code == 422
    names = [f["name"] for f in api.get("/api/scenarios").json()]
    assert "edited_copy.json" in names


def test_mission_lifecycle_over_rest(api: Api) -> None:
    assert "greedy" in api.get("/api/allocators").json()["names"]
    assert api.post("/api/missions", {"mission": "nope"}).status_code == 404
    assert api.post("/api/missions", {"mission": "mapping", "allocator": "magic"}).status_code == 422
    m = api.post("/api/missions", {"mission": "mapping", "allocator": "greedy"})
    assert m.status_code == 201
    mid = m.json()["id"]
    assert m.json()["state"] == "draft" and m.json()["total"] == 13
    assert api.post(f"/api/missions/{mid}/pause").status_code == 409
    refused = api.post(f"/api/missions/{mid}/start")  # no UAV connected: the pre-start check refuses
    assert refused.status_code == 409 and "needs 1 connected UAV" in refused.json()["detail"]
    link = uav_link(api.srv, "uav1")
    assert api.post(f"/api/missions/{mid}/start").json()["state"] == "running"
    other = api.post("/api/missions", {"mission": "delivery"}).json()["id"]
    r = api.post(f"/api/missions/{other}/start")
    assert r.status_code == 409 and "only one mission" in r.json()["detail"]
    # A running mission refuses edits of nodes in use, and allows others.
    r = api.call("PATCH", "/api/scenario/nodes/H1", json={"position": [0.0, 0.1, 1.0]})
    assert r.status_code == 422 and "running" in r.json()["detail"]
    assert api.post(f"/api/missions/{mid}/pause").json()["state"] == "paused"
    assert api.post(f"/api/missions/{mid}/resume").json()["state"] == "running"
    assert api.post(f"/api/missions/{mid}/abort").json()["state"] == "aborted"
    assert api.post(f"/api/missions/{mid}/resume").status_code == 409
    rep = api.get(f"/api/missions/{mid}/report").json()
    assert rep["event_counts"]["mission_state"] == 4
    evs = api.get(f"/api/missions/{mid}/events", params={"kind": "mission_state"}).json()
    assert [(e["data"]["from"], e["data"]["to"]) for e in evs] == [
        ("draft", "running"), ("running", "paused"), ("paused", "running"), ("running", "aborted")]  # fmt: skip
    view = api.get(f"/api/missions/{mid}/views/uav1").json()
    assert set(view["status"]) == set(rep["tasks"][i]["id"] for i in range(13))
    assert api.get("/api/missions/zzz").status_code == 404
    link.close()


def test_event_queries_refuse_sequence_numbers_the_store_cannot_hold(api: Api) -> None:
    for path in ("/api/events", "/api/missions/none/events"):
        r = api.get(path, params={"since": str(2**70)})
        assert r.status_code == 422 and "since" in r.text
        assert api.get(path, params={"since": "-1"}).status_code == 422
    assert api.get("/api/events", params={"since": str(2**63 - 1)}).json() == []
    assert api.get("/api/events", params={"since": "0", "limit": "3"}).status_code == 200


def test_land_all_needs_confirmation(api: Api) -> None:
    r = api.post("/api/uavs/land-all", {"confirm": "yes"})
    assert r.status_code == 422 and "LAND ALL" in r.json()["detail"]
    assert api.post("/api/uavs/land-all", {}).status_code == 422
    r = api.post("/api/uavs/land-all", {"confirm": "LAND ALL", "via": "link"})
    assert r.status_code == 200 and "issued_at" in r.json()


def test_uav_list_and_command_without_link(api: Api) -> None:
    uavs = api.get("/api/uavs").json()
    assert [u["id"] for u in uavs] == ["uav1", "uav2"]
    r = api.post("/api/uavs/uav1/command", {"command": "hold"})
    assert r.status_code == 409 and "not reachable" in r.json()["detail"]
    assert api.post("/api/uavs/uav9/command", {"command": "hold"}).status_code == 404
    assert api.post("/api/uavs/uav1/command", {"command": "dance"}).status_code == 422


def test_mavlink_status(api: Api) -> None:
    st = api.get("/api/mavlink").json()
    assert st["port"] and st["vehicles"] == [] and st["signing"] is True  # signed by default
