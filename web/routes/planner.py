"""The planner worker as a load probe: plan a random problem of a given size off the event loop.

``coopsar bench server --plan-every S --plan-size NxM`` calls it every ``S`` seconds to
measure what planning does to the drone links (their round trip while the worker plans).
It uses the server's own planner worker, the one missions on ``auto`` use, and awaits it
in a thread like a mission's plan round.
"""

from __future__ import annotations

import asyncio

from fastapi import APIRouter
from pydantic import BaseModel, ConfigDict, Field

from web.auth import Operator
from web.routes.deps import ERRORS
from web.schemas import _In

router = APIRouter(prefix="/api", tags=["system"], responses=ERRORS)


class PlanProbeIn(_In):
    # strict: a JSON ``false`` is not a 0 s wait, nor ``true`` one UAV (schemathesis ST201)
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)

    uavs: int = Field(5, ge=1, le=20, description="UAV rows of the random problem.")
    tasks: int = Field(50, ge=1, le=200, description="Tasks of the random problem.")
    deadline_s: float = Field(1.0, gt=0, le=5, description="Planning deadline, seconds.")
    seed: int = Field(0, ge=0, le=2**31 - 1, description="Seed of the random problem.")
    wait_ready_s: float = Field(0.0, ge=0, le=300, description="Wait this long for the worker to start first.")


class PlanProbeOut(BaseModel):
    status: str = Field(description="complete, deadline, overrun, died or not_ready (gcs.allocation.planner).")
    method: str | None = Field(description="Stage that produced the best plan (None: no complete plan).")
    makespan: float | None
    first_plan_ms: float | None = Field(description="Worker time to its first complete plan.")
    waited_s: float


@router.post("/planner/probe", response_model=PlanProbeOut)
async def planner_probe(body: PlanProbeIn, _: Operator) -> PlanProbeOut:
    """Plan a random ``uavs x tasks`` problem on the server's planner worker (a load probe)."""
    from gcs.allocation.planner import probe_problem, shared_planner

    planner = shared_planner()
    if body.wait_ready_s > 0:
        await asyncio.to_thread(planner.start, body.wait_ready_s)
    out = await planner.plan(probe_problem(body.uavs, body.tasks, body.seed), body.deadline_s)
    plan = out.plan
    first = plan.history[0][0] * 1000.0 if plan is not None and plan.history else None
    return PlanProbeOut(
        status=out.status,
        method=plan.method if plan is not None else None,
        makespan=round(float(plan.makespan), 4) if plan is not None else None,
        first_plan_ms=round(first, 2) if first is not None else None,
        waited_s=round(out.waited_s, 4),
    )
