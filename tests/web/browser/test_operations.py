"""Operating a mission from the dashboard, in headless Chromium against the real server.

One ``coopsar serve`` process of this module (progress watchdog at 2 s, so a stall is quick to
fake) and one operator page, in order:

* a start without UAVs is refused and the pre-start check says why;
* a real drone link that holds its assignment and never reports progress raises the
  ``no_progress`` alert: the banner shows it, uav1's card turns amber, Acknowledge clears it
  (on the server: the ack is stored);
* Hold on a card offers Resume, and Resume reaches the drone;
* a task is reassigned to the other UAV from the form (the drone gets the assignment), and a
  refused reassignment shows the server's reason;
* Return all asks for confirmation and sends both drones home; the land-all gate ignores a
  short press and lands everyone on a full one;
* the scripted fleet flies a mapping mission, the server restarts on the same database, and
  the mission is listed with its report; its map opens with the live clouds hidden, one UAV's
  cloud is switched off, a distance is measured between two picked points, and the merged PCD
  is downloaded;
* that past mission's flight is replayed: the slider is clicked at its middle, and the scene the
  server holds for the tab has fewer cloud points than at the end (exactly those of the scans
  recorded up to that time) and each UAV marker at its recorded pose of that time, both read
  from the mission's MCAP recording; closing the replay brings the live clouds back.

Screenshots go to ``docs/screenshots/`` (linked from the README) with
``COOPSAR_UPDATE_SCREENSHOTS=1``, else to ``artifacts/screenshots/``.
"""

from __future__ import annotations

import base64
import io
import json
import os
import re
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from websockets.sync.client import ClientConnection, connect

from coopsar import protocol as proto
from coopsar.scenario import Scenario, load_scenario, shipped_scenario
from tests.web.browser.conftest import OPERATOR, UAV_TOKENS, VIEWER, LiveServer, _wait_port
from tests.web.browser.fleet import Fleet
from tests.web.browser.projection import Canvas, project
from tests.web.browser.test_dashboard import VIEWPORT, click, js, select
from tests.web.browser.test_dashboard import wait_until as _wait_until

# Not slow any more: on a loaded box (3 busy-loop processes beside the run on 2 cores) these
# failed in a cascade: the stall was looked for in the banner, which shows the newest of the
# worst open alerts (so any later warning takes it); a fixed 2.2 s press of the 1.5 s gate
# never landed (the page's timer runs late beside software WebGL); and the history test
# inherited the unfinished mission and drone links of the failed test before it. Each is waited for by what it
# is now (the stall by its seq, the press until the gate fires, a clean slate per fixture).
pytestmark = [pytest.mark.browser, pytest.mark.integration]

ROOT = Path(__file__).resolve().parents[3]
#: The README's screenshots are rewritten only on request (``COOPSAR_UPDATE_SCREENSHOTS=1``),
#: so a test run leaves the tree clean; otherwise they go with the others to ``artifacts/``.
DOC_SHOTS = ROOT / ("docs" if os.environ.get("COOPSAR_UPDATE_SCREENSHOTS") == "1" else "artifacts") / "screenshots"


def wait_until(check: Any, timeout: float = 60.0, what: str = "condition") -> Any:
    """Poll ``check`` (a loaded 2-core box with software WebGL needs the minute)."""
    return _wait_until(check, timeout=timeout, what=what)


def doc_shot(page: Any, name: str) -> Path:
    """Save a screenshot for the README: ``docs/screenshots/<name>.png`` (see :data:`DOC_SHOTS`)."""
    DOC_SHOTS.mkdir(parents=True, exist_ok=True)
    path = DOC_SHOTS / f"{name}.png"
    page.screenshot(path=str(path), timeout=90_000)
    return path


