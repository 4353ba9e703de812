"""Health, identity and the ground MAVLink endpoint."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException

from coopsar import protocol as proto
from web.auth import Operator, Viewer
from web.routes.deps import ERRORS, RuntimeDep
from web.schemas import Health, MavlinkCommandIn, MavlinkCommandOut, MavlinkOut, WhoAmI

router = APIRouter(prefix="/api", responses=ERRORS)


@router.get("/health", response_model=Health, tags=["system"])
async def health(rt: RuntimeDep, _: Viewer) -> Health:
    """Server status at a glance."""
    return Health(
        scenario=rt.scenario.name,
        active_mission=rt.active.id if rt.active else None,
        uavs_connected=len(rt.links),
        mavlink_port=rt.mavlink.port if rt.mavlink else None,
        protocol_version=proto.PROTOCOL_VERSION,
    )


@router.get("/whoami", response_model=WhoAmI, tags=["system"])
async def whoami(role: Viewer) -> WhoAmI:
    """The role of the caller's token."""
    return WhoAmI(role=role)


@router.get("/stats", response_model=dict[str, Any], tags=["system"])
async def stats(rt: RuntimeDep, _: Viewer) -> dict[str, Any]:
    """Drone-link counters and per-message-type handling times (mean and max, ms)."""
    return rt.stats()


@router.get("/mavlink", response_model=MavlinkOut, tags=["mavlink"])
async def mavlink_status(rt: RuntimeDep, _: Viewer) -> MavlinkOut:
    """Vehicles heard on the ground MAVLink port."""
    gs = rt.mavlink
    if gs is None:
        return MavlinkOut(port=None, signing=False, rejected=0, vehicles=[])
    return MavlinkOut(port=gs.port, signing=gs.key is not None, rejected=gs.rejected, vehicles=gs.snapshot())


@router.post("/mavlink/command", response_model=MavlinkCommandOut, tags=["mavlink"], responses={404: {}, 409: {}})
async def mavlink_command(body: MavlinkCommandIn, rt: RuntimeDep, _: Operator) -> MavlinkCommandOut:
    """Send hold, land or RTL over MAVLink to one vehicle or all (independent of the drone link)."""
    if rt.mavlink is None:
        raise HTTPException(409, "the MAVLink listener is not running")
    try:
        sent = rt.mavlink.command(body.command, body.sysid)
    except KeyError as exc:
        raise HTTPException(404, str(exc.args[0])) from None
    rt.bus.publish("mavlink_command", None, None, command=body.command, sysid=body.sysid, sent_to=sent)
    return MavlinkCommandOut(sent_to=sent)
