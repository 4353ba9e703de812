"""``coopsar bench soak``: the verdict on a report, and (slow) a shortened soak with the real processes."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from coopsar.demo.faults import LinkOutage, ServerKill
from coopsar.demo.report import DemoReport, FaultRecord, MissionFigures, ScanFigures
from coopsar.demo.soak import SoakConfig, render, run, summarise
from coopsar.scenario import shipped_scenario


def _mission(index: int, kind: str, done: int = 4, twice: list[str] | None = None) -> MissionFigures:
    return MissionFigures(
        mission_id=f"m{index + 1:04d}",
        kind=kind,
        state="completed",
        duration_s=60.0,
        tasks_done=done,
        tasks_total=4,
        conflicts_detected=0,
        conflicts_unresolved=0,
        collisions=0,
        map_points=1000,
        index=index,
        tasks_done_twice=twice or [],
        scans=ScanFigures(sent=100, acked=100, stored=None, in_map=100),
    )


def _report(lost: int = 0, alerts: int = 1, done: int = 4) -> DemoReport:
    f = FaultRecord("kill_server", "ground station", 0, "20 s into mission 0", injected=True, at_s=20.1, duration_s=9.0)
    f.alerts = [{"kind": "server_restarted", "severity": "warning"}] * alerts
    return DemoReport(
        scenario="demo",
        uavs=2,
        speed=2.0,
        policy="apf",
        missions=[_mission(0, "mapping", done), _mission(1, "delivery")],
        faults=[f],
        scans_by_uav={
            "uav1": {
                "sent": 9,
                "acked": 9,
                "in_maps": 9 - lost,
                "duplicates": 0,
                "stale": 0,
                "lost": lost,
                "exact": True,
            }
        },
    )


CFG = SoakConfig(missions=("mapping", "delivery"), edit_before=None)


def test_scans_in_flight_at_exit_explain_a_surplus_in_the_maps_and_nothing_else() -> None:
    r = _report(lost=-1)
    r.scans_by_uav["uav1"]["pending_at_exit"] = 1  # stored, the ack not seen before the agent stopped
    assert summarise(r, CFG)["verdict"]["scans_acked_in_map"] is True
    r.scans_by_uav["uav1"]["pending_at_exit"] = 0  # a surplus nobody explains
    assert summarise(r, CFG)["verdict"]["scans_acked_in_map"] is False
    r = _report(lost=1)
    r.scans_by_uav["uav1"]["pending_at_exit"] = 5  # in flight never excuses an acknowledged scan missing
    assert summarise(r, CFG)["verdict"]["scans_acked_in_map"] is False


def test_verdict_ok_only_when_every_criterion_holds() -> None:
    assert summarise(_report(), CFG)["verdict"]["ok"] is True
    for bad, key in [(_report(lost=3), "scans_acked_in_map"), (_report(alerts=0), "faults_with_alert")]:
        v = summarise(bad, CFG)["verdict"]
        assert v["ok"] is False, key
    v = summarise(_report(done=3), CFG)["verdict"]
    assert v["ok"] is False and v["tasks_lost"] == 1
    text = render(summarise(_report(lost=3), CFG))
    assert "result: FAILED" in text and "acknowledged but in no map 3" in text


@pytest.mark.slow
@pytest.mark.integration
@pytest.mark.timeout(1200)
def test_shortened_soak_with_a_restart_and_two_missions(tmp_path: Path) -> None:
    """Demo building: mapping (server SIGKILL + restart), graph edit, delivery (10 s link outage)."""
    data = json.loads(Path(shipped_scenario("demo")).read_text())
    for m in data["missions"]:
        if m["type"] == "mapping":
            m["tasks"] = ["T1", "T7", "T8", "T5"]
    scenario = tmp_path / "short.json"
    scenario.write_text(json.dumps(data))
    cfg = SoakConfig(
        scenario=str(scenario),
        missions=("mapping", "delivery"),
        speed=2.0,
        policy="apf",
        allocator="greedy",
        run_dir=tmp_path / "run",
        mission_timeout_s=500.0,
        server_kill=ServerKill(at_s=30.0, pause_s=3.0, mission=0),
        link_outage=LinkOutage("uav1", at_s=20.0, duration_s=10.0, mission=1),
        agent_kill=None,
        edit_before=1,
    )
    result = run(cfg, out=lambda _s: None)
    print(render(result))
    (kill, outage) = result["faults"]
    assert kill["injected"] and kill["recovered"]["missions_resumed"] == [result["missions"][0]["mission_id"]]
    assert "uavs_reconnected_after_s" in kill["recovered"]
    assert outage["injected"] and outage["duration_s"] >= 10.0
    assert result["edits"][0]["status"] == 201
    v = result["verdict"]
    assert v["missions_completed"], result["problems"]
    assert v["tasks_lost"] == 0 and v["tasks_done_twice"] == 0 and v["collisions"] == 0
    assert v["scans_acked_in_map"] is True, result["scans_by_uav"]
    assert v["faults_with_alert"] == v["faults"] == 2, result["faults"]
    assert v["ok"]