class Server:
    """``coopsar serve`` on a private database; :meth:`restart` keeps the database and data."""

    def __init__(self, work: Path) -> None:
        self.work = work
        self.scenario_path = work / "scenarios" / "sapience.json"
        self.scenario_path.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(shipped_scenario("sapience"), self.scenario_path)
        self.scenario: Scenario = load_scenario(self.scenario_path)
        self.proc: subprocess.Popen[str] | None = None
        self.live: LiveServer | None = None
        self.starts = 0

    def start(self) -> LiveServer:
        env = {
            **os.environ,
            "COOPSAR_OPERATOR_TOKENS": json.dumps([OPERATOR]),
            "COOPSAR_VIEWER_TOKENS": json.dumps([VIEWER]),
            "COOPSAR_UAV_TOKENS": json.dumps(UAV_TOKENS),
            "COOPSAR_DEFAULT_ALLOCATOR": "greedy",
            "COOPSAR_PROGRESS_TIMEOUT_S": "2.0",
            "PYTHONUNBUFFERED": "1",
        }
        self.starts += 1
        log = self.work / f"server{self.starts}.log"
        cmd = [sys.executable, "-m", "coopsar", "serve", "--scenario", str(self.scenario_path), "--port", "0"]
        cmd += ["--db", str(self.work / "gcs.db"), "--data-dir", str(self.work / "data"), "--no-mavlink"]
        with log.open("w") as out:
            self.proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=out, stderr=subprocess.STDOUT, text=True)
        url = _wait_port(self.proc, log)
        self.live = LiveServer(url, self.scenario_path, self.scenario, self.proc, log)
        return self.live

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()

    def restart(self) -> LiveServer:
        self.stop()
        return self.start()


class Drone:
    """A real drone link that says hello, reports its pose at 5 Hz and does nothing else unless
    told: it holds whatever assignment it gets without progress (a stalled UAV)."""

    def __init__(self, live: LiveServer, uav_id: str) -> None:
        self.uav_id = uav_id
        home = live.scenario.uav(uav_id).home
        self.position = tuple(float(v) for v in home.position)
        self.ws: ClientConnection = connect(f"{live.ws_url}/ws/uav", open_timeout=10)
        self.ws.send(
            json.dumps(
                {"type": "hello", "uav_id": uav_id, "token": UAV_TOKENS[uav_id], "version": proto.PROTOCOL_VERSION}
            )
        )
        self.received: list[Any] = []
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=f, daemon=True) for f in (self._read, self._report)]
        for t in self._threads:
            t.start()

    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                self.received.append(proto.parse_server_message(self.ws.recv(timeout=0.5)))
            except TimeoutError:
                continue
            except Exception:
                return

    def _report(self) -> None:
        t = 0.0
        while not self._stop.is_set():
            t += 0.2
            try:
                self.ws.send(proto.encode(proto.Telemetry(t=t, position=self.position, landed=True, battery=0.9)))
            except Exception:
                return
            time.sleep(0.2)

    def ask(self) -> None:
        self.ws.send(proto.encode(proto.TaskRequest(request_id=1)))

    def got(self, kind: type, where: Any = None) -> Any:
        return next((m for m in reversed(self.received) if isinstance(m, kind) and (where is None or where(m))), None)

    def close(self) -> None:
        self._stop.set()
        self.ws.close()


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = Server(tmp_path_factory.mktemp("ops"))
    s.start()
    try:
        yield s
    finally:
        s.stop()


@pytest.fixture(scope="module")
def drones() -> Iterator[dict[str, Drone]]:
    held: dict[str, Drone] = {}
    yield held
    for d in held.values():
        d.close()


def open_page(browser: Any, live: LiveServer) -> Any:
    page = browser.new_page(viewport=VIEWPORT, accept_downloads=True)
    page.goto(f"{live.url}/app/#token={OPERATOR}")
    page.wait_for_selector('.uav[data-uav="uav2"]', timeout=60_000)
    return page


@pytest.fixture(scope="module")
def page(browser: Any, server: Server) -> Iterator[Any]:
    assert server.live is not None
    p = open_page(browser, server.live)
    yield p
    p.close()


def api(server: Server) -> Any:
    assert server.live is not None
    return server.live.api()


def text(page: Any, selector: str) -> str:
    return js(page, f"() => document.querySelector({json.dumps(selector)})?.textContent ?? ''")


def current_mission(page: Any) -> str:
    return js(page, "() => [...window.coopsar.missions.values()].filter((m) => !m.archived).at(-1)?.id ?? ''")


