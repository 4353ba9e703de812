"""What the demo reads off its witnesses beyond the mission report: alerts, scans, repeated tasks.

* Alerts are ground-station events (``GET /api/events``). Every event carries a top-level
  ``severity`` (``info``, ``warning``, ``critical``; :data:`gcs.mission.records.SEVERITY`),
  and an alert is one of ``warning`` or ``critical``, what the operator UI shows as one.
  An event without a severity (a server older than protocol 2) is read by its kind
  (:data:`FALLBACK_ALERT_KINDS`).
* A fault is credited only with the alerts that report it (:data:`FAULT_ALERTS`): a
  ground-station restart under a live mission is ``mission_restored``; a UAV's link cut
  is ``link_down`` (closed), ``link_silent`` (open but quiet) or ``uav_dropped`` for that
  UAV; a killed agent is ``uav_dropped`` or ``link_down`` for that UAV. Other alerts in
  the same window (a tick overrun, a planning fallback) are the mission's, not the fault's.
* Scans sent and acknowledged are the agents' own link counters, which they print in
  their 1 Hz ``trace`` lines; a mission's figure is the last value inside its window
  minus the last value before it, summed over UAVs (``None`` when no agent prints them).
* A task is done twice when the server completed it more than once, or when more than
  one assignment (any UAV) flew to it and arrived. One assignment's arrival reported
  again (the server re-sends the open assignment after a reconnect, and the UAV, already
  there, arrives at once) is the same work reported twice, not work done twice.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable
from typing import Any

ALERT_SEVERITIES = frozenset({"warning", "critical"})
FALLBACK_ALERT_KINDS = frozenset(
    {"link_down", "link_silent", "uav_dropped", "allocator_error", "allocator_fallback", "map_failed"}
)
FAULT_ALERTS: dict[str, tuple[frozenset[str], bool]] = {
    # fault kind -> (the alert kinds that report it, whether they must name the fault's UAV)
    "kill_server": (frozenset({"mission_restored"}), False),
    "link_outage": (frozenset({"link_down", "link_silent", "uav_dropped"}), True),
    "kill_agent": (frozenset({"uav_dropped", "link_down"}), True),
}


def severity(event: dict[str, Any]) -> str | None:
    """The event's severity, wherever the server put it (``None`` when it has none)."""
    s = event.get("severity")
    if s is None:
        s = (event.get("data") or {}).get("severity")
    return None if s is None else str(s)


def is_alert(event: dict[str, Any]) -> bool:
    """True for an event the operator UI shows as an alert (see the module docstring)."""
    s = severity(event)
    if s is not None:
        return s in ALERT_SEVERITIES
    return event.get("kind") in FALLBACK_ALERT_KINDS


def alerts_between(events: Iterable[dict[str, Any]], t0: float, t1: float) -> list[dict[str, Any]]:
    """The alerts with server time ``t`` (wall seconds) in ``[t0, t1]``, in a compact form."""
    return [
        {"seq": e.get("seq"), "t": e.get("t"), "kind": e.get("kind"), "uav": e.get("uav_id"), "severity": severity(e)}
        for e in events
        if t0 <= float(e.get("t", 0.0)) <= t1 and is_alert(e)
    ]


def fault_alerts(
    events: Iterable[dict[str, Any]], kind: str, target: str, t0: float, t1: float
) -> list[dict[str, Any]]:
    """The alerts in ``[t0, t1]`` that report a fault of ``kind`` on ``target`` (:data:`FAULT_ALERTS`).

    Raises:
        ValueError: for a fault kind with no known alert.
    """
    if kind not in FAULT_ALERTS:
        raise ValueError(f"no alert is known for fault kind {kind!r}; known: {', '.join(sorted(FAULT_ALERTS))}")
    kinds, per_uav = FAULT_ALERTS[kind]
    return [a for a in alerts_between(events, t0, t1) if a["kind"] in kinds and (not per_uav or a["uav"] == target)]


def counter_delta(events: list[dict[str, Any]], key: str, t0: float, t1: float) -> int | None:
    """Growth of one agent's cumulative counter ``key`` over wall window ``[t0, t1]``."""
    before = [e[key] for e in events if key in e and e.get("wall", 0.0) < t0]
    inside = [e[key] for e in events if key in e and t0 <= e.get("wall", 0.0) <= t1]
    if not inside:
        return None
    return int(inside[-1]) - int(before[-1] if before else 0)


def summed(values: Iterable[int | None]) -> int | None:
    """Sum of the figures that exist; ``None`` when none does."""
    have = [v for v in values if v is not None]
    return sum(have) if have else None


def tasks_done_twice(server_events: Iterable[dict[str, Any]], agent_events: Iterable[dict[str, Any]]) -> list[str]:
    """Tasks completed more than once by the server or reached by more than one assignment."""
    completed = Counter((e.get("data") or {}).get("task") for e in server_events if e.get("kind") == "task_completed")
    arrivals: dict[str, set[Any]] = {}
    for e in agent_events:
        if e.get("event") == "arrived" and e.get("task"):
            arrivals.setdefault(str(e["task"]), set()).add(e.get("assignment"))
    twice = {str(t) for t, n in completed.items() if t is not None and n > 1}
    twice |= {t for t, ids in arrivals.items() if len(ids) > 1}
    return sorted(twice)
