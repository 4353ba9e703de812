"""Missions plan off the event loop (``gcs.mission.planning``) with a real planner worker process.

The fleet is the scripted one (fake clock), the planner is the real ``spawn``ed worker and
the event loop is a real asyncio loop: a plan round runs in a task, the parked UAVs are
answered when it ends, and the other UAVs keep flying meanwhile.
"""

from __future__ import annotations

import asyncio
import os
import signal
import time
from collections import Counter
from collections.abc import Callable, Iterator

import pytest

from gcs.allocation.auto import AutoAllocator
from gcs.allocation.planner import Planner
from gcs.mission import Mission, MissionState
from gcs.mission.base import Command
from gcs.mission.planning import PlanHooks, loop_spawn

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def planner() -> Iterator[Planner]:
    p = Planner(use_gat=False)
    assert p.start(wait_s=300.0), "planner worker did not start"
    yield p
    p.close()


class LoopMission:
    """A sapience mapping mission on ``auto`` whose plan rounds run on the current event loop."""

    def __init__(self, rig, planner: Planner, deadline_s: float, stall_s: float = 0.0, mission_id: str = "m1"):
        self.m: Mission = rig.mission("mapping", "greedy", mission_id)
        self.m.allocator = AutoAllocator(deadline_s, planner=planner, stall_s=stall_s)
        self.m.record.allocator = f"auto@{deadline_s:g}"
        self.fleet = rig.fleet(self.m)
        self.tasks: set[asyncio.Task[None]] = set()
        self.delivered: list[list[Command]] = []
        self.m.attach_planning(PlanHooks(spawn=lambda c: loop_spawn(c, self.tasks), deliver=self._deliver))

    def _deliver(self, fn: Callable[[], list[Command]]) -> None:
        out = fn()
        self.delivered.append(out)
        self.fleet.deliver(out)

    async def settle(self, timeout_s: float = 30.0) -> None:
        """Wait until no plan round is pending."""
        end = time.monotonic() + timeout_s
        while self.m.plan_round is not None:
            assert time.monotonic() < end, "plan round never ended"
            await asyncio.sleep(0.005)

    async def fly(self, max_steps: int = 20000) -> None:
        """Run the fleet to the end, waiting on the loop whenever a plan is pending."""
        for _ in range(max_steps):
            if self.fleet.queue:
                self.fleet.step()
                await asyncio.sleep(0)
            elif self.m.plan_round is not None:
                await asyncio.sleep(0.005)
            else:
                return
        raise AssertionError("mission did not settle")

    def start(self) -> None:
        self.fleet.connect_all()
        self.fleet.deliver(self.m.start())


async def lag_probe(stop: asyncio.Event, period_s: float = 0.005) -> float:
    """Largest delay, seconds, between consecutive ticks of a task sleeping ``period_s``."""
    worst = 0.0
    while not stop.is_set():
        t = time.perf_counter()
        await asyncio.sleep(period_s)
        worst = max(worst, time.perf_counter() - t - period_s)
    return worst


def test_auto_mission_flies_to_completion_planning_off_the_loop(rig, planner: Planner) -> None:
    r = rig

    async def main() -> LoopMission:
        lm = LoopMission(r, planner, 0.5)
        lm.start()
        assert lm.m.plan_round is not None and set(lm.m.parked) == set(lm.m.uavs)
        for u in lm.m.uavs:
            lm.fleet.request(u)
        await lm.fly()
        return lm

    lm = asyncio.run(main())
    m = lm.m
    assert m.state == MissionState.COMPLETED
    done = Counter(e.data["task"] for e in r.kinds("task_completed"))
    assert set(done) == set(r.scenario.mission("mapping").tasks) and set(done.values()) == {1}
    methods = [a.method for a in m.assignments.values() if a.task is not None]
    ready = r.kinds("plan_ready")
    assert ready and ready[0].data["parked"] == sorted(m.uavs) and ready[0].data["status"] in ("complete", "deadline")
    planned = {e.data["method"] for e in ready}
    assert methods[:2] == [ready[0].data["method"]] * 2  # both waited for the first plan
    # every task came from a plan, or from the mission's nearest-task rule with its event
    assert all(x in planned or x == "override:nearest" for x in methods), methods
    assert methods.count("override:nearest") == len(r.kinds("allocator_override"))
    report = m.report()
    assert sum(report["methods"].values()) == len(methods)
    assert all(sum(v["methods"].values()) == len(v["tasks_done"]) for v in report["per_uav"].values())
    # the method is stored with the assignment (a restart reads it back)
    stored = {a.id: a.method for a in r.store.assignments(m.id)}
    assert all(stored[a.id] == a.method for a in m.assignments.values())


def test_event_loop_stays_responsive_while_a_slow_plan_runs(rig, planner: Planner) -> None:
    """Loop lag during a plan round is far below the plan's duration; blocking on it is not."""
    r = rig

    async def measure(off_loop: bool, mission_id: str) -> tuple[float, float]:
        lm = LoopMission(r, planner, 1.0, stall_s=0.6, mission_id=mission_id)
        if not off_loop:
            lm.m.attach_planning(None)  # the old way: the allocator is asked inside the handler
        stop = asyncio.Event()
        probe = asyncio.create_task(lag_probe(stop))
        await asyncio.sleep(0.05)
        t0 = time.perf_counter()
        lm.start()
        await lm.settle()
        took = time.perf_counter() - t0
        await asyncio.sleep(0.05)
        stop.set()
        lag = await probe
        given = [a for a in lm.m.assignments.values() if a.task is not None]
        assert len(given) == 2, "both UAVs got a task once the plan came"
        return lag, took

    async def main() -> tuple[tuple[float, float], tuple[float, float]]:
        free = await measure(True, "m1")
        blocked = await measure(False, "m2")
        return free, blocked

    (free_lag, free_took), (blocked_lag, blocked_took) = asyncio.run(main())
    assert free_took >= 0.5 and blocked_took >= 0.5  # the stalled worker made both plans slow
    assert blocked_lag >= 0.5 * blocked_took, (blocked_lag, blocked_took)  # the baseline froze the loop
    assert free_lag < 0.25 * free_took, (free_lag, free_took)


