"""Plain records of a mission's state: what the store persists and a restart reloads.

They carry no behaviour beyond (de)serialisation, so a store implementation (the SQLite
default or a server database) only needs to keep these fields.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from enum import StrEnum
from typing import Any, Literal

TaskStatus = Literal["pending", "assigned", "done"]
AssignmentStatus = Literal["open", "done", "cancelled"]
UavPhase = Literal["idle", "assigned", "ready", "landing", "waiting", "returning", "finished", "dropped"]
Severity = Literal["info", "warning", "critical"]

SEVERITY: dict[str, Severity] = {
    # planning fallbacks: the mission goes on, but not as planned
    "allocator_fallback": "warning",
    "allocator_error": "warning",
    "planner_fallback": "warning",
    "allocator_override": "info",
    "conflict_unresolved": "warning",
    "sync_degraded": "warning",
    # UAVs and links
    "uav_dropped": "warning",
    "task_released": "info",
    "link_down": "warning",
    "link_silent": "warning",
    "tick_overrun": "warning",
    "autopilot_lost": "critical",
    "offboard_lost": "warning",
    "scan_buffer_overflow": "warning",
    "link_outbox_overflow": "warning",
    "link_overflow": "warning",
    "scan_refused": "warning",
    "scan_storage_failed": "critical",
    "scans_unreadable": "warning",
    "no_progress": "warning",
    "pose_out_of_arena": "critical",
    "uav_collision": "critical",
    "separation_standoff": "critical",
    "separation_override": "warning",
    "separation_stuck": "critical",
    # blocked edges
    "edge_blocked": "warning",
    "task_unreachable": "critical",
    "uav_failsafe": "warning",
    # the ground station itself (a mission restored means the server restarted under it)
    "mission_restored": "warning",
    "store_write_failed": "critical",
    "map_failed": "warning",
    "map_uav_unregistered": "warning",
    "mavlink_unavailable": "warning",
    "mavlink_rejected": "warning",
    "mavlink_unsigned": "warning",
    "land_all": "critical",
    # operator requests the server refused (the operator sees why)
    "start_refused": "warning",
    "reassign_refused": "warning",
}
"""Severity of each event kind that is not ``info``: the watchdogs' alerts and the fallbacks."""


def severity_of(kind: str) -> Severity:
    """The severity of an event kind (:data:`SEVERITY`, ``info`` when not listed)."""
    return SEVERITY.get(kind, "info")


class MissionState(StrEnum):
    """Lifecycle of a mission. Allowed moves are in :data:`TRANSITIONS`."""

    DRAFT = "draft"
    RUNNING = "running"
    PAUSED = "paused"
    COMPLETED = "completed"
    ABORTED = "aborted"


TRANSITIONS: dict[MissionState, frozenset[MissionState]] = {
    MissionState.DRAFT: frozenset({MissionState.RUNNING, MissionState.ABORTED}),
    MissionState.RUNNING: frozenset({MissionState.PAUSED, MissionState.COMPLETED, MissionState.ABORTED}),
    MissionState.PAUSED: frozenset({MissionState.RUNNING, MissionState.ABORTED}),
    MissionState.COMPLETED: frozenset(),
    MissionState.ABORTED: frozenset(),
}
"""State -> states it may move to. Completed and aborted are final."""


@dataclass
class MissionRecord:
    """Identity and lifecycle of one mission run.

    Attributes:
        id: server-wide mission id (``m0001``...).
        scenario_id: content hash of the scenario it runs on.
        name: the mission's id inside the scenario (``mapping``, ``delivery``).
        kind: ``mapping`` or ``delivery``.
        allocator: allocator method actually in use (after any fallback).
        state: lifecycle state.
        created: server clock at creation.
        updated: server clock at the last change.
        requested_allocator: what the operator asked for (differs after a fallback).
    """

    id: str
    scenario_id: str
    name: str
    kind: str
    allocator: str
    state: MissionState = MissionState.DRAFT
    created: float = 0.0
    updated: float = 0.0
    requested_allocator: str = ""


