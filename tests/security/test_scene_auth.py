"""Attacks on the 3-D scene: nothing reaches viser without the proxy's token check.

Each test is an attack that worked on ``b800256``: a process with no token connecting
straight to viser's loopback port (and speaking first, to steal the role the proxy was
handing over), and a logged view id reused to get the operator role again.
"""

from __future__ import annotations

from collections.abc import Iterator

import httpx
import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import ClientConnection

from tests.security.scene_client import drain, open_viser
from tests.web.conftest import make_settings
from tests.web.server_proc import OPERATOR, VIEWER
from web.scene.server import SceneServer
from web.server import BackgroundServer

pytestmark = pytest.mark.integration

VIEW_COOKIE = "coopsar_view"  # web.scene.proxy.VIEW_COOKIE (literal, so the attacks also run on old code)
REFUSED_CODE = 4401  # web.scene.server.REFUSED_CODE


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[BackgroundServer]:
    with BackgroundServer(make_settings(tmp_path_factory.mktemp("scene-auth"))) as srv:
        yield srv


def _grant(srv: BackgroundServer, token: str = OPERATOR) -> tuple[dict[str, str], str]:
    """A view for ``token``: the JSON answer and the secret cookie it set."""
    with httpx.Client(base_url=srv.url, headers={"Authorization": f"Bearer {token}"}) as c:
        r = c.post("/ui/scene/views")
        assert r.status_code == 200, r.text
        return r.json(), c.cookies.get(VIEW_COOKIE, "")


def _scene(srv: BackgroundServer) -> SceneServer:
    return srv.app.state.ui.scene()


def _proxied(srv: BackgroundServer, view: dict[str, str], secret: str) -> ClientConnection:
    return open_viser(srv.ws_url + view["websocket_path"], {"Cookie": f"{VIEW_COOKIE}={secret}"})


def _roles(scene: SceneServer) -> dict[str | None, str]:
    return {info.view_id: info.role for info in scene.clients.values()}


def test_direct_connection_to_viser_gets_nothing(server: BackgroundServer) -> None:
    """No token, straight to viser's port: closed before a single scene message."""
    _grant(server)  # starts the scene
    scene = _scene(server)
    before = getattr(scene, "refused_connections", 0)
    ws = open_viser(f"ws://127.0.0.1:{scene.port}")
    received, code = drain(ws)
    assert (received, code) == (0, REFUSED_CODE)
    assert scene.refused_connections == before + 1
    assert None not in _roles(scene)


def test_intruder_speaking_first_during_the_handover_gets_no_role(server: BackgroundServer) -> None:
    """The operator's view is granted; an intruder connects directly and speaks first."""
    view, secret = _grant(server)
    scene = _scene(server)
    intruder = open_viser(f"ws://127.0.0.1:{scene.port}")
    operator = _proxied(server, view, secret)
    assert drain(intruder) == (0, REFUSED_CODE)
    received, code = drain(operator, quiet_s=1.5)
    assert received > 0 and code is None
    assert _roles(scene).get(view["view_id"]) == "operator"
    assert all(role != "operator" or vid == view["view_id"] for vid, role in _roles(scene).items())
    operator.close()


def test_a_view_serves_one_connection_only(server: BackgroundServer) -> None:
    """A spent view (e.g. one read from a log or a cookie jar) opens nothing again."""
    view, secret = _grant(server)
    first = _proxied(server, view, secret)
    assert drain(first, quiet_s=1.0)[1] is None
    for _ in range(3):
        with pytest.raises(InvalidStatus):
            _proxied(server, view, secret)
    first.close()


def test_a_view_needs_its_secret_not_just_its_id(server: BackgroundServer) -> None:
    view, _secret = _grant(server)
    other_view, other_secret = _grant(server, VIEWER)
    with pytest.raises(InvalidStatus):  # no cookie
        open_viser(server.ws_url + view["websocket_path"])
    with pytest.raises(InvalidStatus):  # another view's secret
        _proxied(server, view, other_secret)
    page = httpx.get(server.url + view["page"])
    assert page.status_code == 401
    assert "token" not in view["page"] and "token" not in view["websocket_path"]
    assert other_secret not in str(other_view)  # the secret is only ever a cookie


def test_a_view_expires_unused(server: BackgroundServer, monkeypatch: pytest.MonkeyPatch) -> None:
    view, secret = _grant(server)
    registry = server.app.state.ui.views
    monkeypatch.setattr(registry, "_connect_ttl", 0.0)
    with pytest.raises(InvalidStatus):
        _proxied(server, view, secret)


def test_the_viewer_role_is_kept_through_the_proxy(server: BackgroundServer) -> None:
    view, secret = _grant(server, VIEWER)
    ws = _proxied(server, view, secret)
    drain(ws, quiet_s=1.5)
    assert _roles(_scene(server)).get(view["view_id"]) == "viewer"
    ws.close()


def test_the_page_needs_the_cookie(server: BackgroundServer) -> None:
    view, secret = _grant(server)
    ok = httpx.get(server.url + view["page"], cookies={VIEW_COOKIE: secret})
    assert ok.status_code == 200 and b"<html" in ok.content[:2000].lower()
    assert httpx.get(server.url + view["page"], cookies={VIEW_COOKIE: "x" + secret}).status_code == 401
