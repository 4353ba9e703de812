"""The mapping mission end to end with every SITL vehicle in its ArduCopter-like profile.

The agents are unchanged: they learn the firmware from the heartbeat and fly GUIDED (with
the NAV_TAKEOFF ArduCopter needs on the ground) instead of OFFBOARD.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from coopsar.demo.runner import Demo, DemoConfig
from coopsar.scenario import shipped_scenario

pytestmark = [pytest.mark.integration, pytest.mark.timeout(600)]


def test_short_mapping_mission_under_the_ardupilot_profile(tmp_path: Path) -> None:
    data = json.loads(Path(shipped_scenario("demo")).read_text())
    for m in data["missions"]:
        if m["type"] == "mapping":
            m["tasks"] = ["T1", "T7", "T8", "T5"]
    path = tmp_path / "short.json"
    path.write_text(json.dumps(data))
    cfg = DemoConfig(
        scenario=str(path),
        missions=("mapping",),
        speed=2.0,
        policy="apf",
        allocator="greedy",
        run_dir=tmp_path / "run",
        mission_timeout_s=400.0,
        quiet=True,
        extra_vehicle_args=("--firmware", "ardupilot"),
    )
    report = Demo(cfg, out=lambda _s: None).run()
    (m,) = report.missions
    assert m.state == "completed", report.problems
    assert m.tasks_done == m.tasks_total == 4
    assert m.collisions == 0 and m.conflicts_unresolved == 0
    logs = list((tmp_path / "run").rglob("vehicle-*.log"))
    assert logs and all('"firmware": "ardupilot"' in p.read_text() for p in logs)
    assert report.ok
