"""Search results: a mission's targets, and the operator's confirm/reject (:mod:`web.search`)."""

from __future__ import annotations

from typing import Any, Literal

from fastapi import APIRouter, HTTPException
from pydantic import BaseModel, Field

from web.auth import Operator, Viewer
from web.routes.deps import ERRORS, RuntimeDep
from web.runtime import Runtime

router = APIRouter(prefix="/api", tags=["targets"], responses=ERRORS)


class TargetOut(BaseModel):
    """One detected target: what, where, how sure, who saw it and when, and its review."""

    id: str
    kind: str
    pose: str | None = None
    position: list[float]
    confidence: float
    seen_by: list[str]
    on_final_map: bool
    first_seen: float = Field(description="mission clock time of the first detection, s")
    first_by: str
    last_seen: float
    status: Literal["detected", "confirmed", "rejected"]
    reviewed_by: str | None = None
    note: str = ""
    delivery: dict[str, Any] | None = Field(
        None, description="for a confirmed target: the graph node a delivery to it would use and the landing height"
    )


class ReviewIn(BaseModel):
    status: Literal["confirmed", "rejected"]
    note: str = Field("", max_length=500)


def _mission(rt: Runtime, mission_id: str) -> None:
    if mission_id not in rt.missions and mission_id not in {r.id for r in rt.store.missions()}:
        raise HTTPException(404, f"no mission {mission_id!r}")


@router.get("/missions/{mission_id}/targets", response_model=list[TargetOut], responses={404: {}})
async def list_targets(mission_id: str, rt: RuntimeDep, _: Viewer) -> list[TargetOut]:
    """The mission's targets, found live and on the final map, with the operator's reviews."""
    _mission(rt, mission_id)
    return [TargetOut(**t) for t in rt.search.targets(mission_id)]


@router.post("/missions/{mission_id}/targets/{target_id}/review", response_model=TargetOut, responses={404: {}})
async def review_target(mission_id: str, target_id: str, body: ReviewIn, rt: RuntimeDep, _: Operator) -> TargetOut:
    """Confirm or reject a detection (stored; a confirmed target is offered as a delivery point)."""
    _mission(rt, mission_id)
    try:
        return TargetOut(**rt.search.review(mission_id, target_id, body.status, "operator", body.note))
    except KeyError:
        raise HTTPException(404, f"no target {target_id!r} in mission {mission_id}") from None
