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
awaits it without blocking an event loop. A mission on the server splits the two halves
(:mod:`gcs.mission.planning`): :meth:`AutoAllocator.replan` plans and adopts off the loop
while UAVs keep flying, :meth:`AutoAllocator.follow` hands out the next task of each
route at once (skipping tasks committed meanwhile), :meth:`AutoAllocator.followable` says
which askers need not wait for the plan.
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
            e.g. ``exact``, ``auction+rr``, ``gat+rr``, ``fallback:last-plan``.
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
        stall_s: the worker sleeps this long before each plan (an overloaded worker: the
            tests of the deadline, the fallback and the event loop use it; 0 in service).
    """

    name = "auto"

    def __init__(
        self,
        deadline_s: float = DEFAULT_DEADLINE_S,
        planner: Planner | None = None,
        start: bool = True,
        stall_s: float = 0.0,
    ) -> None:
        if not (isinstance(deadline_s, int | float) and deadline_s > 0):
            raise ValueError(f"auto allocator deadline_s must be a positive number of seconds, got {deadline_s!r}")
        self.deadline_s = float(deadline_s)
        self.stall_s = float(stall_s)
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
        """Like :meth:`allocate`, with the method that produced each task (blocks until the plan comes)."""
        if not self.needs_plan(state):
            return self._hand_out(state, planned=False)
        problem, free = PlanProblem.from_state(state)
        outcome = self.planner.plan_sync(problem, self.deadline_s, self.stall_s)
        reason = self._adopt(state, free, outcome)
        return self._hand_out(state, planned=True, fallback=reason)

    async def decide_async(self, state: AllocationState) -> AllocationResult:
        """:meth:`decide` for an event loop: the wait for the worker runs in a thread."""
        if not self.needs_plan(state):
            return self._hand_out(state, planned=False)
        await self.replan(state)
        return self._hand_out(state, planned=True, fallback=self.last_outcome_reason())

    async def replan(self, state: AllocationState) -> PlanOutcome:
        """Plan the free tasks of ``state`` off the event loop and adopt the result; hand nothing out.

        The mission calls this while UAVs fly (see :mod:`gcs.mission.planning`) and then
        :meth:`follow` with the state at arrival: tasks committed meanwhile are skipped.
        """
        problem, free = PlanProblem.from_state(state)
        outcome = await self.planner.plan(problem, self.deadline_s, self.stall_s)
        self._adopt(state, free, outcome)
        return outcome

    def follow(self, state: AllocationState) -> AllocationResult:
        """Hand out the next task of each asker's route in the current plan; never plans."""
        return self._hand_out(state, planned=False)

    def followable(self, state: AllocationState) -> set[int]:
        """Rows of the asking UAVs whose route in the current plan still holds a free task."""
        avail = state.available()
        queues = self._queues(state)
        return {int(u) for u in np.flatnonzero(state.needs) if any(avail[k] for k in queues.get(int(u), ()))}

    def last_outcome_reason(self) -> str | None:
        """Why the last plan request fell back (None when it delivered a plan)."""
        o = self.last_outcome
        if o is None or o.plan is not None:
            return None
        return o.reason or o.status

    def needs_plan(self, state: AllocationState) -> bool:
        """Whether ``state`` needs a new plan: none yet, the team changed, an asker's route
        lost its next task, or a free task is in nobody's route."""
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

    def _queues(self, state: AllocationState) -> dict[int, list[int]]:
        """Row of ``state`` -> its route in the current plan (matched by UAV id when both have ids)."""
        p = self._plan
        if p is None:
            return {}
        if p.uav_ids and state.uav_ids:
            by_id = dict(zip(p.uav_ids, p.queues, strict=True))
            return {i: by_id[u] for i, u in enumerate(state.uav_ids) if u in by_id}
        if len(p.queues) != state.n_uavs:
            return {}
        return dict(enumerate(p.queues))

    def _adopt(self, state: AllocationState, free: np.ndarray, outcome: PlanOutcome) -> str | None:
        """Make the outcome the current plan (or the fallback plan); returns the fallback reason."""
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
        return reason

    def _fallback(self, state: AllocationState, free: np.ndarray, outcome: PlanOutcome) -> _Plan:
        avail = state.available()
        old = self._plan
        if old is not None:
            by_row = self._queues(state)
            queues = [[k for k in by_row.get(i, []) if avail[k]] for i in range(state.n_uavs)]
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
        queues = self._queues(state)
        if p is not None:
            for u in np.flatnonzero(state.needs):
                q = queues.get(int(u))
                while q and not avail[q[0]]:
                    q.pop(0)  # committed or done meanwhile (a fallback plan, or a plan that came late)
                if q:
                    out[u] = q.pop(0)
                    avail[out[u]] = False
                    methods[u] = p.method
        self.last = AllocationResult(out, tuple(methods), planned, fallback)
        return self.last