def test_start_without_uavs_is_refused_and_the_check_says_why(page: Any, server: Server) -> None:
    select(page, "#c-mission", "mapping")
    select(page, "#c-allocator", "greedy")
    click(page, "#create-btn")
    mid = wait_until(lambda: current_mission(page), what="the created mission")
    wait_until(lambda: js(page, "() => !document.querySelector('#preflight').hidden"), what="the pre-start check")
    wait_until(lambda: "not connected" in text(page, "#pf-uavs"), what="both UAVs listed as not connected")
    assert text(page, "#pf-verdict") == "cannot start"
    click(page, f'button[data-action=start][data-mission="{mid}"]')
    error = wait_until(lambda: text(page, "#mission-error"), what="the refusal")
    assert "start refused" in error and "needs 1 connected UAV" in error and "not connected: uav1, uav2" in error
    with api(server) as c:
        assert c.get(f"/api/missions/{mid}").json()["state"] == "draft"
    doc_shot(page, "prestart_refused")
    # The altitude plot's axis steps: a 55 m estimate gets 10 m steps, not 110 labels of 0.5 m.
    steps = js(
        page, "async () => { const p = await import('./plot.js'); return [p.niceStep(55, 6), p.niceStep(2.4, 6)]; }"
    )
    assert steps == [10, 0.5]
    assert "altitude" in text(page, "#uavs") and "position (m)" in text(page, "#uavs")


def test_a_stalled_uav_raises_an_alert_shown_and_acknowledged(
    page: Any, server: Server, drones: dict[str, Drone]
) -> None:
    assert server.live is not None
    drones["uav1"] = d1 = Drone(server.live, "uav1")
    mid = current_mission(page)
    wait_until(lambda: "ready to start" in text(page, "#pf-verdict"), what="the check to pass with uav1 connected")
    row = text(page, '#pf-uavs tr[data-uav="uav1"]')
    assert "connected" in row and f"{d1.position[0]:.2f}" in row and "plausible" in row
    doc_shot(page, "prestart_ready")
    click(page, f'button[data-action=start][data-mission="{mid}"]')
    wait_until(lambda: d1.got(proto.Assignment), what="uav1's assignment")
    # uav1 holds its assignment and reports no progress: the 2 s watchdog raises no_progress.
    # The banner shows the worst open alert, the newest among equals: on a loaded box another
    # warning (a link silent for a second, say) can come after the stall and take the banner,
    # so the stall is found by its own seq, in the list, and acknowledged there.
    with api(server) as c:
        stall = wait_until(
            lambda: next((a for a in c.get("/api/alerts").json() if a["kind"] == "no_progress" and a["open"]), None),
            what="the no_progress alert on the server",
        )
    seq = stall["seq"]
    assert stall["uav_id"] == "uav1"
    wait_until(lambda: not js(page, "() => document.querySelector('#alert-banner').hidden"), what="the alert banner")
    assert js(page, "() => document.querySelector('#alert-banner').className") in ("banner warning", "banner critical")
    if js(page, "() => document.querySelector('#alert-banner').dataset.seq") == str(seq):
        assert "uav1 is stalled: no node reached" in text(page, "#alert-text")
    wait_until(lambda: "stalled" in text(page, '.uav[data-uav="uav1"] [data-field=reasons]'), what="uav1's card")
    assert js(page, "() => document.querySelector('.uav[data-uav=uav1]').dataset.level") in ("warning", "critical")
    assert "is stalled" in text(page, "#events")
    doc_shot(page, "alert_stalled_uav")
    click(page, "#alert-show")
    item = f'#alerts li[data-seq="{seq}"]'
    wait_until(lambda: "uav1 is stalled: no node reached" in text(page, item), what="the stall in the alert list")
    click(page, f"{item} button[data-ack]")
    with api(server) as c:
        acked = wait_until(
            lambda: next((a for a in c.get("/api/alerts").json() if a["seq"] == seq and not a["open"]), None),
            what="the acknowledgement on the server",
        )
    assert acked["kind"] == "no_progress" and acked["acked_by"] == "operator"
    wait_until(lambda: js(page, "() => document.querySelector('#alert-banner').dataset.seq") != str(seq))
    wait_until(lambda: "stalled" not in text(page, '.uav[data-uav="uav1"] [data-field=reasons]'), what="card clear")
    click(page, "#ev-raw")
    assert '"kind":"no_progress"' in js(
        page, "() => document.querySelector('#events li[data-kind=no_progress] .raw').textContent"
    )
    assert js(page, "() => getComputedStyle(document.querySelector('#events li .raw')).display") == "block"
    doc_shot(page, "alert_acknowledged")
    click(page, "#ev-raw")


