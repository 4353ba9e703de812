"""The operator UI in headless Chromium against the real server and two scripted UAVs.

One operator page (dashboard + embedded 3-D scene) is shared by the tests of this module,
in order: live UAVs and a mission started and aborted from the UI; a node added by clicking
the floor and dragged with the gizmo ends up in the saved scenario; an edge through a wall
is refused with a visible message; a completed mission's map opens (``test_viewer.py``
checks a viewer's page). Screenshots: ``artifacts/screenshots/*.png``.
"""

from __future__ import annotations

import json
import re
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.web.browser.conftest import OPERATOR, LiveServer, shot
from tests.web.browser.fleet import Fleet
from tests.web.browser.projection import Canvas, project

pytestmark = [pytest.mark.browser, pytest.mark.integration]

VIEWPORT = {"width": 1180, "height": 800}


def wait_until(check: Callable[[], Any], timeout: float = 30.0, every: float = 0.25, what: str = "condition") -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = check()
        if value:
            return value
        time.sleep(every)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def sign_in(browser: Any, live_server: LiveServer, token: str) -> Any:
    page = browser.new_page(viewport=VIEWPORT)
    page.goto(f"{live_server.url}/")
    page.fill("#token", token)
    page.click("#login-form button[type=submit]")
    page.wait_for_selector('.uav[data-uav="uav2"]', timeout=30_000)
    return page


def js(page: Any, script: str) -> Any:
    return page.evaluate(script)


def click(page: Any, selector: str) -> None:
    """Click through the DOM (software WebGL in the same page starves actionability checks)."""
    found = page.evaluate(
        f"() => {{ const e = document.querySelector({json.dumps(selector)}); if (e) e.click(); return !!e; }}"
    )
    assert found, f"nothing matches {selector}"


def select(page: Any, selector: str, value: str, timeout_s: float = 30.0) -> None:
    """Choose an option of a <select> and fire ``change`` (through the DOM, like ``click``).

    Waits for the option first: the page fills some lists (the scenario's missions) from a
    request of its own after the UAV cards, and under load a test could come first.
    """
    pick = """([sel, value]) => { const e = document.querySelector(sel);
        if (!e || ![...e.options].some((o) => o.value === value)) return false;
        e.value = value; e.dispatchEvent(new Event('change')); return true; }"""
    ok = wait_until(
        lambda: page.evaluate(pick, [selector, value]), timeout=timeout_s, what=f"{selector} option {value!r}"
    )
    assert ok, f"{selector} has no option {value!r}"


def positions(page: Any) -> dict[str, str]:
    return js(
        page,
        """() => Object.fromEntries([...document.querySelectorAll('.uav')].map(
            (c) => [c.dataset.uav, c.querySelector('[data-field=position]').textContent]))""",
    )


def scene_text(page: Any) -> str:
    frame = page.frame_locator("#scene")
    return frame.locator("body").inner_text(timeout=30_000)


@pytest.fixture(scope="module")
def operator_page(browser: Any, live_server: LiveServer, fleet: Fleet) -> Iterator[Any]:
    page = sign_in(browser, live_server, OPERATOR)
    page.frame_locator("#scene").get_by_text("Graph editor").wait_for(timeout=90_000)
    yield page
    page.close()


