"""The demo's mission report: per-UAV figures, totals, and the delivery landing times.

Figures come from two independent witnesses: the ground station's mission report (tasks,
graph distance, conflicts, the mission clock's duration, the map) and the agents' own event
logs (distance actually flown, time, collisions reported by the autopilot, the instants of
touchdown). Times are vehicle/mission seconds (wall seconds times the speed factor).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any


@dataclass
class UavFigures:
    """One UAV's share of one mission.

    ``time_s`` is vehicle time from its first assignment to its last arrival or landing;
    ``policy_share`` the fraction of path-following ticks steered by the guidance policy
    (the rest flew straight at a node: last metre, big climbs, stalls).
    """

    uav: str
    tasks: list[str]
    graph_distance_m: float
    flown_distance_m: float
    time_s: float
    collisions: int
    dropped: str = ""
    policy_share: float | None = None


@dataclass
class Landing:
    """A touchdown during a delivery mission."""

    uav: str
    node: str | None
    t_s: float
    synchronised: bool = False


@dataclass
class ScanFigures:
    """One mission's scans, counted by each witness; ``None`` where nobody exposes the figure.

    ``sent``/``acked`` come from the agents' own link counters (their 1 Hz ``trace``
    lines, differenced over the mission); ``stored`` from the ground station's durable
    scan store when it reports one; ``in_map`` is the scans ingested into the mission's
    live clouds (``GET /api/maps/{id}``, summed over UAVs: the map's LiDAR ``scans`` and the
    search's ``depth_scans``), ``duplicates``/``stale`` what the map refused as such.
    """

    sent: int | None = None
    acked: int | None = None
    stored: int | None = None
    in_map: int | None = None
    duplicates: int | None = None
    stale: int | None = None


@dataclass
class FaultRecord:
    """One injected fault: what, when (mission seconds into mission ``mission``), and what followed.

    ``planned`` says when it was due, in words (``45 s into mission 0``, ``after 3 tasks of
    mission 5``); once injected, ``mission`` is the index of the mission it happened in and
    ``at_s`` the mission seconds into it.

    ``alerts`` are the server's alerts (``GET /api/events``, severity warning or critical)
    from the injection until ``alert_window_s`` mission seconds after its end that report
    this fault (:data:`coopsar.demo.witness.FAULT_ALERTS`: ``mission_restored`` for a
    server restart, ``link_down``/``link_silent``/``uav_dropped`` of the UAV for a link
    outage or a killed agent).
    ``recovered`` says what came back (server restart: the missions it resumed, the map's
    point count before and after, the scans it rebuilt from disk; link outage: when the
    link was up again).
    """

    kind: str
    target: str
    mission: int
    planned: str
    injected: bool = False
    start_wall: float | None = None
    end_wall: float | None = None
    at_s: float | None = None
    duration_s: float | None = None
    recovered: dict[str, Any] = field(default_factory=dict)
    alerts: list[dict[str, Any]] = field(default_factory=list)


@dataclass
class Death:
    """A child process that exited when nobody killed it (reported, not fatal unless it is the server)."""

    name: str
    code: int | None
    mission: int | None
    wall: float
    log_tail: str = ""


@dataclass
class EditRecord:
    """A waypoint-graph edit made between missions through the operator REST API."""

    before_mission: int
    request: str
    status: int
    summary: str
    nodes_before: int
    nodes_after: int


@dataclass
class MissionFigures:
    """One mission's outcome.

    ``duration_s`` is the server's mission clock (wall time times the speed factor);
    ``vehicle_time_s`` the longest UAV's vehicle time, which stays true when a loaded
    machine makes the simulators run slower than the speed factor asks.
    ``tasks_done_s`` is the mission clock at the last task done; for mapping, the moment
    the last node was scanned and the map complete, before the return home and landing.
    """

    mission_id: str
    kind: str
    state: str
    duration_s: float | None
    tasks_done: int
    tasks_total: int
    conflicts_detected: int
    conflicts_unresolved: int
    collisions: int
    map_points: int | None
    uavs: list[UavFigures] = field(default_factory=list)
    landings: list[Landing] = field(default_factory=list)
    final_landing_gap_s: float | None = None
    deliveries: int | None = None
    vehicle_time_s: float | None = None
    tasks_done_s: float | None = None
    index: int = 0
    tasks_done_twice: list[str] = field(default_factory=list)
    scans: ScanFigures | None = None
    alerts: list[dict[str, Any]] = field(default_factory=list)

    @property
    def completed(self) -> bool:
        return self.state == "completed"


@dataclass
class DemoReport:
    """Everything ``coopsar demo`` measured."""

    scenario: str
    uavs: int
    speed: float
    policy: str
    missions: list[MissionFigures] = field(default_factory=list)
    total_time_s: float = 0.0
    ok: bool = False
    problems: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    run_dir: str = ""
    url: str = ""
    failure: str | None = None
    faults: list[FaultRecord] = field(default_factory=list)
    deaths: list[Death] = field(default_factory=list)
    edits: list[EditRecord] = field(default_factory=list)
    scans_by_uav: dict[str, dict[str, Any]] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def _fmt(v: float | None, nd: int = 1) -> str:
    return "-" if v is None else f"{v:.{nd}f}"


def format_report(r: DemoReport) -> str:
    """The report as plain-text tables."""
    lines = [
        f"coopsar demo: scenario {r.scenario}, {r.uavs} UAV(s), speed x{r.speed:g}, policy {r.policy}",
        "",
    ]
    for m in r.missions:
        lines.append(
            f"mission {m.mission_id} ({m.kind}): {m.state}, {m.tasks_done}/{m.tasks_total} tasks, "
            f"time {_fmt(m.duration_s)} s (vehicle {_fmt(m.vehicle_time_s)} s, "
            f"last task done at {_fmt(m.tasks_done_s)} s), "
            f"conflicts {m.conflicts_detected} found / {m.conflicts_unresolved} unresolved, collisions {m.collisions}"
            + (f", map {m.map_points} points" if m.map_points is not None else "")
        )
        if m.scans is not None:
            sc = m.scans
            lines.append(
                f"  scans: sent {_n(sc.sent)}, acknowledged {_n(sc.acked)}, stored {_n(sc.stored)}, "
                f"in the map {_n(sc.in_map)}; tasks done twice: {', '.join(m.tasks_done_twice) or 'none'}"
            )
        lines.append(
            f"  {'uav':<8} {'tasks':>5} {'graph m':>8} {'flown m':>8} {'time s':>7} {'coll':>4} {'policy':>6}"
            "  task list"
        )
        for u in m.uavs:
            note = f"  (dropped: {u.dropped})" if u.dropped else ""
            lines.append(
                f"  {u.uav:<8} {len(u.tasks):>5} {u.graph_distance_m:>8.1f} {u.flown_distance_m:>8.1f} "
                f"{u.time_s:>7.1f} {u.collisions:>4} {_fmt(u.policy_share, 2):>6}  {', '.join(u.tasks)}{note}"
            )
        if m.kind == "delivery":
            lines.append(f"  deliveries: {m.deliveries}; landings (mission time, s):")
            for ld in m.landings:
                lines.append(
                    f"    {ld.t_s:8.2f}  {ld.uav:<8} at {ld.node}{'  (synchronised)' if ld.synchronised else ''}"
                )
            lines.append(f"  final two landings {_fmt(m.final_landing_gap_s, 2)} s apart")
        lines.append("")
    lines.extend(_fault_lines(r))
    for uav, sc in r.scans_by_uav.items():
        lines.append(
            f"{uav} over the run: scans sent {_n(sc['sent'])}, acknowledged {_n(sc['acked'])}, in the maps "
            f"{_n(sc['in_maps'])} (+{_n(sc['duplicates'])} duplicates), lost {_n(sc['lost'])}"
            f"{'' if sc['exact'] else ' (agent killed: from its last trace)'}"
        )
    lines.append(f"total time {r.total_time_s:.1f} s; result: {'OK' if r.ok else 'FAILED'}")
    if r.failure:
        lines.append(f"  failure: {r.failure}")
    for p in r.problems:
        lines.append(f"  problem: {p}")
    for n in r.notes:
        lines.append(f"  note: {n}")
    if r.run_dir:
        lines.append(f"logs: {r.run_dir}")
    return "\n".join(lines)


def _n(v: int | None) -> str:
    return "n/a" if v is None else str(v)


def _fault_lines(r: DemoReport) -> list[str]:
    """Faults, unexpected deaths and graph edits, one line each."""
    out = []
    for f in r.faults:
        if not f.injected:
            out.append(f"fault {f.kind} {f.target}: NOT injected (due {f.planned})")
            continue
        rec = ", ".join(f"{k} {v}" for k, v in f.recovered.items())
        kinds = sorted({a["kind"] for a in f.alerts})
        out.append(
            f"fault {f.kind} {f.target}: at {_fmt(f.at_s)} s of mission {f.mission}, lasted {_fmt(f.duration_s)} s"
            f"{'; ' + rec if rec else ''}; {len(f.alerts)} alert(s){' (' + ', '.join(kinds) + ')' if kinds else ''}"
        )
    for d in r.deaths:
        out.append(f"unexpected exit: {d.name} (code {d.code}) during mission {d.mission}")
    for e in r.edits:
        out.append(
            f"graph edit before mission {e.before_mission}: {e.request} -> {e.status} {e.summary} "
            f"({e.nodes_before} -> {e.nodes_after} nodes)"
        )
    if out:
        out.append("")
    return out
