"""The replay routes on a real server: who may call them, and what they refuse, with the reason.

``POST /ui/scene/views/{view}/replay`` opens a past mission's replay in a connected scene tab and
``GET`` says what it shows. A real ``BackgroundServer`` with a real viser client connected through
the proxy (the security tests' minimal client); the replay itself is covered in
``tests/web/scene/test_replay.py`` and in Chromium by ``tests/web/browser/test_operations.py``.
"""

from __future__ import annotations

import time
from collections.abc import Iterator

import httpx
import pytest

from tests.security.scene_client import open_viser
from tests.web.conftest import make_settings
from tests.web.server_proc import OPERATOR
from web.server import BackgroundServer

pytestmark = pytest.mark.integration

VIEW_COOKIE = "coopsar_view"


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[BackgroundServer]:
    with BackgroundServer(make_settings(tmp_path_factory.mktemp("replay-api"))) as srv:
        yield srv


def test_replay_routes_refuse_with_the_reason(server: BackgroundServer) -> None:
    with httpx.Client(base_url=server.url, headers={"Authorization": f"Bearer {OPERATOR}"}, timeout=30) as c:
        assert httpx.get(f"{server.url}/ui/scene/views/x/replay").status_code == 401
        assert c.get("/ui/scene/views/nope/replay").status_code == 404
        view = c.post("/ui/scene/views").json()
        path = f"/ui/scene/views/{view['view_id']}/replay"
        r = c.get(path)
        assert r.status_code == 409 and "not connected" in r.json()["detail"]
        ws = open_viser(server.ws_url + view["websocket_path"], {"Cookie": f"{VIEW_COOKIE}={c.cookies[VIEW_COOKIE]}"})
        try:
            deadline = time.monotonic() + 30
            while (r := c.get(path)).status_code == 409 and time.monotonic() < deadline:
                time.sleep(0.2)
            assert r.status_code == 200, r.text
            assert r.json()["mission_id"] is None and r.json()["live_clouds_shown"] is True
            refused = c.post(path, json={"mission_id": "m9"})
            assert refused.status_code == 422 and "no ended mission 'm9'" in refused.json()["detail"]
            assert c.post(path, json={}).status_code == 422  # the body must name the mission
        finally:
            ws.close()