@pytest.mark.parametrize("failure", ["killed", "overrun"])
def test_worker_failure_falls_back_and_warns_the_operator(rig, failure: str) -> None:
    r = rig
    p = Planner(use_gat=False)
    try:
        assert p.start(wait_s=300.0)
        stall = 5.0 if failure == "killed" else 2.0

        async def main() -> LoopMission:
            lm = LoopMission(r, p, 0.3, stall_s=stall)
            lm.start()
            if failure == "killed":
                await asyncio.sleep(0.1)
                os.kill(p.pid or 0, signal.SIGKILL)
            await lm.settle()
            return lm

        lm = asyncio.run(main())
        m = lm.m
        fb = r.kinds("planner_fallback")
        assert len(fb) == 1 and fb[0].severity == "warning"
        assert fb[0].data["status"] == ("died" if failure == "killed" else "overrun")
        assert fb[0].data["reason"]
        given = [a for a in m.assignments.values() if a.task is not None]
        assert len(given) == 2 and all(a.method and a.method.startswith("fallback:") for a in given)
        assert r.kinds("plan_ready")[0].data["method"] == "fallback"
        # the round ended at the deadline plus grace, not when the stalled worker would have
        assert r.kinds("plan_ready")[0].data["waited_s"] < stall
    finally:
        p.close()


def test_a_new_plan_is_adopted_only_where_nothing_is_committed(rig, planner: Planner) -> None:
    r = rig

    async def main() -> tuple[LoopMission, set[str], str, int, set[str]]:
        lm = LoopMission(r, planner, 0.5)
        m = lm.m
        lm.start()
        await lm.settle()
        first = {a.uav: a for a in m.assignments.values() if a.task is not None}
        assert len(first) == 2
        committed_before = {a.task for a in first.values()}
        # a second round while both fly; the worker is slow, so UAVs report and ask meanwhile
        m.allocator.stall_s = 0.6
        assert m.request_plan("test: plan ahead") and m.plan_round is not None
        n0 = len(m.assignments)
        while len(m.assignments) == n0:
            assert lm.fleet.queue and m.plan_round is not None
            lm.fleet.step()
        during = next(a for a in m.assignments.values() if a.id > max(x.id for x in first.values()))
        assert during.method == first[during.uav].method  # it followed the old plan at once
        await lm.settle()
        ids = list(m.tasks)
        queued = {ids[k] for q in m.allocator._plan.queues for k in q}  # type: ignore[union-attr]
        return lm, committed_before, during.task, during.id, queued

    lm, committed_before, during_task, during_id, queued = asyncio.run(main())
    m = lm.m
    assert len(r.kinds("plan_ready")) == 2
    # tasks committed when the round started were outside the problem the worker saw
    assert not (queued & committed_before)
    # the task committed while the plan was computed stays with its UAV
    a = m.assignments[during_id]
    assert a.task == during_task and a.status == "open" and m.tasks[during_task].uav == a.uav

    async def finish() -> None:
        await lm.fly()

    asyncio.run(finish())
    assert m.state == MissionState.COMPLETED
    done = Counter(e.data["task"] for e in r.kinds("task_completed"))
    assert set(done.values()) == {1}
    assert next(e.uav_id for e in r.kinds("task_completed") if e.data["task"] == during_task) == a.uav


def test_a_task_nobody_can_reach_is_not_planned_again_at_every_request(rig, planner: Planner) -> None:
    """A task behind edges blocked for every UAV waits for the operator (``task_unreachable``).
    Planning it anyway answered each waiting UAV's request with a new plan round that nobody
    could fly: a ``plan_ready`` event every second until the operator acted (seen on a
    generated building whose 0.9 m door the stack cannot pass)."""
    r = rig

    async def main() -> tuple[LoopMission, str]:
        lm = LoopMission(r, planner, 0.3)
        m = lm.m
        lm.start()
        await lm.settle()
        held = {a.task for a in m.open_assignments()}
        walled = next(t for t in m.tasks.values() if t.status == "pending" and t.id not in held)
        for e in m.graph.edges:
            if walled.node in (e.a, e.b):
                m.blocked.mark(e.a, e.b, 0.0, "uav1", r.clock.t, "test: walled in")
        m._check_unreachable()
        end = r.clock.t + 300.0  # fake clock: the UAVs finish the rest, then ask every few seconds
        while lm.fleet.queue and r.clock.t < end:
            if m.plan_round is not None:
                await asyncio.sleep(0.005)
                continue
            lm.fleet.step()
            await asyncio.sleep(0)
        return lm, walled.id

    lm, walled = asyncio.run(main())
    m = lm.m
    (alert,) = r.kinds("task_unreachable")
    assert alert.data["task"] == walled and m.tasks[walled].status == "pending"
    assert all(t.status == "done" for t in m.tasks.values() if t.id != walled)
    assert all(a.task != walled for a in m.assignments.values())
    last_done = max(e.seq for e in r.kinds("task_completed"))
    idles = sum(log.messages.count("idle") for log in lm.fleet.log.values())
    assert idles >= 20  # both UAVs waited and asked again and again
    assert [e for e in r.kinds("plan_ready") if e.seq > last_done] == []
