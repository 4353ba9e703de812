"""Blocked edges on the real server: the drone link's report, the re-plan, the alert, the operator's clear."""

from __future__ import annotations

import itertools

import pytest

from coopsar import protocol as proto
from tests.web.conftest import Api
from tests.web.uav_ws import next_message as _next
from tests.web.uav_ws import uav_link as _link

pytestmark = pytest.mark.integration


def test_blocked_report_replans_alerts_and_the_operator_clears_it(server, api: Api) -> None:
    mid = api.post("/api/missions", {"mission": "mapping"}).json()["id"]
    ws = _link(server, "uav1")
    try:
        api.post(f"/api/missions/{mid}/start")
        a = _next(ws, proto.Assignment)
        edge = sorted((a.path[0].node, a.path[1].node))
        ws.send(
            proto.encode(
                proto.Blocked(
                    assignment_id=a.assignment_id,
                    from_node=a.path[0].node,
                    to_node=a.path[1].node,
                    position=a.path[0].position,
                    stalled_s=10.5,
                )
            )
        )
        b = _next(ws, proto.Assignment | proto.Idle)
        if isinstance(b, proto.Assignment):
            nodes = [x.node for x in b.path]
            hops = {tuple(sorted(p)) for p in itertools.pairwise(nodes)}
            assert tuple(edge) not in hops and b.assignment_id != a.assignment_id
        marks = api.get(f"/api/missions/{mid}/blocked").json()
        assert [(m["a"], m["b"], m["uav_id"]) for m in marks] == [(edge[0], edge[1], "uav1")]
        (alert,) = api.get(f"/api/missions/{mid}/events", params={"kind": "edge_blocked"}).json()
        assert alert["severity"] == "warning" and alert["data"]["stalled_s"] == 10.5

        assert api.call("DELETE", f"/api/missions/{mid}/blocked", params={"a": edge[0]}).status_code == 422
        missing = api.call("DELETE", f"/api/missions/{mid}/blocked", params={"a": "H1", "b": "H2"})
        assert missing.status_code == 404 and "not marked blocked" in missing.text
        viewer = api.call("DELETE", f"/api/missions/{mid}/blocked", token="viewer-token-0123")
        assert viewer.status_code == 403
        cleared = api.call("DELETE", f"/api/missions/{mid}/blocked", params={"a": edge[1], "b": edge[0]})
        assert cleared.status_code == 200 and [(m["a"], m["b"]) for m in cleared.json()] == [tuple(edge)]
        assert api.get(f"/api/missions/{mid}/blocked").json() == []
        kinds = [e["kind"] for e in api.get(f"/api/missions/{mid}/events").json()]
        assert "edge_cleared" in kinds and "task_released" in kinds
    finally:
        api.post(f"/api/missions/{mid}/abort")
        ws.close()
