"""A real server (uvicorn in a thread, OS-chosen port) shared by a test module, and HTTP helpers."""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from coopsar.scenario import shipped_scenario
from tests.web.server_proc import OPERATOR, UAV_TOKENS, VIEWER
from web.server import BackgroundServer
from web.settings import Settings


def make_settings(tmp: Path, **over: Any) -> Settings:
    scen_dir = tmp / "scenarios"
    scen_dir.mkdir(exist_ok=True)
    target = scen_dir / "sapience.json"
    if not target.exists():
        shutil.copy(shipped_scenario("sapience"), target)
    base: dict[str, Any] = {
        "scenario": target,
        "db": tmp / "gcs.db",
        "data_dir": tmp / "data",
        "operator_tokens": [OPERATOR],
        "viewer_tokens": [VIEWER],
        "uav_tokens": UAV_TOKENS,
        "mavlink_port": 0,
        "default_allocator": "greedy",
        "port": 0,
        "hello_timeout_s": 2.0,
    }
    base.update(over)
    return Settings(**base)


class Api:
    def __init__(self, srv: BackgroundServer) -> None:
        self.srv = srv
        self.client = httpx.Client(base_url=srv.url, timeout=10)

    def call(self, method: str, path: str, token: str | None = OPERATOR, **kw: Any) -> httpx.Response:
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        return self.client.request(method, path, headers=headers, **kw)

    def get(self, path: str, token: str | None = OPERATOR, **kw: Any) -> httpx.Response:
        return self.call("GET", path, token, **kw)

    def post(self, path: str, body: Any = None, token: str | None = OPERATOR) -> httpx.Response:
        return self.call("POST", path, token, json=body if body is not None else {})


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[BackgroundServer]:
    with BackgroundServer(make_settings(tmp_path_factory.mktemp("web"))) as srv:
        yield srv


@pytest.fixture(scope="module")
def api(server: BackgroundServer) -> Api:
    return Api(server)
