"""Alerts: the warning and critical events, open or acknowledged, and acknowledging one."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException

from web.alerts import AlertNotFound, acknowledge, alerts, uav_levels
from web.auth import Operator, Viewer
from web.routes.deps import ERRORS, SQLITE_MAX_INT, RuntimeDep
from web.schemas import AckIn, AlertOut, UavLevelOut

router = APIRouter(prefix="/api", tags=["alerts"], responses=ERRORS)


@router.get("/alerts", response_model=list[AlertOut])
async def list_alerts(rt: RuntimeDep, _: Viewer, open: bool = False, limit: int = 200) -> list[AlertOut]:
    """Alerts, newest first (``open=true``: only those not acknowledged yet)."""
    return [AlertOut(**a.to_dict()) for a in alerts(rt, open_only=open, limit=max(1, min(limit, 2000)))]


@router.get("/alerts/uavs", response_model=dict[str, UavLevelOut])
async def uav_alert_levels(rt: RuntimeDep, _: Viewer) -> dict[str, UavLevelOut]:
    """Per UAV: the worst open problem (alerts, link age, battery) and every reason."""
    return {k: UavLevelOut(**v) for k, v in uav_levels(rt).items()}


@router.post("/alerts/{seq}/ack", response_model=AlertOut, responses={404: {"description": "No such alert"}})
async def ack(seq: int, body: AckIn, rt: RuntimeDep, role: Operator) -> AlertOut:
    """Acknowledge an alert (kept in the store; acknowledging twice keeps the first)."""
    if not 0 < seq <= SQLITE_MAX_INT:
        raise HTTPException(404, f"no alert with seq {seq}")
    try:
        return AlertOut(**acknowledge(rt, seq, role, body.note).to_dict())
    except AlertNotFound as exc:
        raise HTTPException(404, str(exc)) from None
