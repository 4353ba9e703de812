"""The ``auto`` allocator: never worse than the baselines on the shipped layouts, plans only the
uncommitted part, records its methods and falls back (with an event) when the worker fails."""

from __future__ import annotations

import os
import signal
from collections.abc import Iterator

import numpy as np
import pytest

from coopsar.scenario import load_scenario, shipped_scenario
from gcs.allocation.auto import AutoAllocator
from gcs.allocation.base import IDLE, AllocationState
from gcs.allocation.env import check_assignment
from gcs.allocation.instance import from_scenario
from gcs.allocation.planner import Planner
from gcs.allocation.registry import make_allocator
from gcs.allocation.training.rollout import rollout
from tests.gcs.allocation.strategies import random_instance

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def planner() -> Iterator[Planner]:
    p = Planner(use_gat=True)
    assert p.start(wait_s=300.0), "planner worker did not start"
    yield p
    p.close()


@pytest.mark.parametrize("costs", ["distance", "time"])
@pytest.mark.parametrize("layout", ["sapience", "demo"])
def test_auto_is_never_worse_than_the_baselines_on_shipped_layouts(planner: Planner, layout: str, costs: str) -> None:
    inst = from_scenario(load_scenario(shipped_scenario(layout)), costs=costs)
    auto = AutoAllocator(deadline_s=1.0, planner=planner)
    got = rollout(auto, inst).makespan
    for name in ("greedy", "auction", "matching"):
        assert got <= rollout(make_allocator(name), inst).makespan + 1e-9, name
    assert auto.plans and all(status != "died" for _m, status in auto.plans)


def test_a_new_plan_leaves_committed_tasks_alone(planner: Planner) -> None:
    inst = random_instance(11, 2, 8)
    n, m = 2, 8
    auto = AutoAllocator(deadline_s=0.5, planner=planner)
    state = AllocationState(inst.dist, np.zeros(m, bool), np.full(m, IDLE), np.ones(n, bool), np.zeros(n))
    first = auto.decide(state)
    check_assignment(state, first.assignment)
    assert first.planned and all(first.methods[u] for u in range(n) if first.assignment[u] != IDLE)
    # UAV 0 flies to its task (committed) and one task is done; UAV 1 asks after its
    # planned next task was taken by someone else: a re-plan must keep UAV 0's task out.
    k0 = int(first.assignment[0])
    held = np.full(m, IDLE)
    held[k0] = 0
    visited = np.zeros(m, bool)
    visited[int(first.assignment[1])] = True
    queue1 = auto._plan.queues[1]  # type: ignore[union-attr]
    if queue1:
        visited[queue1[0]] = True
    state2 = AllocationState(inst.dist, visited, held, np.array([False, True]), np.array([3.0, 3.0]))
    second = auto.decide(state2)
    check_assignment(state2, second.assignment)
    assert second.assignment[0] == IDLE and second.assignment[1] != k0
    queued = {k for q in auto._plan.queues for k in q}  # type: ignore[union-attr]
    assert k0 not in queued and not (queued & set(np.flatnonzero(visited)))


def test_a_dead_worker_falls_back_to_the_last_plan_with_an_event() -> None:
    p = Planner(use_gat=False)
    try:
        assert p.start(wait_s=300.0)
        inst = random_instance(12, 2, 6)
        auto = AutoAllocator(deadline_s=0.5, planner=p)
        state = AllocationState(inst.dist, np.zeros(6, bool), np.full(6, IDLE), np.ones(2, bool), np.zeros(2))
        first = auto.decide(state)
        assert first.fallback is None
        os.kill(p.pid or 0, signal.SIGKILL)
        auto._plan.queues[1].insert(0, int(first.assignment[0]))  # type: ignore[union-attr]  # stale head: re-plan
        held = np.full(6, IDLE)
        held[int(first.assignment[0])] = 0  # UAV 0 still flies to its first task
        visited = np.zeros(6, bool)
        visited[int(first.assignment[1])] = True  # UAV 1 reached its first task and asks again
        state2 = AllocationState(inst.dist, visited, held, np.array([False, True]), np.zeros(2))
        second = auto.decide(state2)
        check_assignment(state2, second.assignment)
        assert second.fallback is not None and "died" in second.fallback
        assert second.methods[1] == "fallback:last-plan"
        events = auto.drain_events()
        assert [e["kind"] for e in events] == ["planner_fallback"] and events[0]["status"] == "died"
        assert auto.drain_events() == []
    finally:
        p.close()


def test_registry_builds_auto_with_a_deadline(planner: Planner) -> None:
    a = make_allocator("auto@0.05", planner=planner)
    assert isinstance(a, AutoAllocator) and a.deadline_s == 0.05
    assert make_allocator("auto", planner=planner).deadline_s == 1.0
    for bad in ("auto@", "auto@-1", "auto@soon"):
        with pytest.raises(ValueError, match="auto@"):
            make_allocator(bad, planner=planner)
    with pytest.raises(ValueError, match="deadline_s"):
        AutoAllocator(deadline_s=0.0, planner=planner)
