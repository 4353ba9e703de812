"""End to end with real processes: ground station, SITL vehicles and agents over UDP, TCP and websockets.

A shortened mapping mission on the demo building (a few tasks, sped up) must complete with
no collision and no unresolved conflict; in the fault test one agent is killed outright
mid-mission and the other UAV must finish its tasks; with a time limit too short for the
mission, ``coopsar demo --json`` must still print the partial report with the reason. All
are ``integration`` tests (CI runs them); the full-length runs are ``coopsar demo`` itself.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from coopsar.demo.report import DemoReport
from coopsar.demo.runner import Demo, DemoConfig, Fault
from coopsar.scenario import shipped_scenario

pytestmark = [pytest.mark.integration, pytest.mark.timeout(600)]

SPEED = 2.0


def short_scenario(tmp_path: Path, tasks: list[str]) -> Path:
    data = json.loads(Path(shipped_scenario("demo")).read_text())
    for m in data["missions"]:
        if m["type"] == "mapping":
            m["tasks"] = tasks
    path = tmp_path / "short.json"
    path.write_text(json.dumps(data))
    return path


def run(
    tmp_path: Path, tasks: list[str], fault: Fault | None = None, policy: str = "apf", allocator: str | None = "greedy"
) -> DemoReport:
    cfg = DemoConfig(
        scenario=str(short_scenario(tmp_path, tasks)),
        missions=("mapping",),
        speed=SPEED,
        policy=policy,
        allocator=allocator,
        run_dir=tmp_path / "run",
        mission_timeout_s=400.0,
        fault=fault,
        quiet=True,
    )
    return Demo(cfg, out=lambda _s: None).run()


def test_short_mapping_mission_with_real_processes(tmp_path: Path) -> None:
    """What ships: the learned guidance policy and the server's default allocator (auto, time costs)."""
    report = run(tmp_path, ["T1", "T7", "T8", "T5"], policy="learned", allocator=None)
    (m,) = report.missions
    assert report.policy.startswith("learned"), report.policy
    assert m.tasks_done_s is not None and 0.0 < m.tasks_done_s <= m.duration_s
    assert m.state == "completed", report.problems
    assert m.tasks_done == m.tasks_total == 4
    assert m.collisions == 0 and m.conflicts_unresolved == 0
    assert sorted(t for u in m.uavs for t in u.tasks) == ["T1", "T5", "T7", "T8"]
    assert all(u.flown_distance_m > 1.0 for u in m.uavs)
    assert m.map_points and m.map_points > 1000
    assert report.ok
    assert (tmp_path / "run" / "report.json").exists()


def test_killed_agent_tasks_are_finished_by_the_other(tmp_path: Path) -> None:
    report = run(tmp_path, ["T1", "T7", "T8", "T5"], fault=Fault(uav="uav2", after_tasks=1, mission="mapping"))
    (m,) = report.missions
    assert m.state == "completed", report.problems
    assert m.tasks_done == 4
    survivor = next(u for u in m.uavs if u.uav == "uav1")
    victim = next(u for u in m.uavs if u.uav == "uav2")
    assert victim.dropped  # the server dropped it after the link timeout
    assert len(survivor.tasks) >= 3 and len(survivor.tasks) + len(victim.tasks) == 4


def test_json_report_on_timeout_is_partial_with_the_reason(tmp_path: Path) -> None:
    """``coopsar demo --json`` past its time limit prints what it measured and why it stopped."""
    import subprocess
    import sys

    scenario = short_scenario(tmp_path, ["T1", "T7", "T8", "T5"])
    argv = [sys.executable, "-m", "coopsar", "demo", "--scenario", str(scenario), "--mission", "mapping"]
    argv += ["--speed", str(SPEED), "--policy", "apf", "--allocator", "greedy", "--headless", "--timeout", "6"]
    argv += ["--json", "--run-dir", str(tmp_path / "run")]
    r = subprocess.run(argv, capture_output=True, text=True, timeout=540)
    assert r.returncode == 1, r.stderr[-2000:]
    report = json.loads(r.stdout)  # stdout is the report and nothing else
    assert report["ok"] is False
    assert "not over after 6 s" in report["failure"], report["failure"]
    (m,) = report["missions"]
    assert m["state"] == "aborted" and m["tasks_total"] == 4 and m["tasks_done"] < 4
    assert m["scans"] is not None and len(m["uavs"]) == 2
    assert "demo failed: mission" in r.stderr
    assert json.loads((tmp_path / "run" / "report.json").read_text())["failure"] == report["failure"]


def test_unexpected_agent_death_is_reported_and_the_run_goes_on(tmp_path: Path) -> None:
    """An agent that dies when the demo did not kill it is in ``deaths``; the other UAV finishes."""
    import os
    import signal
    import threading
    import time

    cfg = DemoConfig(
        scenario=str(short_scenario(tmp_path, ["T1", "T7", "T8", "T5"])),
        missions=("mapping",),
        speed=SPEED,
        policy="apf",
        allocator="greedy",
        run_dir=tmp_path / "run",
        mission_timeout_s=400.0,
        quiet=True,
    )
    demo = Demo(cfg, out=lambda _s: None)

    def crash_uav2() -> None:  # from outside the runner, as a segfault would
        deadline = time.monotonic() + 500
        while not demo.mission_starts and time.monotonic() < deadline:
            time.sleep(0.2)
        time.sleep(3.0)
        agent = demo.uavs[1].agent
        assert agent is not None
        os.killpg(agent.pid, signal.SIGKILL)

    t = threading.Thread(target=crash_uav2, daemon=True)
    t.start()
    report = demo.run()
    (m,) = report.missions
    assert [d.name for d in report.deaths] == ["agent-uav2"], report.deaths
    assert report.deaths[0].code == -signal.SIGKILL and report.deaths[0].mission == 0
    assert m.state == "completed" and m.tasks_done == 4, report.failure
    assert any("agent-uav2 exited unexpectedly" in p for p in report.problems)
    assert not report.ok
