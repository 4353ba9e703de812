"""How the demo reads alerts, scan counters and repeated tasks off its witnesses' records."""

from __future__ import annotations

import pytest

from coopsar.demo import witness


def ev(kind: str, t: float, **data: object) -> dict:
    return {"seq": int(t), "t": t, "kind": kind, "uav_id": "uav1", "data": data}


def test_alerts_by_severity_and_by_kind_without_one() -> None:
    events = [
        ev("link_down", 10.0),  # no severity: a known trouble kind
        ev("link_up", 11.0),  # no severity, not trouble
        ev("watchdog_silent_link", 12.0, severity="warning"),
        ev("link_down", 13.0, severity="info"),  # the server says it is only info
        {**ev("pose_out_of_arena", 14.0), "severity": "critical"},
        ev("link_down", 99.0),  # outside the window
    ]
    got = witness.alerts_between(events, 10.0, 20.0)
    assert [(a["kind"], a["severity"]) for a in got] == [
        ("link_down", None),
        ("watchdog_silent_link", "warning"),
        ("pose_out_of_arena", "critical"),
    ]


def test_counter_delta_over_a_window() -> None:
    trace = [{"wall": w, "scans_acked": n} for w, n in [(1, 5), (2, 9), (3, 20), (4, 31), (5, 40)]]
    assert witness.counter_delta(trace, "scans_acked", 2.5, 4.5) == 31 - 9
    assert witness.counter_delta(trace, "scans_acked", 0.0, 1.5) == 5  # nothing before: counted from 0
    assert witness.counter_delta(trace, "scans_acked", 10.0, 11.0) is None
    assert witness.summed([None, 3, None, 4]) == 7 and witness.summed([None]) is None


def test_tasks_done_twice() -> None:
    server = [
        {"kind": "task_completed", "data": {"task": "T1"}},
        {"kind": "task_completed", "data": {"task": "T2"}},
        {"kind": "task_completed", "data": {"task": "T2"}},  # the server completed T2 twice
    ]
    agents = [
        {"event": "arrived", "task": "T1", "assignment": 1},
        {"event": "arrived", "task": "T1", "assignment": 1},  # the same assignment re-reported: not twice
        {"event": "arrived", "task": "T3", "assignment": 4},
        {"event": "arrived", "task": "T3", "assignment": 7},  # flown to again under a new assignment
        {"event": "arrived", "task": None, "assignment": 9},  # a return flight
    ]
    assert witness.tasks_done_twice(server, agents) == ["T2", "T3"]


def test_a_fault_is_credited_only_with_the_alerts_that_report_it() -> None:
    events = [
        {**ev("tick_overrun", 10.0), "severity": "warning"},  # the mission's trouble, not the fault's
        {**ev("mission_restored", 11.0), "uav_id": None, "severity": "warning"},
        {**ev("scans_restored", 11.5), "uav_id": None, "severity": "info"},  # recovery, not an alert
        {**ev("link_silent", 12.0), "severity": "warning"},
        {**ev("link_down", 13.0), "uav_id": "uav2", "severity": "warning"},
        {**ev("uav_dropped", 14.0), "uav_id": "uav2", "severity": "warning"},
    ]
    kinds = lambda kind, uav: [(a["kind"], a["uav"]) for a in witness.fault_alerts(events, kind, uav, 0.0, 20.0)]  # noqa: E731
    assert kinds("kill_server", "ground station") == [("mission_restored", None)]
    assert kinds("link_outage", "uav1") == [("link_silent", "uav1")]
    assert kinds("kill_agent", "uav2") == [("link_down", "uav2"), ("uav_dropped", "uav2")]
    assert kinds("kill_agent", "uav1") == []
    with pytest.raises(ValueError, match="no alert is known for fault kind 'flood'"):
        witness.fault_alerts(events, "flood", "uav1", 0.0, 20.0)
