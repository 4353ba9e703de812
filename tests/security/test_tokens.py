"""Token checks never crash: a non-ASCII token is just a wrong token (401), never a 500.

On ``b800256`` ``secrets.compare_digest`` raised on non-ASCII text, so each such request
was a 500 with a traceback in the log.
"""

from __future__ import annotations

import json
from collections.abc import Iterator

import httpx
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from websockets.sync.client import connect

from tests.web.conftest import make_settings
from tests.web.server_proc import OPERATOR
from web.auth import role_of
from web.server import BackgroundServer

pytestmark = pytest.mark.integration

NON_ASCII = ["é", "opérateur", "токен", "🔑" * 8, OPERATOR + "ß", "\x80\xff"]


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[BackgroundServer]:
    with BackgroundServer(make_settings(tmp_path_factory.mktemp("tokens"))) as srv:
        yield srv


@pytest.mark.parametrize("path", ["/api/whoami", "/api/uavs", "/ui/whoami"])
@pytest.mark.parametrize("token", NON_ASCII)
def test_non_ascii_bearer_token_is_a_401(server: BackgroundServer, path: str, token: str) -> None:
    r = httpx.get(server.url + path, headers={"Authorization": b"Bearer " + token.encode("utf-8")})
    assert r.status_code == 401, r.text


@pytest.mark.parametrize("token", NON_ASCII)
def test_non_ascii_token_on_the_scene_and_events(server: BackgroundServer, token: str) -> None:
    r = httpx.post(server.url + "/ui/scene/views", headers={"Authorization": b"Bearer " + token.encode("utf-8")})
    assert r.status_code == 401, r.text
    ws = connect(f"{server.ws_url}/ws/events", open_timeout=5)
    ws.send(json.dumps({"type": "auth", "token": token}))
    reply = json.loads(ws.recv(timeout=5))
    assert reply["type"] == "error" and reply["code"] == "unauthorised"


@settings(max_examples=200, deadline=None)
@given(text=st.text(max_size=40))
def test_any_text_compares_without_raising(server: BackgroundServer, text: str) -> None:
    from web.auth import token_matches

    assert token_matches(text, OPERATOR) == (text == OPERATOR)
    assert token_matches(OPERATOR, text) == (text == OPERATOR)
    expected = "operator" if text == OPERATOR else "viewer" if text in server.settings.viewer_tokens else None
    assert role_of(server.settings, text) == expected
