"""Missions: create with an allocator, start, pause, resume, abort, report, events, views."""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, HTTPException

from gcs.allocation.registry import DEFAULT, names
from web.auth import Operator, Viewer
from web.history import history
from web.preflight import preflight
from web.routes.deps import ERRORS, RuntimeDep, Since
from web.schemas import (
    AllocatorsOut,
    BlockedEdgeOut,
    EventOut,
    MissionIn,
    MissionOut,
    MissionRecordOut,
    MissionReport,
    PreflightOut,
    ReassignIn,
    ReassignOut,
    ViewOut,
)

router = APIRouter(prefix="/api", tags=["missions"], responses=ERRORS)
NOT_FOUND = {404: {"description": "No such mission"}}


@router.get("/allocators", response_model=AllocatorsOut)
async def allocators(rt: RuntimeDep, _: Viewer) -> AllocatorsOut:
    """Allocation methods a mission can use, and the server's default (``auto``: the anytime planner, 1 s)."""
    return AllocatorsOut(names=names(), default=rt.settings.default_allocator or DEFAULT)


@router.get("/missions", response_model=list[MissionOut])
async def list_missions(rt: RuntimeDep, _: Viewer) -> list[MissionOut]:
    """Missions created since this server started or resumed from the store."""
    return [MissionOut(**m.snapshot()) for m in rt.missions.values()]


@router.get("/missions/history", response_model=list[MissionRecordOut])
async def list_history(rt: RuntimeDep, _: Viewer) -> list[MissionRecordOut]:
    """Every mission in the store, oldest first, including those of earlier runs (read from the
    store, not from memory), with progress, whether it has a map, and where its report is."""
    return [MissionRecordOut(**m) for m in history(rt)]


@router.post("/missions", response_model=MissionOut, status_code=201, responses={404: {}, 422: {}})
async def create(body: MissionIn, rt: RuntimeDep, _: Operator) -> MissionOut:
    """Create a draft mission from the scenario's mission ``mission`` with an allocator."""
    try:
        m = rt.create_mission(body.mission, body.allocator)
    except ValueError as exc:
        raise HTTPException(422, str(exc)) from None
    return MissionOut(**m.snapshot())


@router.get("/missions/{mission_id}", response_model=MissionOut, responses=NOT_FOUND)
async def get_mission(mission_id: str, rt: RuntimeDep, _: Viewer) -> MissionOut:
    """A mission's state: tasks, UAV standings, progress (also of missions of earlier runs)."""
    return MissionOut(**rt.any_mission(mission_id).snapshot())


@router.post(
    "/missions/{mission_id}/{action}",
    response_model=MissionOut,
    responses={**NOT_FOUND, 409: {"description": "Not allowed in the mission's state"}},
)
async def act(
    mission_id: str, action: Literal["start", "pause", "resume", "abort"], rt: RuntimeDep, _: Operator
) -> MissionOut:
    """Move a mission through its lifecycle (every move is an event)."""
    m = rt.mission_action(mission_id, action)
    await m.staging_settled()  # a start hands its assignments out over loop steps: answer after them
    return MissionOut(**m.snapshot())


@router.get("/missions/{mission_id}/blocked", response_model=list[BlockedEdgeOut], responses=NOT_FOUND)
async def blocked_edges(mission_id: str, rt: RuntimeDep, _: Viewer) -> list[BlockedEdgeOut]:
    """Edges the mission's UAVs reported blocked (planning avoids them for UAVs of that radius or larger)."""
    return [BlockedEdgeOut(**mk.to_dict()) for mk in rt.mission(mission_id).blocked.marks.values()]


@router.delete(
    "/missions/{mission_id}/blocked",
    response_model=list[BlockedEdgeOut],
    responses={**NOT_FOUND, 422: {"description": "Only one end of the edge given"}},
)
async def clear_blocked(
    mission_id: str, rt: RuntimeDep, _: Operator, a: str | None = None, b: str | None = None, reason: str = ""
) -> list[BlockedEdgeOut]:
    """Clear the blocked mark of edge ``a``-``b`` (both omitted: every mark); returns what was cleared."""
    try:
        cleared = rt.clear_blocked(mission_id, a, b, reason)
    except ValueError as exc:
        raise HTTPException(422, str(exc)) from None
    return [BlockedEdgeOut(**mk) for mk in cleared]


@router.get("/missions/{mission_id}/report", response_model=MissionReport, responses=NOT_FOUND)
async def report(mission_id: str, rt: RuntimeDep, _: Viewer) -> MissionReport:
    """Who did what, how far, how long, and every conflict found (also after a restart)."""
    return MissionReport(**rt.any_mission(mission_id).report())


@router.get("/missions/{mission_id}/preflight", response_model=PreflightOut, responses=NOT_FOUND)
async def preflight_check(mission_id: str, rt: RuntimeDep, _: Viewer) -> PreflightOut:
    """Pre-start check: which UAVs are connected, where they are, implausible estimates, and
    why the mission would be refused (``start`` refuses with the same problems)."""
    return PreflightOut(**preflight(rt, rt.mission(mission_id)))


@router.post(
    "/missions/{mission_id}/tasks/{task_id}/reassign",
    response_model=ReassignOut,
    responses={**NOT_FOUND, 409: {"description": "Refused by the allocator's checks or conflict detection"}},
)
async def reassign(mission_id: str, task_id: str, body: ReassignIn, rt: RuntimeDep, role: Operator) -> ReassignOut:
    """Give a task to a chosen UAV; checked like an allocator's choice and conflict-resolved."""
    return ReassignOut(**rt.reassign(mission_id, task_id, body.uav, by=role))


@router.get("/missions/{mission_id}/events", response_model=list[EventOut], responses=NOT_FOUND)
async def mission_events(
    mission_id: str, rt: RuntimeDep, _: Viewer, since: Since = 0, limit: int = 1000, kind: str | None = None
) -> list[EventOut]:
    """The mission's stored events after sequence ``since``."""
    if mission_id not in rt.missions and mission_id not in {r.id for r in rt.store.missions()}:
        raise HTTPException(404, f"no mission {mission_id!r}")
    limit = max(1, min(limit, 10000))
    return [EventOut(**e.to_dict()) for e in rt.store.events(mission_id, since, limit, kind)]


@router.get("/missions/{mission_id}/views/{uav_id}", response_model=ViewOut, responses=NOT_FOUND)
async def graph_view(mission_id: str, uav_id: str, rt: RuntimeDep, _: Viewer) -> ViewOut:
    """The server's graph view for one UAV, as in the paper."""
    m = rt.mission(mission_id)
    if uav_id not in m.views:
        raise HTTPException(404, f"no UAV {uav_id!r} in mission {mission_id}")
    return ViewOut(**m.view(uav_id).to_dict())


@router.get("/events", response_model=list[EventOut])
async def events(
    rt: RuntimeDep, _: Viewer, since: Since = 0, limit: int = 1000, kind: str | None = None
) -> list[EventOut]:
    """All stored events after sequence ``since``."""
    limit = max(1, min(limit, 10000))
    return [EventOut(**e.to_dict()) for e in rt.store.events(None, since, limit, kind)]