@dataclass
class TaskRecord:
    """One task of a mission: a node to visit (mapping) or one delivery (delivery).

    Attributes:
        id: unique within the mission (the node id for mapping, ``D1#2`` for deliveries).
        node: the graph node to reach.
        kind: ``task`` or ``delivery``.
        status: pending, assigned (held by ``uav``) or done.
        uav: holder while assigned; who completed it when done.
        assignment_id: the assignment that holds or completed it.
        sync: True for deliveries that must land at the same instant as their peers.
        land_duration_s: seconds landed at the node (deliveries).
        landing_height: world z when landed there (deliveries).
        done_at: server clock at completion.
        order: position in the mission's task list (stable allocator indexing).
    """

    id: str
    node: str
    kind: str = "task"
    status: TaskStatus = "pending"
    uav: str | None = None
    assignment_id: int | None = None
    sync: bool = False
    land_duration_s: float = 0.0
    landing_height: float | None = None
    done_at: float | None = None
    order: int = 0


@dataclass
class AssignmentRecord:
    """One command of a node path to a UAV.

    Attributes:
        id: mission-unique, increasing.
        uav: who flies it.
        task: task id, or None for a return.
        kind: ``task``, ``delivery``, ``return`` or ``final`` (the last return home).
        nodes: node path, ``nodes[0]`` where the UAV was.
        status: open until reached (or its action done), then done; cancelled on release.
        message: the protocol message sent, as JSON, for resending after a restart.
        created: server clock when issued.
        finished: server clock when done or cancelled.
        reached: nodes of the path reported reached so far.
        hold_s: take-off delay added by conflict resolution.
        rerouted: True when conflict resolution picked a longer path.
        method: what chose the task: the allocator's name (``greedy``, ``gat``...) or, for
            ``auto``, the planner stage whose plan it came from (``exact``, ``gat+rr``,
            ``fallback:last-plan``...); ``override:nearest`` when the
            mission replaced the allocator's choice; None for returns.
    """

    id: int
    uav: str
    task: str | None
    kind: str
    nodes: list[str]
    status: AssignmentStatus = "open"
    message: str = ""
    created: float = 0.0
    finished: float | None = None
    reached: list[str] = field(default_factory=list)
    hold_s: float = 0.0
    rerouted: bool = False
    method: str | None = None


@dataclass
class UavRecord:
    """A UAV's standing in a mission.

    Attributes:
        id: UAV id.
        node: node it is at, or last reached.
        phase: what it is doing (see :data:`UavPhase`).
        active: False once dropped (link lost, low battery) until it rejoins.
        travelled: metres flown in this mission (along reached nodes).
        assignment_id: its open assignment, if any.
        drop_reason: why it was dropped.
    """

    id: str
    node: str
    phase: UavPhase = "idle"
    active: bool = True
    travelled: float = 0.0
    assignment_id: int | None = None
    drop_reason: str = ""


@dataclass
class Event:
    """Something that happened, for the live dashboard feed and the mission log.

    Attributes:
        t: server clock, seconds since the epoch.
        kind: event name (``mission_state``, ``task_assigned``, ``conflict_detected``...).
        mission_id: mission it belongs to, if any.
        uav_id: UAV it concerns, if any.
        data: kind-specific details (JSON-serialisable).
        seq: store sequence number (0 until stored).
        severity: ``info``, ``warning`` or ``critical``; default (empty): the kind's
            (:func:`severity_of`), which is also what an event read back from the store gets.
    """

    t: float
    kind: str
    mission_id: str | None = None
    uav_id: str | None = None
    data: dict[str, Any] = field(default_factory=dict)
    seq: int = 0
    severity: str = ""

    def __post_init__(self) -> None:
        if not self.severity:
            self.severity = severity_of(self.kind)
        elif self.severity not in ("info", "warning", "critical"):
            raise ValueError(f"event severity must be info, warning or critical, got {self.severity!r}")

    def to_json(self) -> str:
        return json.dumps(asdict(self), default=str)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class TelemetrySummary:
    """Per-UAV telemetry digest kept by the server and flushed to the store now and then."""

    uav_id: str
    mission_id: str | None = None
    count: int = 0
    first_t: float | None = None
    last_t: float | None = None
    last_position: tuple[float, float, float] | None = None
    min_battery: float | None = None
    max_speed: float = 0.0
    distance: float = 0.0
    source: str = "link"
