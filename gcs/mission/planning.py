"""Planning off the event loop: how a mission uses an anytime allocator (``auto``) on the server.

A mission's handlers are synchronous and return the commands to send; the planner worker
needs up to its deadline (1 s by default) for a plan. Waiting for it inside a handler
would stall every drone link, so the wait is split in two (:class:`PlannedDispatch`, a
mixin of :class:`~gcs.mission.base.Mission`):

1. An asking UAV whose route in the current plan still holds a free task gets that task at
   once (no planning). When the allocator needs a new plan (none yet, the team changed, a
   free task is in nobody's route...), the mission starts a *plan round*: the remaining
   problem as it is now goes to the worker through :meth:`AutoAllocator.replan`, awaited in
   a task on the event loop (:attr:`PlanHooks.spawn`). The askers that cannot follow the
   current plan are *parked*: their request is answered when the round ends (the agent
   hovers, or waits on the ground, while its request is outstanding).
2. Meanwhile the loop runs: UAVs keep flying their committed legs, their ``reached`` and
   ``action_done`` reports are handled at once, and a UAV whose next task the old plan
   still gives gets it (it is committed from then on).
3. When the plan (or a fallback) arrives, the mission adopts it and answers the parked
   UAVs from it (:attr:`PlanHooks.deliver` runs that on the loop in a store transaction
   and sends the commands). Tasks committed or done while it was computed are skipped.

*Committed* means sent: a task is committed to a UAV once its assignment has gone out (the
task is ``assigned`` and held by that UAV; it flies to it). A plan never moves a committed
task: held and done tasks are outside the problem the worker sees (the UAV in flight is
placed at the node it flies to, with the leg counted), and a plan that comes back after
more tasks were committed has those skipped. Everything else - which UAV takes each
remaining task and in what order - is uncommitted, and each new plan replaces it whole.

Failures: when the worker died or overran, :class:`~gcs.allocation.auto.AutoAllocator`
falls back (the last plan if it still covers the free tasks, else the worker's first GAT
decision, else the in-process bundle auction) and the mission publishes the
``planner_fallback`` warning it recorded; an exception in the round itself is a
``planner_fallback`` too, and the parked UAVs are answered from whatever plan is left (or
the nearest free task). Every round ends with a ``plan_ready`` info event (method, status,
seconds waited, UAVs that waited).

Without hooks (a mission driven from tests or tools without an event loop), or with an
allocator that is not anytime, the allocator is called synchronously as before.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections import deque
from collections.abc import Callable, Coroutine
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np
from pydantic import BaseModel

from gcs.allocation.base import IDLE, AllocationState
from gcs.mission.records import MissionState, TaskRecord

if TYPE_CHECKING:
    from gcs.allocation.auto import AllocationResult
    from gcs.allocation.planner import PlanOutcome
    from gcs.mission.base import Mission

log = logging.getLogger(__name__)

Command = tuple[str, BaseModel]


@runtime_checkable
class AnytimeAllocator(Protocol):
    """An allocator that can plan off the event loop (:class:`~gcs.allocation.auto.AutoAllocator`)."""

    def needs_plan(self, state: AllocationState) -> bool: ...

    def followable(self, state: AllocationState) -> set[int]: ...

    def follow(self, state: AllocationState) -> AllocationResult: ...

    async def replan(self, state: AllocationState) -> PlanOutcome: ...

    def drain_events(self) -> list[dict[str, object]]: ...


STAGE_STEP_S = 0.005
"""Staged hand-out: the loop time one step may take (it hands out at least one assignment)."""

STAGE_MAX_S = 1.0
"""Staged hand-out: after this long, the rest go out in one step (see ``_run_staged``)."""


@dataclass(frozen=True)
class PlanHooks:
    """How a mission reaches the event loop (the server's :class:`~web.runtime.Runtime` provides them).

    Attributes:
        spawn: run a coroutine as a task on the running loop; returns False when there is
            no loop (the mission then plans synchronously).
        deliver: run a mission callback that returns commands (in the store transaction the
            handlers run in) and send them.
    """

    spawn: Callable[[Coroutine[Any, Any, None]], bool]
    deliver: Callable[[Callable[[], list[Command]]], None]
    stage: bool = False
    """Hand out a batch of assignments one per loop step (:meth:`PlannedDispatch._stage_assignments`)."""


def loop_spawn(coro: Coroutine[Any, Any, None], keep: set[asyncio.Task[None]]) -> bool:
    """:attr:`PlanHooks.spawn` for the running loop; ``keep`` holds the tasks until they end."""
    try:
        loop = asyncio.get_running_loop()
    except RuntimeError:
        coro.close()
        return False
    task = loop.create_task(coro, name="plan-round")
    keep.add(task)
    task.add_done_callback(keep.discard)
    return True


@dataclass
class PlanRound:
    """One plan being computed: when it was asked for and why."""

    started: float
    reason: str
    n_tasks: int


class PlannedDispatch:
    """Plan rounds off the event loop (mixed into :class:`~gcs.mission.base.Mission`; see the module docstring)."""

    plan_hooks: PlanHooks | None
    staged: deque[tuple[str, str, int | None, str | None]]
    """Assignments decided but not yet handed out (staged): (UAV, task, request id, method)."""
    _stage_done: asyncio.Event | None
    parked: dict[str, int | None]
    """UAVs waiting for the plan round -> the request id to answer."""
    plan_round: PlanRound | None
    rounds: int

    def _init_planning(self) -> None:
        self.plan_hooks = None
        self.staged = deque()
        self._stage_done = None
        self.parked = {}
        self.plan_round = None
        self.rounds = 0

    def attach_planning(self, hooks: PlanHooks | None) -> None:
        """Plan off the event loop through ``hooks`` from now on (None: synchronously)."""
        self.plan_hooks = hooks

    def _stage_assignments(self: Mission, assigns: list[tuple[str, TaskRecord, int | None, str | None]]) -> bool:
        """Hand out all but the first of ``assigns`` later, over event-loop steps (:meth:`_run_staged`).

        Why: each assignment resolves conflicts against every trajectory flying (a few ms
        at 20 UAVs), so a mission start (or a plan round's answer) handing out 20 at once
        held the loop for 100 ms and more, and every drone link waited. Staged, the links'
        frames are handled between two hand-outs. Each staged UAV is checked again when its
        turn comes: one that got a task meanwhile (it asked), went offline or was dropped
        is skipped; a task taken meanwhile sends it through :meth:`Mission._dispatch` again.

        Returns:
            True when the rest were staged (the caller hands out only the first), False
            when not (no hooks with ``stage``, one assignment, or no running loop).
        """
        hooks = self.plan_hooks
        if hooks is None or not hooks.stage or len(assigns) < 2:
            return False
        if self._stage_done is None or self._stage_done.is_set():
            done = asyncio.Event()
            if not hooks.spawn(self._run_staged(done)):
                return False
            self._stage_done = done
        self.staged.extend((u, t.id, r, m) for u, t, r, m in assigns[1:])
        return True

    async def _run_staged(self: Mission, done: asyncio.Event) -> None:
        """Hand out the staged assignments: per loop step, as many as fit :data:`STAGE_STEP_S`
        (at least one); once staging has taken :data:`STAGE_MAX_S`, all that are left.

        The cap matters on a saturated loop: a step then waits behind a long loop turn, and
        50 steps one UAV each would take the start tens of seconds (its HTTP answer too).
        """
        began = time.monotonic()
        try:
            while self.staged:
                await asyncio.sleep(0)
                hooks = self.plan_hooks
                if hooks is None:
                    break
                late = time.monotonic() - began > STAGE_MAX_S
                step_end = time.perf_counter() + STAGE_STEP_S
                while self.staged:
                    item = self.staged.popleft()
                    hooks.deliver(lambda item=item: self._hand_out_staged(*item))  # type: ignore[misc]
                    if not late and time.perf_counter() >= step_end:
                        break
        finally:
            self.staged.clear()
            done.set()

    def _hand_out_staged(
        self: Mission, uav_id: str, task_id: str, rid: int | None, method: str | None
    ) -> list[Command]:
        u = self.uavs.get(uav_id)
        if self.state != MissionState.RUNNING or u is None or not u.active or uav_id not in self.online:
            return []
        if self.current(uav_id) is not None:
            return []
        t = self.tasks.get(task_id)
        if t is None or t.status != "pending" or not self.eligible(t):
            return self._dispatch([uav_id], {uav_id: rid} if rid is not None else None)
        return self._assign(uav_id, t, rid, method)

    async def staging_settled(self) -> None:
        """Wait until every staged assignment is handed out (an operator's start answers after it)."""
        done = self._stage_done
        if done is not None:
            await done.wait()

    def _planning_allocator(self: Mission) -> AnytimeAllocator | None:
        if self.plan_hooks is None or not isinstance(self.allocator, AnytimeAllocator):
            return None
        return self.allocator

    def _follow_choice(self: Mission, state: AllocationState) -> tuple[np.ndarray, list[str | None]]:
        """The current plan's next task for each asker (never plans), checked."""
        alloc = self._planning_allocator()
        assert alloc is not None
        try:
            res = alloc.follow(state)
            out = np.asarray(res.assignment, dtype=np.int64).reshape(-1)
            methods = list(res.methods)
        except Exception as exc:
            log.exception("allocator %s failed to hand out its plan", self.record.allocator)
            self.emit("allocator_error", error=f"{type(exc).__name__}: {exc}")
            out, methods = np.full(state.n_uavs, IDLE, dtype=np.int64), [None] * state.n_uavs
        return self._checked_choice(state, out, methods), methods

    def _dispatch_planned(self: Mission, want: list[str], rid: dict[str, int]) -> list[Command]:
        """:meth:`Mission._dispatch` with an anytime allocator: follow the plan now, or park and plan."""
        alloc = self._planning_allocator()
        assert alloc is not None
        state, rows, tasks = self._allocation_state(want)
        if not state.available().any():
            none = np.full(len(rows), IDLE, dtype=np.int64)
            return self._hand_out_choice(state, rows, tasks, none, [None] * len(rows), want, rid)
        if self.plan_round is None and not alloc.needs_plan(state):
            choice, methods = self._follow_choice(state)
            return self._hand_out_choice(state, rows, tasks, choice, methods, want, rid)
        ok = alloc.followable(state)
        now = [u for i, u in enumerate(rows) if u in want and i in ok]
        wait = [u for u in want if u not in now]
        out: list[Command] = []
        if now:
            s2, rows2, tasks2 = self._allocation_state(now)
            choice, methods = self._follow_choice(s2)
            out += self._hand_out_choice(s2, rows2, tasks2, choice, methods, now, rid)
        wait = [u for u in wait if self.uavs[u].active and self.current(u) is None]
        if wait:
            s_w, rows_w, tasks_w = self._allocation_state(wait)
            if not s_w.available().any():  # the followers took the last free tasks: nothing to plan
                none = np.full(len(rows_w), IDLE, dtype=np.int64)
                return out + self._hand_out_choice(s_w, rows_w, tasks_w, none, [None] * len(rows_w), wait, rid)
        for u in wait:
            self.parked[u] = rid.get(u, self.parked.get(u))
        if self.plan_round is None and not self.request_plan("first plan" if not self.rounds else "plan out of date"):
            # no event loop after all (a tool driving the mission): plan here, blocking
            parked, self.parked = self.parked, {}
            ask = [u for u in parked if self.uavs[u].active and self.current(u) is None]
            if ask:
                s3, rows3, tasks3 = self._allocation_state(ask)
                choice, methods = self._allocate(s3)
                out += self._hand_out_choice(s3, rows3, tasks3, choice, methods, ask, rid)
        return out

    def request_plan(self: Mission, reason: str) -> bool:
        """Start a plan round for the remaining problem as it is now (off the loop).

        The mission calls it when an asker cannot follow the current plan; it may also be
        called to plan ahead (nobody waits; the plan is used by the next UAVs to ask).
        Nothing starts while a round is pending or when nothing is left to plan.

        Returns:
            False when the mission cannot plan off the loop (no anytime allocator, no hooks,
            no running event loop); True otherwise.
        """
        alloc = self._planning_allocator()
        if alloc is None or self.plan_hooks is None:
            return False
        if self.plan_round is not None:
            return True
        askers = [u for u in self.parked if self.uavs[u].active and self.current(u) is None]
        state, _rows, _tasks = self._allocation_state(askers)
        if not state.available().any():
            return True
        if not state.needs.any():  # plan ahead: the next UAVs to ask are those about to be free
            state = AllocationState(
                state.dist, state.visited, state.held, np.ones(state.n_uavs, bool), state.travelled,
                state.uav_ids, state.task_ids,
            )  # fmt: skip
        rnd = PlanRound(time.monotonic(), reason, int(state.available().sum()))
        self.plan_round = rnd
        if not self.plan_hooks.spawn(self._run_round(alloc, state, rnd)):
            self.plan_round = None
            return False
        self.rounds += 1
        return True

    async def _run_round(self: Mission, alloc: AnytimeAllocator, state: AllocationState, rnd: PlanRound) -> None:
        outcome: PlanOutcome | None = None
        error: str | None = None
        try:
            outcome = await alloc.replan(state)
        except asyncio.CancelledError:
            raise
        except Exception as exc:  # the mission goes on with what plan it has
            log.exception("plan round of mission %s failed", self.id)
            error = f"{type(exc).__name__}: {exc}"
        hooks = self.plan_hooks
        if hooks is None:
            self.plan_round = None
            return
        hooks.deliver(lambda: self._round_done(rnd, outcome, error))

    def _round_done(self: Mission, rnd: PlanRound, outcome: PlanOutcome | None, error: str | None) -> list[Command]:
        """The plan came (or failed): publish what happened and answer the parked UAVs from it."""
        if self.plan_round is rnd:
            self.plan_round = None
        self._publish_allocator_events()
        waited = round(time.monotonic() - rnd.started, 3)
        parked, self.parked = self.parked, {}
        if error is not None:
            self.emit("planner_fallback", status="error", reason=error, used="last plan or nearest task")
        plan = outcome.plan if outcome is not None else None
        self.emit(
            "plan_ready",
            method=plan.method if plan is not None else "fallback",
            status=outcome.status if outcome is not None else "error",
            waited_s=waited,
            tasks=rnd.n_tasks,
            parked=sorted(parked),
            reason=rnd.reason,
        )
        if self.state != MissionState.RUNNING:
            return []
        alloc = self._planning_allocator()
        ask = [u for u in parked if self.uavs[u].active and self.current(u) is None]
        if alloc is None or not ask:
            return []
        state, rows, tasks = self._allocation_state(ask)
        if state.available().any():
            choice, methods = self._follow_choice(state)
        else:
            choice, methods = np.full(len(rows), IDLE, dtype=np.int64), [None] * len(rows)
        rid = {u: r for u, r in parked.items() if r is not None}
        return self._hand_out_choice(state, rows, tasks, choice, methods, ask, rid)
