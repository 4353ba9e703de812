"""A detected target appears in the dashboard's list and as a marker in the 3-D scene (real
Chromium, real server with its scene), and an operator confirms it from the list."""

from __future__ import annotations

import asyncio
import io
import time
from collections.abc import Iterator
from typing import Any

import httpx
import numpy as np
import pytest
from PIL import Image

from coopsar.scenario import load_scenario, shipped_scenario
from tests.gcs.search.synthetic import scene_cloud
from tests.web.browser.conftest import shot
from tests.web.browser.test_dashboard import click, js
from tests.web.conftest import make_settings
from tests.web.server_proc import OPERATOR
from web.server import BackgroundServer

pytestmark = [pytest.mark.browser, pytest.mark.integration]


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[BackgroundServer]:
    with BackgroundServer(make_settings(tmp_path_factory.mktemp("targets-ui"))) as srv:
        yield srv


def _wait(cond: Any, timeout: float, what: str) -> Any:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = cond()
        if v:
            return v
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}")


def _magenta(page: Any) -> int:
    """Pixels of the scene in the markers' colour (shaded: strong red and blue, little green)."""
    png = page.locator("#scene").screenshot(timeout=60_000)
    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return int(np.sum((r > 120) & (b > 100) & (g < 0.45 * r) & (g < 0.45 * b)))


def test_detected_targets_show_in_the_list_and_the_scene(browser: Any, server: BackgroundServer) -> None:
    api = httpx.Client(base_url=server.url, headers={"Authorization": f"Bearer {OPERATOR}"}, timeout=20)
    mid = api.post("/api/missions", json={"mission": "mapping"}).json()["id"]
    page = browser.new_page(viewport={"width": 1280, "height": 900})
    try:
        page.goto(f"{server.url}/")
        page.fill("#token", OPERATOR)
        page.click("#login-form button[type=submit]")
        page.wait_for_selector("#targets-card", timeout=30_000)
        ui = server.app.state.ui
        _wait(lambda: ui.started, 60, "the scene to start")
        page.frame_locator("#scene").get_by_text("Signed in as").wait_for(timeout=90_000)
        page.wait_for_timeout(3000)
        before = _magenta(page)

        s = load_scenario(shipped_scenario("sapience"))
        pts, views = scene_cloud(s, list(s.targets), 0.01, 6)
        rt = server.app.state.runtime
        done = asyncio.run_coroutine_threadsafe(rt.search.search_cloud(mid, "uav1", pts, views, 7.0), rt.loop)
        assert len([e for e, _ in done.result(timeout=120) if e == "target_found"]) == 8

        rows_js = "() => document.querySelectorAll('#targets tr[data-target]').length === 8"
        page.wait_for_function(rows_js, timeout=30_000)
        rows = js(page, "() => [...document.querySelectorAll('#targets tr[data-target]')].map((r) => r.innerText)")
        assert sum("mannequin" in r for r in rows) == 3 and sum("box" in r for r in rows) == 5
        assert all("uav1" in r and "7.0 s" in r for r in rows), rows

        assert len(rt.search.markers.shown) == 8  # the scene holds a marker per target ...
        _wait(lambda: _magenta(page) > before + 200, 90, "the markers to be drawn")  # ... and the browser draws them

        first = js(page, "() => document.querySelector('#targets tr[data-target]').dataset.target")
        click(page, f'#targets tr[data-target="{first}"] button')  # Confirm comes first
        page.wait_for_function(
            f"() => document.querySelector('#targets tr[data-target=\"{first}\"]').classList.contains('confirmed')",
            timeout=30_000,
        )
        row = f"document.querySelector('#targets tr[data-target=\"{first}\"]')"
        assert "deliver via" in js(page, f"() => {row}.innerText")
        shot(page, "targets_list_and_markers")
    finally:
        page.close()
        api.close()