def test_two_uavs_move_and_a_mission_starts_and_aborts_from_the_ui(
    operator_page: Any, live_server: LiveServer, fleet: Fleet
) -> None:
    page = operator_page
    fleet.set_speed(1.0)  # slow enough that the mission is still running when we abort it
    assert sorted(positions(page)) == ["uav1", "uav2"]
    select(page, "#c-mission", "mapping")
    select(page, "#c-allocator", "greedy")
    before_ids = set(js(page, "() => [...window.coopsar.missions.keys()]"))
    click(page, "#create-btn")
    mission_id = wait_until(
        lambda: next(iter(set(js(page, "() => [...window.coopsar.missions.keys()]")) - before_ids), None),
        timeout=90,
        what="the created mission in the list",
    )
    click(page, f'button[data-action=start][data-mission="{mission_id}"]')
    start = positions(page)
    moved = wait_until(
        lambda: (lambda now: now if all(now[u] != start[u] for u in start) else None)(positions(page)),
        timeout=60,
        what="both UAVs' positions to change",
    )
    assert moved["uav1"] != start["uav1"] and moved["uav2"] != start["uav2"]
    # each UAV card says which method chose its task (issue 22)
    wait_until(
        lambda: (lambda cards: cards if len(cards) == 2 and all(" · by greedy" in c for c in cards) else None)(
            js(page, "() => [...document.querySelectorAll('#uavs .uav [data-field=task]')].map((n) => n.textContent)")
        ),
        timeout=30,
        what="the UAV cards' task with its method",
    )
    with live_server.api() as api:
        assert api.get(f"/api/missions/{mission_id}").json()["state"] == "running"
    shot(page, "mission_running_uavs_moving")
    click(page, f'button[data-action=abort][data-mission="{mission_id}"]')
    assert js(page, "() => document.querySelector('#confirm-dialog').open") is True
    shot(page, "abort_confirmation")
    click(page, "#confirm-ok")
    with live_server.api() as api:
        wait_until(lambda: api.get(f"/api/missions/{mission_id}").json()["state"] == "aborted", what="abort")
    wait_until(
        lambda: js(page, f"() => window.coopsar.missions.get({json.dumps(mission_id)}).state") == "aborted",
        what="the dashboard to show the abort",
    )
    events = js(page, "() => [...document.querySelectorAll('#events li')].map((l) => l.textContent).join('\\n')")
    assert re.search(rf"mission {mission_id}: running → aborted", events)
    lag = js(page, "() => window.coopsar.lag")
    for name, values in lag.items():
        if values:
            v = sorted(values)
            print(f"dashboard {name} lag: n={len(v)} p50={v[len(v) // 2] * 1000:.0f} ms max={v[-1] * 1000:.0f} ms")
    assert "assignment" in js(
        page, "() => [...document.querySelectorAll('#events li')].map((l) => l.dataset.kind).join(' ')"
    )


def _canvas(page: Any) -> Canvas:
    box = page.frame_locator("#scene").locator("canvas").first.bounding_box(timeout=30_000)
    assert box is not None
    return Canvas(box["x"], box["y"], box["width"], box["height"])


def _gui_input(page: Any, label: str) -> Any:
    """The input of a viser GUI row whose label reads ``label``."""
    frame = page.frame_locator("#scene")
    return frame.locator(
        f"xpath=//*[normalize-space(text())={json.dumps(label)}]/ancestor::*[.//input][1]//input"
    ).first


def _server_position(live_server: LiveServer, node_id: str) -> list[float]:
    with live_server.api() as api:
        nodes = api.get("/api/scenario").json()["scenario"]["graph"]["nodes"]
    return next(n for n in nodes if n["id"] == node_id)["position"]


def _drag_east(page: Any, live_server: LiveServer, canvas: Canvas, node_id: str, at: list[float]) -> list[float]:
    """Drag the gizmo's x arrow about 0.6 m east; the node's position once the server has it.

    The gizmo is drawn a frame or more after the selection shows in the panel; on a loaded
    machine the first drag can come before it exists and move nothing, so a drag that the
    server does not see within 10 s is made again (3 tries in all).
    """
    grab = project(live_server.scenario, canvas, (at[0] + 0.6, at[1], at[2]))
    drop = project(live_server.scenario, canvas, (at[0] + 1.2, at[1], at[2]))
    for _ in range(3):
        page.mouse.move(*grab)
        page.mouse.down()
        for i in range(1, 11):
            page.mouse.move(grab[0] + (drop[0] - grab[0]) * i / 10, grab[1] + (drop[1] - grab[1]) * i / 10)
            time.sleep(0.05)
        page.mouse.up()
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            position = _server_position(live_server, node_id)
            if position[0] - at[0] > 0.2:
                return position
            time.sleep(0.25)
    raise AssertionError(f"three drags of the gizmo did not move {node_id} east on the server")


