"""A viewer token sees the dashboard and the 3-D scene but no command or editing controls.

It runs after ``test_dashboard.py`` has closed the operator page, so only one software-
rendered scene is open at a time.
"""

from __future__ import annotations

from typing import Any

import pytest

from tests.web.browser.conftest import VIEWER, LiveServer, shot
from tests.web.browser.fleet import Fleet
from tests.web.browser.test_dashboard import js, scene_text, sign_in

pytestmark = [pytest.mark.browser, pytest.mark.integration]


def test_viewer_sees_no_command_buttons(browser: Any, live_server: LiveServer, fleet: Fleet) -> None:
    page = sign_in(browser, live_server, VIEWER)
    try:
        assert js(page, "() => document.querySelector('#role').textContent") == "viewer"
        visible_commands = js(
            page,
            """() => [...document.querySelectorAll(
                'button[data-command], button[data-action=start], button[data-action=pause], button[data-action=abort],'
                + ' #land-all, #create-form button')].filter((b) => b.offsetParent !== null).length""",
        )
        assert visible_commands == 0
        assert js(page, "() => document.querySelectorAll('button[data-command]').length") == 0
        page.frame_locator("#scene").get_by_text("Signed in as").wait_for(timeout=90_000)
        text = scene_text(page)
        assert "viewer" in text and "Graph editor" not in text and "Delete node" not in text
        with live_server.api(VIEWER) as api:
            ages = {u["id"]: u["telemetry_age_s"] for u in api.get("/api/uavs").json()}
        assert all(age is not None and age < 2.0 for age in ages.values()), ages
        shot(page, "viewer_no_commands")
        page.set_viewport_size({"width": 820, "height": 1180})  # a tablet held upright: one column
        page.wait_for_timeout(1000)
        widths = js(page, "() => [...document.querySelectorAll('.layout > section')].map((e) => e.offsetWidth)")
        assert all(w > 700 for w in widths), widths
        shot(page, "viewer_tablet_width")
    finally:
        page.close()


def test_dashboard_latency_without_the_software_rendered_scene(
    browser: Any, live_server: LiveServer, fleet: Fleet
) -> None:
    """Measure how late live telemetry frames are handled by the dashboard itself.

    Software WebGL (SwiftShader) renders the embedded scene on the page's main thread, so
    with the scene open the dashboard's handling is delayed by rendering; this page blocks
    the scene to measure the dashboard alone. The figures are printed, not asserted.
    """
    page = browser.new_page(viewport={"width": 1180, "height": 800})
    page.route("**/viser/**", lambda route: route.abort())
    try:
        page.goto(f"{live_server.url}/")
        page.fill("#token", VIEWER)
        page.click("#login-form button[type=submit]")
        page.wait_for_selector('.uav[data-uav="uav2"]', timeout=30_000)
        page.wait_for_timeout(5000)
        lags = sorted(js(page, "() => window.coopsar.lag.telemetry"))
        assert len(lags) >= 5, "telemetry frames arrive on the events websocket"
        print(f"dashboard telemetry lag without the scene: n={len(lags)} p50={lags[len(lags) // 2] * 1000:.0f} ms "
              f"p90={lags[int(len(lags) * 0.9)] * 1000:.0f} ms max={lags[-1] * 1000:.0f} ms")  # fmt: skip
    finally:
        page.close()
