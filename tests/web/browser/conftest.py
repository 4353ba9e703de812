"""Fixtures of the browser tests: the real server process, scripted UAVs, headless Chromium.

The server is ``coopsar serve`` in its own process on an OS-chosen port (read back from its
first line of output), with a private copy of the sapience scenario, a temporary SQLite
file and fixed tokens. Two scripted websocket UAVs fly its missions. One Chromium (Debian's,
never downloaded) serves every test; screenshots go to ``artifacts/screenshots/``.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest

from coopsar.scenario import Scenario, load_scenario, shipped_scenario
from tests.web.browser.fleet import Fleet

ROOT = Path(__file__).resolve().parents[3]
SHOTS = ROOT / "artifacts" / "screenshots"
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
OPERATOR = "operator-token-1234"
VIEWER = "viewer-token-1234"
UAV_TOKENS = {"uav1": "uav1-link-token", "uav2": "uav2-link-token"}


@dataclass
class LiveServer:
    """The running server: its URL, scenario file and an operator API client."""

    url: str
    scenario_path: Path
    scenario: Scenario
    process: subprocess.Popen[str]
    log: Path

    def api(self, token: str = OPERATOR) -> httpx.Client:
        return httpx.Client(base_url=self.url, headers={"Authorization": f"Bearer {token}"}, timeout=20.0)

    @property
    def ws_url(self) -> str:
        return self.url.replace("http://", "ws://")


def _wait_port(proc: subprocess.Popen[str], log: Path, timeout: float = 60.0) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = re.search(r"listening on (http://[\d.]+:\d+)", log.read_text())
        if m:
            return m.group(1)
        if proc.poll() is not None:
            raise RuntimeError(f"server exited with {proc.returncode}:\n{log.read_text()[-3000:]}")
        time.sleep(0.1)
    raise RuntimeError(f"server did not report its port in {timeout} s:\n{log.read_text()[-3000:]}")


@pytest.fixture(scope="session")
def live_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    work = tmp_path_factory.mktemp("server")
    scenario_path = work / "scenarios" / "sapience.json"
    scenario_path.parent.mkdir()
    shutil.copy(shipped_scenario("sapience"), scenario_path)
    env = {
        **os.environ,
        "COOPSAR_OPERATOR_TOKENS": json.dumps([OPERATOR]),
        "COOPSAR_VIEWER_TOKENS": json.dumps([VIEWER]),
        "COOPSAR_UAV_TOKENS": json.dumps(UAV_TOKENS),
        "COOPSAR_DEFAULT_ALLOCATOR": "greedy",
        "PYTHONUNBUFFERED": "1",
    }
    log = work / "server.log"
    cmd = [sys.executable, "-m", "coopsar", "serve", "--scenario", str(scenario_path), "--port", "0"]
    cmd += ["--db", str(work / "gcs.db"), "--data-dir", str(work / "data"), "--no-mavlink"]
    with log.open("w") as out:
        proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=out, stderr=subprocess.STDOUT, text=True)
    try:
        url = _wait_port(proc, log)
        yield LiveServer(url, scenario_path, load_scenario(scenario_path), proc, log)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()


@pytest.fixture(scope="session")
def fleet(live_server: LiveServer) -> Iterator[Fleet]:
    f = Fleet(live_server.ws_url, live_server.scenario, UAV_TOKENS, speed=3.0).start()
    with live_server.api() as api:
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            if all(u["connected"] for u in api.get("/api/uavs").json()):
                break
            time.sleep(0.2)
        else:
            raise RuntimeError(f"scripted UAVs did not connect: {f.failures}")
    yield f
    f.stop()


@pytest.fixture(scope="package")
def browser() -> Iterator[object]:
    """One Chromium for this package's tests.

    Package scope, not session: Playwright's sync API keeps its event loop marked as running
    in the main thread while it is open, and any later test of the same process that calls
    ``asyncio.run`` would fail (under ``pytest -n``, a worker goes on to other files).
    """
    if not Path(CHROMIUM).exists():
        pytest.skip(f"no Chromium at {CHROMIUM}")
    from playwright.sync_api import sync_playwright

    SHOTS.mkdir(parents=True, exist_ok=True)
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()


def shot(page: object, name: str) -> Path:
    """Save a screenshot of ``page`` as ``artifacts/screenshots/<name>.png``."""
    path = SHOTS / f"{name}.png"
    page.screenshot(path=str(path), timeout=90_000)  # type: ignore[attr-defined]
    return path


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Iterator[None]:
    """On a failed browser test, save a screenshot of every open page (``FAILED_<test>_<n>.png``)."""
    outcome = yield
    report = outcome.get_result()
    if report.when != "call" or not report.failed or "browser" not in item.keywords:
        return
    for arg in item.funcargs.values():
        if hasattr(arg, "screenshot") and hasattr(arg, "goto"):
            with contextlib.suppress(Exception):
                shot(arg, f"FAILED_{item.name}")
