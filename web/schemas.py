"""Request and response bodies of the operator REST API (they make the OpenAPI schema complete)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, Strict, field_validator

Coord = Annotated[float, Strict()]
"""A coordinate: a JSON number, never a coerced ``false`` or ``"1"`` (the schema says number)."""
Vec3 = tuple[Coord, Coord, Coord]
NodeKind = Literal["task", "waypoint", "home", "delivery"]


class _In(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class Problem(BaseModel):
    """One validation problem: where (JSON path) and what."""

    path: str
    message: str


class ErrorOut(BaseModel):
    """Every refusal: a one-line reason, plus validation problems when there are any."""

    detail: str
    problems: list[Problem] = Field(default_factory=list)


class WhoAmI(BaseModel):
    role: Literal["viewer", "operator"]


class Health(BaseModel):
    status: Literal["ok"] = "ok"
    scenario: str
    active_mission: str | None
    uavs_connected: int
    mavlink_port: int | None
    protocol_version: int


class ScenarioFile(BaseModel):
    name: str
    path: str
    current: bool


class ScenarioOut(BaseModel):
    """The current scenario (as its file would hold it) and where it lives."""

    path: str
    dirty: bool
    scenario: dict[str, Any]


class GraphNode(BaseModel):
    id: str
    kind: NodeKind
    position: Vec3


class GraphEdge(BaseModel):
    a: str
    b: str
    length: float


class GraphOut(BaseModel):
    """The waypoint graph as the planner sees it (explicit or line-of-sight edges)."""

    nodes: list[GraphNode]
    edges: list[GraphEdge]
    explicit_edges: bool
    clearance: float


class EditIn(_In):
    """One graph edit in the editor's JSON form (``op`` plus its fields)."""

    op: Literal["add_node", "move_node", "delete_node", "connect", "disconnect", "set_kind"]
    node_id: str | None = None
    position: Vec3 | None = None
    kind: NodeKind | None = None
    a: str | None = None
    b: str | None = None


class NodeIn(_In):
    position: Vec3
    kind: NodeKind = "waypoint"
    id: str | None = Field(None, min_length=1, max_length=64)


class NodePatch(_In):
    position: Vec3 | None = None
    kind: NodeKind | None = None


class EdgeIn(_In):
    a: str
    b: str


class EditOut(BaseModel):
    summary: str
    node_id: str | None
    graph: GraphOut


_FILE_NAME_BYTES = 200
"""Longest scenario file name accepted, in UTF-8 bytes (file systems stop at 255)."""


def _file_name(v: str | None) -> str | None:
    if v is not None and len(v.encode("utf-8")) > _FILE_NAME_BYTES:
        raise ValueError(f"file name is {len(v.encode('utf-8'))} bytes in UTF-8; at most {_FILE_NAME_BYTES}")
    return v


class SaveIn(_In):
    name: str | None = Field(None, description="File name beside the current one; omit to overwrite it.")

    _name = field_validator("name")(_file_name)


class SaveOut(BaseModel):
    path: str


class LoadIn(_In):
    name: str = Field(description="Scenario file name in the scenario folder.")

    _name = field_validator("name")(_file_name)


class AllocatorsOut(BaseModel):
    names: list[str]
    default: str


class MissionIn(_In):
    mission: str = Field(description="Mission id inside the scenario (e.g. 'mapping', 'delivery').")
    allocator: str | None = Field(None, description="Allocator method; default from the server settings (auto).")


class MissionTask(BaseModel):
    id: str
    node: str
    status: Literal["pending", "assigned", "done"]
    uav: str | None
    sync: bool


class MissionUav(BaseModel):
    id: str
    node: str
    phase: str
    active: bool
    online: bool
    travelled: float
    assignment_id: int | None
    drop_reason: str
    method: str | None = Field(
        None, description="What chose the UAV's current (else last) task: planner stage, baseline or override."
    )


class MissionOut(BaseModel):
    """A mission's live state."""

    id: str
    kind: str
    name: str
    state: Literal["draft", "running", "paused", "completed", "aborted"]
    allocator: str
    requested_allocator: str
    tasks: list[MissionTask]
    uavs: list[MissionUav]
    done: int
    total: int
    planning: bool = Field(False, description="A plan is being computed off the event loop (auto).")


class MissionReport(MissionOut):
    """Live or final report: per-UAV work, distances, conflicts, events."""

    per_uav: dict[str, dict[str, Any]]
    event_counts: dict[str, int]
    conflicts_detected: int
    conflicts_unresolved: int
    duration_s: float | None
    tasks_done_s: float | None = Field(
        None, description="Mission start to the last task done (mapping: the map is complete); null until then."
    )
    total_travelled_m: float
    makespan_m: float
    methods: dict[str, int] = Field(
        default_factory=dict,
        description="Completed task assignments per method that chose them (exact, gat+rr, greedy, override...).",
    )
    cost_model: str = Field("distance", description="The mission's cost model: distance (metres) or time (seconds).")


class MissionRecordOut(BaseModel):
    """A stored mission not loaded in memory (finished before this server started)."""

    id: str
    kind: str
    name: str
    state: str
    allocator: str
    created: float
    updated: float
    done: int = Field(0, description="Tasks done (from the store).")
    total: int = Field(0, description="Tasks of the mission (from the store).")
    has_map: bool = Field(False, description="A merged map is stored, or its scans are.")
    report: str = Field("", description="Path of the mission's report.")


