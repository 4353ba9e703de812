"""UAVs: status (link, telemetry, MAVLink, mission phase), commands, and the emergency land-all."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException

from web.auth import Operator, Viewer
from web.routes.deps import ERRORS, RuntimeDep
from web.schemas import CommandIn, CommandOut, LandAllIn, LandAllOut, ReturnAllIn, ReturnAllOut, UavOut

router = APIRouter(prefix="/api", tags=["uavs"], responses=ERRORS)
CONFIRM = "LAND ALL"
RETURN_CONFIRM = "RETURN ALL"


@router.get("/uavs", response_model=list[UavOut])
async def list_uavs(rt: RuntimeDep, _: Viewer) -> list[UavOut]:
    """Every UAV of the scenario."""
    return [UavOut(**u) for u in rt.uav_status()]


@router.post("/uavs/land-all", response_model=LandAllOut, responses={422: {"description": "Not confirmed"}})
async def land_all(body: LandAllIn, rt: RuntimeDep, _: Operator) -> LandAllOut:
    """Emergency: land every UAV now (drone link and/or MAVLink) and abort the live mission."""
    if body.confirm != CONFIRM:
        raise HTTPException(422, f'land-all needs confirm="{CONFIRM}" (got {body.confirm!r})')
    return LandAllOut(**rt.land_all(body.reason, body.via))


@router.post("/uavs/return-all", response_model=ReturnAllOut, responses={422: {"description": "Not confirmed"}})
async def return_all(body: ReturnAllIn, rt: RuntimeDep, _: Operator) -> ReturnAllOut:
    """Send every connected UAV home (the live mission is paused so no new task goes out)."""
    if body.confirm != RETURN_CONFIRM:
        raise HTTPException(422, f'return-all needs confirm="{RETURN_CONFIRM}" (got {body.confirm!r})')
    return ReturnAllOut(**rt.return_all(body.reason))


@router.get("/uavs/{uav_id}", response_model=UavOut, responses={404: {}})
async def get_uav(uav_id: str, rt: RuntimeDep, _: Viewer) -> UavOut:
    """One UAV's link, telemetry, MAVLink state and mission standing."""
    for u in rt.uav_status():
        if u["id"] == uav_id:
            return UavOut(**u)
    raise HTTPException(404, f"no UAV {uav_id!r}")


@router.post("/uavs/{uav_id}/command", response_model=CommandOut, responses={404: {}, 409: {}})
async def command(uav_id: str, body: CommandIn, rt: RuntimeDep, _: Operator) -> CommandOut:
    """hold, resume, land, return_home or abort one UAV over its drone link and/or MAVLink."""
    return CommandOut(**rt.command_uav(uav_id, body.command, body.via, body.reason))
