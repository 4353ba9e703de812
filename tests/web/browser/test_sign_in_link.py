"""The link the demo prints signs in, in real headless Chromium, and no token is stored or logged.

On ``b800256`` the demo printed ``<url>/?token=<token>`` (``/`` redirected and dropped the
query, so it did not even sign in) and stored that URL in ``report.json``. The link is now
``<url>/app/#token=<token>``: the fragment never leaves the browser. Here the demo's own
ground station runs (``Demo._start_server``, its generated tokens) and Chromium opens the
exact line it printed (in the shared headless Chromium of ``conftest.py``).
"""

from __future__ import annotations

import json
import re
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from coopsar.demo.runner import Demo, DemoConfig

pytestmark = [pytest.mark.integration, pytest.mark.browser]

LINK = re.compile(r"demo: ground station at (\S+)")


def _wait(page: Any, check: Any, timeout: float, what: str) -> Any:
    """Poll ``check``; waiting through Playwright, so its events (websocket frames) keep flowing."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = check()
        if value:
            return value
        page.wait_for_timeout(250)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Demo, str]]:
    printed: list[str] = []
    run_dir: Path = tmp_path_factory.mktemp("demo-link") / "run"
    d = Demo(DemoConfig(scenario="sapience", missions=("mapping",), run_dir=run_dir), out=printed.append)
    try:
        d._start_server()
        d._announce()
        (line,) = [m.group(1) for p in printed if (m := LINK.search(p))]
        yield d, line
    finally:
        d.procs.stop_all()


def test_the_report_holds_no_token(demo: tuple[Demo, str]) -> None:
    d, link = demo
    assert link.startswith(f"{d.url}/app/#token=")
    stored = json.dumps(d.report.to_json(), default=str)
    assert d.operator_token not in stored and d.viewer_token not in stored
    assert d.report.url == f"{d.url}/app/"


def test_the_printed_link_signs_in(browser: Any, demo: tuple[Demo, str]) -> None:
    d, link = demo
    page = browser.new_page(viewport={"width": 1180, "height": 800})
    frames: list[str] = []
    urls: list[str] = []

    def watch(ws: Any) -> None:
        urls.append(ws.url)
        ws.on("framereceived", lambda payload: frames.append(payload if isinstance(payload, str) else ""))

    page.on("websocket", watch)
    try:
        page.goto(link)
        _wait(
            page,
            lambda: page.evaluate("() => document.querySelector('#role').textContent") == "operator",
            60,
            "sign-in",
        )
        assert page.evaluate("() => location.hash") == "", "the token must be wiped from the address bar"
        assert d.operator_token not in page.evaluate("() => history.length + location.href")
        hello = '{"type": "hello", "role": "operator"}'
        _wait(page, lambda: hello in frames, 60, "the events websocket's hello")
        assert urls and not any(d.operator_token in u for u in urls)
        page.frame_locator("#scene").get_by_text("Signed in as").wait_for(timeout=120_000)
        assert "operator" in page.frame_locator("#scene").locator("body").inner_text(timeout=30_000)
    finally:
        page.close()
    log = d.server.log_path.read_text(errors="replace") if d.server is not None else ""
    assert "/ws/events" in log and "/viser/" in log
    assert d.operator_token not in log and d.viewer_token not in log