def test_resume_after_hold(page: Any, server: Server, drones: dict[str, Drone]) -> None:
    d1 = drones["uav1"]
    resume = '.uav[data-uav="uav1"] button[data-command=resume]'
    assert js(page, f"() => document.querySelector({json.dumps(resume)}).hidden") is True
    click(page, '.uav[data-uav="uav1"] button[data-command=hold]')
    wait_until(lambda: d1.got(proto.Hold), what="the hold at the drone")
    wait_until(lambda: js(page, f"() => !document.querySelector({json.dumps(resume)}).hidden"), what="Resume offered")
    doc_shot(page, "hold_offers_resume")
    click(page, resume)
    wait_until(lambda: d1.got(proto.Resume), what="the resume at the drone")
    wait_until(lambda: js(page, f"() => document.querySelector({json.dumps(resume)}).hidden"), what="Resume gone")


def test_a_task_is_reassigned_from_the_dashboard(page: Any, server: Server, drones: dict[str, Drone]) -> None:
    assert server.live is not None
    d1 = drones["uav1"]
    drones["uav2"] = d2 = Drone(server.live, "uav2")
    mid = current_mission(page)
    task = d1.got(proto.Assignment).task
    wait_until(lambda: js(page, "() => !document.querySelector('#reassign-form').hidden"), what="the reassign form")
    wait_until(
        lambda: (
            js(page, "() => [...document.querySelector('#ra-uav').options].map((o) => o.value).join()") == "uav1,uav2"
        ),
        what="both UAVs offered",
    )
    select(page, "#ra-task", task)
    select(page, "#ra-uav", "uav1")
    click(page, "#ra-btn")
    refused = wait_until(lambda: text(page, "#reassign-error"), what="the refusal")
    assert refused == f"Reassign refused: uav1 already flies task {task}"
    select(page, "#ra-task", task)
    select(page, "#ra-uav", "uav2")
    click(page, "#ra-btn")
    got = wait_until(lambda: d2.got(proto.Assignment, lambda m: m.task == task), what="uav2's new assignment")
    assert got.path[-1].node
    with api(server) as c:
        tasks = {t["id"]: t for t in c.get(f"/api/missions/{mid}").json()["tasks"]}
    assert tasks[task]["uav"] == "uav2"
    wait_until(lambda: f"Task {task} was reassigned to uav2 from uav1" in text(page, "#events"))
    doc_shot(page, "task_reassigned")


def test_return_all_is_confirmed_and_the_land_all_gate_holds(
    page: Any, server: Server, drones: dict[str, Drone]
) -> None:
    mid = current_mission(page)
    click(page, "#return-all")
    assert js(page, "() => document.querySelector('#confirm-dialog').open") is True
    assert "Return every UAV home?" in text(page, "#confirm-title")
    doc_shot(page, "return_all_confirmation")
    click(page, "#confirm-ok")
    for d in drones.values():
        wait_until(lambda d=d: d.got(proto.ReturnHome), what=f"{d.uav_id}'s return home")
    with api(server) as c:
        assert wait_until(lambda: c.get(f"/api/missions/{mid}").json()["state"] == "paused")
    # The land-all gate: disabled until the words are typed, a short press sends nothing.
    click(page, "#land-all")
    assert js(page, "() => document.querySelector('#land-hold').disabled") is True
    page.fill("#land-word", "LAND ALL")
    assert js(page, "() => document.querySelector('#land-hold').disabled") is False
    box = page.locator("#land-hold").bounding_box()
    page.mouse.move(box["x"] + 10, box["y"] + 10)
    page.mouse.down()
    page.wait_for_timeout(400)
    page.mouse.up()
    page.wait_for_timeout(800)
    assert not any(d.got(proto.Land) for d in drones.values()), "a short press must not land"
    # A full press: held down until the gate fires (1.5 s of the page's own clock). Not a fixed
    # 2.2 s: with software WebGL on a loaded box the page's timer can run late, after a release.
    page.mouse.down()
    for d in drones.values():
        wait_until(lambda d=d: d.got(proto.Land, lambda m: m.sync_id == "land-all"), what=f"{d.uav_id}'s landing")
    page.mouse.up()
    with api(server) as c:
        assert c.get(f"/api/missions/{mid}").json()["state"] == "aborted"
    for d in list(drones.values()):
        d.close()
    drones.clear()


