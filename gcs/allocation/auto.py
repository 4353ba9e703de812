"""The ``auto`` allocator: the anytime planner behind the :class:`~gcs.allocation.base.Allocator` interface.

When it needs a plan (the first epoch; a UAV joined or left; an asking UAV's next task was
taken; a free task is in nobody's route, e.g. one released by a dropped UAV) it sends the
remaining problem to the planner worker (:mod:`gcs.allocation.planner`) with its deadline
(default :data:`DEFAULT_DEADLINE_S`) and follows the best plan that came back: each asking
UAV gets the next task of its route. In between, decisions are instant (no planning).

A new plan replaces only what nobody is committed to: tasks held by UAVs in flight and
tasks already visited are outside the problem (:meth:`PlanProblem.from_state` keeps the
free tasks only), so a UAV flying to its task keeps it.

Fallback: when the worker died, overran or is still starting, the last plan is kept if it
still covers every free task, else the worker's first GAT decision is used if it came, else
the bundle auction runs in-process (milliseconds); each such case is recorded in
:attr:`AutoAllocator.events` (``planner_fallback`` with the status and reason) for the
server to publish. Every decision records which method produced it
(:attr:`AllocationResult.methods`).

:meth:`AutoAllocator.allocate` waits for the worker on the calling thread (the CPU work is
in the worker, but the caller is blocked until the deadline); :meth:`AutoAllocator.decide_async`
awaits it without blocking an event loop.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gcs.allocation.anytime import PlanProblem
from gcs.allocation.base import IDLE, AllocationState, Assignment
from gcs.allocation.planner import Planner, PlanOutcome, shared_planner

DEFAULT_DEADLINE_S = 1.0
"""Planning deadline of ``auto``, seconds (``auto@SECONDS`` in the registry picks another)."""


@dataclass(frozen=True)
class AllocationResult:
    """A decision and where it came from.

    Attributes:
        assignment: the task of each UAV row (``IDLE`` for none), as ``allocate`` returns.
        methods: per UAV row, the method whose plan gave its task (None: no task given),
            e.g. ``exact``, ``gat+ls``, ``ortools(c=1,lambda=1.0)``, ``fallback:last-plan``.
        planned: True when this decision asked the planner for a new plan.
        fallback: the reason when the planner could not deliver a plan (None otherwise).
    """

    assignment: Assignment
    methods: tuple[str | None, ...]
    planned: bool = False
    fallback: str | None = None


@dataclass
class _Plan:
    queues: list[list[int]]
    method: str
    uav_ids: tuple[str, ...] = field(default=())


class AutoAllocator:
    """Anytime planning with a deadline; see the module docstring.

    Args:
        deadline_s: planning budget per plan, seconds.
        planner: the worker client (default: the process-wide :func:`shared_planner`).
        start: start the worker now (it loads the GAT in the background).
    """

    name = "auto"

    def __init__(self, deadline_s: float = DEFAULT_DEADLINE_S, planner: Planner | None = None, start: bool = True):
        if not (isinstance(deadline_s, int | float) and deadline_s > 0):
            raise ValueError(f"auto allocator deadline_s must be a positive number of seconds, got {deadline_s!r}")
        self.deadline_s = float(deadline_s)
        self.planner = planner or shared_planner()
        if start:
            self.planner.start(wait_s=0.0)
        self._plan: _Plan | None = None
        self.last: AllocationResult | None = None
        self.last_outcome: PlanOutcome | None = None
        self.events: list[dict[str, object]] = []
        self.plans: list[tuple[str, str]] = []  # (method, status) of every plan asked for since reset
        self.first_plans_s: list[float] = []  # worker's time to its first complete plan, per plan

    def reset(self) -> None:
        self._plan = None
        self.last = None
        self.plans = []
        self.first_plans_s = []

    def drain_events(self) -> list[dict[str, object]]:
        """The fallback events since the last call (for the server to publish)."""
        out, self.events = self.events, []
        return out

    # -- deciding --------------------------------------------------------------------------

    def allocate(self, state: AllocationState) -> Assignment:
        return self.decide(state).assignment

    def decide(self, state: AllocationState) -> AllocationResult:
        """Like :meth:`allocate`, with the method that produced each task."""
        if not self._needs_plan(state):
            return self._hand_out(state, planned=False)
        problem, free = PlanProblem.from_state(state)
        outcome = self.planner.plan_sync(problem, self.deadline_s)
        return self._adopt(state, free, outcome)

    async def decide_async(self, state: AllocationState) -> AllocationResult:
        """:meth:`decide` for an event loop: the wait for the worker runs in a thread."""
        if not self._needs_plan(state):
            return self._hand_out(state, planned=False)
        problem, free = PlanProblem.from_state(state)
        outcome = await self.planner.plan(problem, self.deadline_s)
        return self._adopt(state, free, outcome)

    def _needs_plan(self, state: AllocationState) -> bool:
        free = state.available()
        if not free.any() or not state.needs.any():
            return False
        p = self._plan
        if p is None or len(p.queues) != state.n_uavs or (p.uav_ids and p.uav_ids != state.uav_ids):
            return True
        for u in np.flatnonzero(state.needs):
            q = p.queues[u]
            if q and not free[q[0]]:
                return True
        queued = {k for q in p.queues for k in q}
        return not set(np.flatnonzero(free).tolist()) <= queued

    def _adopt(self, state: AllocationState, free: np.ndarray, outcome: PlanOutcome) -> AllocationResult:
        self.last_outcome = outcome
        reason = None
        self.plans.append((outcome.plan.method if outcome.plan else "fallback", outcome.status))
        if outcome.plan is not None and outcome.plan.history:
            self.first_plans_s.append(outcome.plan.history[0][0])
        if outcome.plan is not None:
            queues = [[int(free[k]) for k in r] for r in outcome.plan.routes]
            self._plan = _Plan(queues, outcome.plan.method, state.uav_ids)
        else:
            reason = outcome.reason or outcome.status
            self._plan = self._fallback(state, free, outcome)
            self.events.append(
                {"kind": "planner_fallback", "status": outcome.status, "reason": reason, "used": self._plan.method}
            )
        return self._hand_out(state, planned=True, fallback=reason)

    def _fallback(self, state: AllocationState, free: np.ndarray, outcome: PlanOutcome) -> _Plan:
        avail = state.available()
        old = self._plan
        if old is not None and len(old.queues) == state.n_uavs:
            queues = [[k for k in q if avail[k]] for q in old.queues]
            if set(np.flatnonzero(avail).tolist()) <= {k for q in queues for k in q}:
                return _Plan(queues, "fallback:last-plan", state.uav_ids)
        if outcome.first is not None:
            return _Plan([[int(free[k]) for k in r] for r in outcome.first.routes], "fallback:gat", state.uav_ids)
        from gcs.allocation.auction import AuctionAllocator

        return _Plan(AuctionAllocator().bundles(state), "fallback:auction-bundles", state.uav_ids)

    def _hand_out(self, state: AllocationState, planned: bool, fallback: str | None = None) -> AllocationResult:
        out = np.full(state.n_uavs, IDLE, dtype=np.int64)
        methods: list[str | None] = [None] * state.n_uavs
        p = self._plan
        avail = state.available()
        if p is not None and len(p.queues) == state.n_uavs:
            for u in np.flatnonzero(state.needs):
                q = p.queues[u]
                while q and not avail[q[0]]:
                    q.pop(0)  # taken meanwhile (only after a fallback plan): skip it
                if q:
                    out[u] = q.pop(0)
                    avail[out[u]] = False
                    methods[u] = p.method
        self.last = AllocationResult(out, tuple(methods), planned, fallback)
        return self.last