class ViewOut(BaseModel):
    """The server's graph view for one UAV (see gcs.mission.views)."""

    uav_id: str
    version: int
    status: dict[str, Literal["free", "mine", "claimed", "visited", "locked"]]
    holder: dict[str, str]


class EventOut(BaseModel):
    seq: int
    t: float
    kind: str
    mission_id: str | None
    uav_id: str | None
    data: dict[str, Any]
    severity: Literal["info", "warning", "critical"] = Field(
        "info", description="warning and critical events are alerts for the operator"
    )


class BlockedEdgeOut(BaseModel):
    """An edge marked blocked in a mission: for UAVs of ``radius`` or larger."""

    a: str
    b: str
    radius: float
    uav_id: str
    t: float
    reason: str


class UavOut(BaseModel):
    """A UAV: its link, latest telemetry (drone link and MAVLink) and mission standing."""

    id: str
    connected: bool
    link: dict[str, Any] | None
    offline_since: float | None
    telemetry: dict[str, Any] | None
    telemetry_age_s: float | None
    mavlink: dict[str, Any] | None
    held: bool = Field(False, description="Told to hold by an operator and not resumed since.")
    alert: UavLevelOut | None = Field(None, description="Worst open problem of this UAV and the reasons.")
    mission: dict[str, Any] | None


class CommandIn(_In):
    command: Literal["hold", "resume", "land", "return_home", "abort"]
    via: Literal["link", "mavlink", "both"] = "link"
    reason: str = Field("operator command", max_length=200)


class CommandOut(BaseModel):
    uav_id: str
    command: str
    link: bool
    mavlink: bool


class LandAllIn(_In):
    """Emergency landing of every UAV. ``confirm`` must be exactly ``"LAND ALL"``."""

    confirm: str = Field(description='Type "LAND ALL" to confirm.')
    via: Literal["link", "mavlink", "both"] = "both"
    reason: str = Field("emergency land-all by operator", max_length=200)


class LandAllOut(BaseModel):
    issued_at: float
    link: list[str]
    mavlink: list[int]


class MapInfo(BaseModel):
    """A mission's map: live per-UAV ingest figures and, once merged, the merge record."""

    mission_id: str
    uavs: dict[str, dict[str, Any]]
    points: int
    download: str
    merged: dict[str, Any] | None = None
    error: str | None = None
    files: dict[str, str] = Field(
        default_factory=dict,
        description="Stored map files (merged.ply, merged.pcd, <uav>.ply, <uav>.pcd) -> download path.",
    )


class MavlinkOut(BaseModel):
    port: int | None
    signing: bool
    rejected: int
    vehicles: list[dict[str, Any]]


class MavlinkCommandIn(_In):
    command: Literal["hold", "land", "rtl"]
    sysid: int | None = Field(None, ge=1, le=255, description="One vehicle; omit for all.")


class MavlinkCommandOut(BaseModel):
    sent_to: list[int]


# ---------------------------------------------------------------- alerts, pre-start checks, controls
class AlertOut(BaseModel):
    """A warning or critical event, the UAV it concerns, and whether an operator acknowledged it."""

    seq: int
    t: float
    kind: str
    severity: Literal["warning", "critical"]
    mission_id: str | None
    uav_id: str | None
    data: dict[str, Any]
    open: bool
    acked_at: float | None
    acked_by: str | None
    ack_note: str | None


class AckIn(_In):
    note: str = Field("", max_length=500, description="Why it is acknowledged (kept with the ack).")


class UavLevelOut(BaseModel):
    """How a UAV's card should look: its worst open problem and every reason."""

    level: Literal["ok", "warning", "critical"]
    reasons: list[str]


class PreflightUav(BaseModel):
    id: str
    connected: bool
    position: Vec3 | None = Field(None, description="Last reported position, world frame, metres.")
    altitude_m: float | None = Field(None, description="Height above the arena floor, metres.")
    node: str | None = Field(None, description="Graph node the mission would plan it from.")
    implausible: str | None = Field(None, description="Why its position estimate is not believable, if it is not.")
    telemetry_age_s: float | None


class PreflightOut(BaseModel):
    """Pre-start check of a mission: which UAVs it would fly with and what stops it starting."""

    mission_id: str
    ok: bool
    needs: int = Field(description="Connected UAVs with a plausible estimate the mission needs.")
    uavs: list[PreflightUav]
    problems: list[str]


class ReassignIn(_In):
    uav: str = Field(min_length=1, max_length=64, description="UAV that should fly the task now.")


class ReassignOut(BaseModel):
    mission_id: str
    task: str
    uav: str
    previous: str | None
    assignment_id: int
    path: list[str]
    hold_s: float


class ReturnAllIn(_In):
    """Send every UAV home. ``confirm`` must be exactly ``"RETURN ALL"``."""

    confirm: str = Field(description='Type "RETURN ALL" to confirm.')
    reason: str = Field("operator: return all", max_length=200)


class ReturnAllOut(BaseModel):
    sent: list[str] = Field(description="UAVs told to return home.")
    unreachable: list[str] = Field(description="UAVs without a link, not told.")
    mission_paused: str | None = Field(None, description="The live mission paused so no new task goes out.")