def _ply_points(c: Any, mission_id: str, name: str = "merged") -> np.ndarray:
    """A stored map PLY's points (binary little-endian, as open3d writes them)."""
    raw = c.get(f"/api/maps/{mission_id}/files/{name}.ply").content
    head, _, body = raw.partition(b"end_header\n")
    n = int(re.search(rb"element vertex (\d+)", head).group(1))
    props = re.findall(rb"property (\w+) (\w+)", head.split(b"element vertex")[1].split(b"element")[0])
    size = {b"float": 4, b"double": 8, b"uchar": 1, b"uint8": 1, b"int": 4, b"float32": 4}
    dt = np.dtype([(p[1].decode(), {4: "<f4", 8: "<f8", 1: "u1"}[size[p[0]]]) for p in props])
    rec = np.frombuffer(body[: n * dt.itemsize], dtype=dt)
    return np.stack([rec["x"], rec["y"], rec["z"]], axis=1).astype(np.float64)


def _front_points(
    scenario: Scenario, canvas: Canvas, pts: np.ndarray, camera: Any, fov: float
) -> tuple[np.ndarray, np.ndarray]:
    """Two map points nearest the camera, one in the left and one in the right third of the canvas."""
    eye = np.array(camera[0])
    xy = np.array([project(scenario, canvas, tuple(p), camera, fov) for p in pts[:: max(1, len(pts) // 4000)]])
    sub = pts[:: max(1, len(pts) // 4000)]
    depth = np.linalg.norm(sub - eye, axis=1)
    inside = (xy[:, 1] > canvas.y + 0.2 * canvas.height) & (xy[:, 1] < canvas.y + 0.8 * canvas.height)
    left = inside & (xy[:, 0] > canvas.x + 0.1 * canvas.width) & (xy[:, 0] < canvas.x + 0.35 * canvas.width)
    right = inside & (xy[:, 0] > canvas.x + 0.65 * canvas.width) & (xy[:, 0] < canvas.x + 0.9 * canvas.width)
    a = sub[np.where(left)[0][np.argmin(depth[left])]]
    b = sub[np.where(right)[0][np.argmin(depth[right])]]
    return a, b


def _gui_checkbox(page: Any, label: str) -> Any:
    frame = page.frame_locator("#scene")
    return frame.locator(
        f"xpath=//*[normalize-space(text())={json.dumps(label)}]/ancestor::*[.//input[@type='checkbox']][1]"
        "//input[@type='checkbox']"
    ).first


def _no_active_mission(server: Server, drones: dict[str, Drone]) -> None:
    """Leave no drone link and no unfinished mission behind (an earlier test may have failed midway)."""
    for d in list(drones.values()):
        d.close()
    drones.clear()
    with api(server) as c:
        for m in c.get("/api/missions").json():
            if m["state"] in ("draft", "running", "paused"):
                c.post(f"/api/missions/{m['id']}/abort")


@pytest.fixture(scope="module")
def past_mission(server: Server, drones: dict[str, Drone]) -> str:
    """A mapping mission flown by the scripted fleet to the end, its map merged, then a server
    restart on the same database: the mission is of an earlier run (the module's last tests)."""
    assert server.live is not None
    _no_active_mission(server, drones)
    fleet = Fleet(server.live.ws_url, server.scenario, UAV_TOKENS, speed=10.0).start()
    try:
        with api(server) as c:
            wait_until(lambda: all(u["connected"] for u in c.get("/api/uavs").json()), what="the fleet")
            mid = c.post("/api/missions", json={"mission": "mapping", "allocator": "greedy"}).json()["id"]
            started = c.post(f"/api/missions/{mid}/start").json()
            assert started.get("state") == "running", started
            wait_until(lambda: c.get(f"/api/missions/{mid}").json()["state"] == "completed", timeout=120)
            wait_until(lambda: c.get(f"/api/maps/{mid}").json()["merged"], timeout=90, what="the merged map")
    finally:
        fleet.stop()
    server.restart()
    return mid


def test_a_past_mission_after_a_restart_opens_its_report_and_map(
    browser: Any, server: Server, past_mission: str
) -> None:
    from web.scene.map_view import frame_camera

    mid = past_mission
    live = server.live
    assert live is not None
    page = open_page(browser, live)
    ok = False
    try:
        with live.api() as c:
            assert mid not in [m["id"] for m in c.get("/api/missions").json()]
            pts = _ply_points(c, mid)
            seen_by_uav2 = _ply_points(c, mid, "uav2")  # uav1's cloud is switched off below
        row = f'tr[data-mission="{mid}"]'
        wait_until(lambda: "earlier run" in text(page, row), what="the past mission listed")
        click(page, f'button[data-action=report][data-mission="{mid}"]')
        wait_until(lambda: text(page, "#report [data-field=done]") == "13 of 13", what="its report")
        assert "completed" in text(page, "#r-mission") and " m in all" in text(page, "#report")
        doc_shot(page, "history_report_after_restart")
        page.frame_locator("#scene").get_by_text("Inspect map").first.wait_for(timeout=120_000)
        click(page, f'button[data-action=inspect][data-mission="{mid}"]')
        page.frame_locator("#scene").get_by_text(f"Map of {mid} open", exact=True).wait_for(timeout=90_000)
        live_box = _gui_checkbox(page, "Live clouds")
        wait_until(lambda: live_box.is_checked() is False, what="the live clouds hidden")
        cloud = _gui_checkbox(page, "cloud uav1")
        assert cloud.is_checked()
        cloud.click(force=True)
        wait_until(lambda: cloud.is_checked() is False, what="uav1's cloud off")
        _gui_checkbox(page, "Measure").click(force=True)
        js(
            page,
            "() => { document.querySelector('#scene').scrollIntoView({ block: 'start' }); window.scrollBy(0, -60); }",
        )
        page.wait_for_timeout(1000)
        box = page.frame_locator("#scene").locator("canvas").first.bounding_box(timeout=30_000)
        canvas = Canvas(box["x"], box["y"], box["width"], box["height"])
        # The camera the client reports (the inspector framed it on the map when it opened)
        said = page.frame_locator("#scene").get_by_text(re.compile(r"camera \(")).first.inner_text(timeout=30_000)
        nums = [float(v) for v in re.findall(r"-?\d+\.\d+", said)]
        camera, fov = ((nums[0], nums[1], nums[2]), (nums[3], nums[4], nums[5])), nums[6]
        framed = frame_camera(np.percentile(pts, 1, axis=0), np.percentile(pts, 99, axis=0))
        assert np.allclose(camera[1], framed[1], atol=0.05), (camera, framed)  # framed on the map
        a, b = _front_points(server.scenario, canvas, seen_by_uav2, camera, fov)
        for p in (a, b):
            page.mouse.click(*project(server.scenario, canvas, tuple(p), camera, fov))
            page.wait_for_timeout(700)
        shown = page.frame_locator("#scene").get_by_text(re.compile(r"Distance: [\d.]+ m")).first
        shown.wait_for(timeout=30_000)
        measured = float(re.search(r"Distance: ([\d.]+) m", shown.inner_text()).group(1))
        assert measured == pytest.approx(float(np.linalg.norm(a - b)), abs=0.5), (a, b)
        page.wait_for_timeout(1000)
        doc_shot(page, "map_inspector_measure")
        with page.expect_download(timeout=30_000) as download:
            click(page, f'#report button[data-file="merged.pcd"][data-mission="{mid}"]')
        assert download.value.suggested_filename == f"{mid}_merged.pcd"
        saved = Path(download.value.path()).read_bytes()
        assert b"POINTS" in saved[:400] and len(saved) > 10_000
        ok = True
    finally:
        if not ok:
            doc_shot(page, "FAILED_history_map")
        page.close()


def _recorded_state(c: Any, mission_id: str, t: float) -> tuple[int, int, dict[str, np.ndarray]]:
    """From the mission's MCAP recording (read with mcap's reader, not the replay's code): the cloud
    points of the scans stored up to ``t`` s, those of all scans, and each UAV's world position at ``t``
    (its last scan pose then, placed by its ``/tf`` home transform)."""
    from mcap.reader import make_reader

    data = c.get(f"/api/missions/{mission_id}/recording.mcap").content
    reader = make_reader(io.BytesIO(data))
    homes: dict[str, tuple[np.ndarray, float]] = {}
    poses: dict[str, list[tuple[int, np.ndarray]]] = {}
    scans: list[tuple[int, int]] = []
    t0: int | None = None
    for _schema, channel, message in reader.iter_messages(log_time_order=True):
        msg = json.loads(message.data)
        if channel.topic == "/tf":
            t0 = message.log_time if t0 is None else t0
            q = msg["rotation"]
            yaw = 2.0 * np.arctan2(q["z"], q["w"])
            tr = msg["translation"]
            homes[msg["child_frame_id"].split("/")[0]] = (np.array([tr["x"], tr["y"], tr["z"]]), float(yaw))
        elif channel.topic.endswith("/pose"):
            p = msg["pose"]["position"]
            poses.setdefault(channel.topic.split("/")[2], []).append(
                (message.log_time, np.array([p["x"], p["y"], p["z"]]))
            )
        elif channel.topic.endswith("/scan"):
            scans.append((message.log_time, len(base64.b64decode(msg["data"])) // msg["point_stride"]))
    assert t0 is not None
    cut = t0 + round(t * 1e9)
    where: dict[str, np.ndarray] = {}
    for uav, (home, yaw) in homes.items():
        seen = [p for lt, p in poses.get(uav, []) if lt <= cut]
        if not seen:
            where[uav] = home
            continue
        c_, s_ = np.cos(yaw), np.sin(yaw)
        x, y, z = seen[-1]
        where[uav] = np.array([c_ * x - s_ * y, s_ * x + c_ * y, z]) + home
    return sum(n for lt, n in scans if lt <= cut), sum(n for _, n in scans), where


def test_a_past_mission_is_replayed_after_a_restart(browser: Any, server: Server, past_mission: str) -> None:
    mid = past_mission
    live = server.live
    assert live is not None
    page = open_page(browser, live)
    ok = False
    try:
        frame = page.frame_locator("#scene")
        frame.get_by_text("Open replay").first.wait_for(timeout=120_000)
        wait_until(
            lambda: js(page, f"() => !!document.querySelector('button[data-action=replay][data-mission=\"{mid}\"]')"),
            what="the Replay button",
        )
        click(page, f'button[data-action=replay][data-mission="{mid}"]')
        frame.get_by_text(f"Replay of {mid} open", exact=True).wait_for(timeout=90_000)
        view = js(page, "() => window.coopsar.view")
        with live.api() as c:
            state = c.get(f"/ui/scene/views/{view}/replay").json()
            # the live clouds' own switch (the map test before may have turned it off): back after
            live_before = state["live_clouds_switch"]
            assert state["mission_id"] == mid and state["t"] == 0.0 and not state["live_clouds_shown"]
            duration, total = state["duration"], state["total_points"]
            assert duration > 1.0 and total > 1000
            # Scrub: click the middle of the "Time (s)" slider's track in the panel.
            slider = frame.locator(
                "xpath=//*[normalize-space(text())='Time (s)']/ancestor::*[.//*[@role='slider']][1]//*[@role='slider']"
            ).first
            slider.scroll_into_view_if_needed(timeout=30_000)  # the Replay folder sits below the inspector
            page.wait_for_timeout(500)
            track = slider.locator("xpath=ancestor::*[contains(@class, 'Slider-root')][1]")
            box = track.bounding_box(timeout=30_000)
            page.mouse.click(box["x"] + box["width"] * 0.5, box["y"] + box["height"] / 2)
            state = wait_until(
                lambda: (s := c.get(f"/ui/scene/views/{view}/replay").json())["t"] > 0 and s,
                what="the replay at the scrubbed time",
            )
            t = state["t"]
            assert 0.2 * duration < t < 0.8 * duration, (t, duration)
            points, all_points, where = _recorded_state(c, mid, t)
            assert all_points == total  # every stored point is in the replay (no thinning at this size)
            assert 0 < state["points"] == points < total  # the cloud grown up to t, fewer than at the end
            for uav, at in where.items():
                assert np.allclose(state["markers"][uav], at, atol=1e-3), (uav, state["markers"][uav], at)
            said = frame.get_by_text(re.compile(rf"t = {t:.1f} s of")).first.inner_text(timeout=30_000)
            assert f"{points:,} points" in said and "uav1 at (" in said
            page.wait_for_timeout(1500)
            doc_shot(page, "replay_timeline")
            frame.get_by_text("Close replay").first.click(force=True)
            closed = wait_until(
                lambda: (s := c.get(f"/ui/scene/views/{view}/replay").json())["mission_id"] is None and s,
                what="the replay closed",
            )
            assert closed["live_clouds_shown"] == live_before  # the live clouds are back as they were
        ok = True
    finally:
        if not ok:
            doc_shot(page, "FAILED_replay")
        page.close()