def test_node_added_by_clicking_the_floor_and_dragged_is_saved(operator_page: Any, live_server: LiveServer) -> None:
    page = operator_page
    frame = page.frame_locator("#scene")
    scenario = live_server.scenario
    with live_server.api() as api:
        before = {n["id"] for n in api.get("/api/scenario").json()["scenario"]["graph"]["nodes"]}
    _gui_input(page, "Add node on click").check(force=True)
    canvas = _canvas(page)
    floor = (1.0, 0.9, 0.0)
    x, y = project(scenario, canvas, floor)
    page.mouse.click(x, y)
    with live_server.api() as api:
        nodes = wait_until(
            lambda: [n for n in api.get("/api/scenario").json()["scenario"]["graph"]["nodes"] if n["id"] not in before],
            what="the clicked node on the server",
        )
    (node,) = nodes
    added = node["position"]
    assert abs(added[0] - floor[0]) < 0.25 and abs(added[1] - floor[1]) < 0.25, added
    assert added[2] == pytest.approx(1.0)  # one node height above the ground it was clicked on
    wait_until(lambda: _gui_input(page, "Selected node").input_value() == node["id"], what="the new node selected")
    shot(page, "editor_node_added")
    moved = _drag_east(page, live_server, canvas, node["id"], added)
    assert moved[1] == pytest.approx(added[1], abs=0.05) and moved[2] == pytest.approx(added[2], abs=0.05)
    frame.get_by_role("button", name="Save scenario").click(force=True)
    saved = wait_until(
        lambda: next(
            (n for n in json.loads(live_server.scenario_path.read_text())["graph"]["nodes"] if n["id"] == node["id"]),
            None,
        ),
        what="the node in the saved scenario file",
    )
    assert saved["position"] == pytest.approx(moved, abs=1e-6)
    shot(page, "editor_node_dragged_saved")


def test_edge_through_a_wall_is_refused_with_a_visible_message(operator_page: Any, live_server: LiveServer) -> None:
    page = operator_page
    frame = page.frame_locator("#scene")
    assert _gui_input(page, "Selected node").input_value(), "the previous test leaves a node selected"
    _gui_input(page, "Edge to node").fill("T9")
    frame.get_by_role("button", name="Connect", exact=True).click(force=True)
    message = frame.get_by_text(re.compile(r"passes within 0\.40 m of a wall")).first
    message.wait_for(timeout=30_000)
    assert message.is_visible()
    page.wait_for_timeout(1500)  # let the refusal notification finish sliding in for the screenshot
    with live_server.api() as api:
        graph = api.get("/api/scenario/graph").json()
    selected = _gui_input(page, "Selected node").input_value()
    assert not any({e["a"], e["b"]} == {selected, "T9"} for e in graph["edges"])
    shot(page, "editor_edge_through_wall_refused")


def test_completed_mission_map_opens(operator_page: Any, live_server: LiveServer, fleet: Fleet) -> None:
    page = operator_page
    fleet.set_speed(6.0)
    with live_server.api() as api:
        mission_id = api.post("/api/missions", json={"mission": "mapping", "allocator": "greedy"}).json()["id"]
        assert api.post(f"/api/missions/{mission_id}/start").json()["state"] == "running"
        wait_until(
            lambda: api.get(f"/api/missions/{mission_id}").json()["state"] == "completed",
            timeout=90,
            what="the mapping mission to complete",
        )
        points = api.get(f"/api/maps/{mission_id}").json()["points"]
    assert points > 1000
    inspect = f'button[data-action=inspect][data-mission="{mission_id}"]'
    wait_until(lambda: js(page, f"() => !!document.querySelector({json.dumps(inspect)})"), what="the Open map button")
    shot(page, "mission_completed")
    click(page, inspect)
    title = page.frame_locator("#scene").get_by_text(f"Map of {mission_id} open", exact=True)
    title.wait_for(timeout=60_000)
    page.wait_for_timeout(1500)
    shot(page, "map_inspection")
    with page.expect_download(timeout=30_000) as download:
        click(page, f'button[data-action=ply][data-mission="{mission_id}"]')
    assert download.value.suggested_filename == f"{mission_id}_map.ply"
    with page.expect_download(timeout=60_000) as download:
        click(page, f'button[data-action=mcap][data-mission="{mission_id}"]')
    assert download.value.suggested_filename == f"coopsar_{mission_id}.mcap"
    assert Path(download.value.path()).read_bytes()[:8] == b"\x89MCAP0\r\n"  # the MCAP magic
