"""The planner worker process: answers, deadline, fallback on death and overrun, a free event loop.

Real worker processes (spawn) on this machine; no wall-clock limits are asserted: the loop
probe compares the loop's lag while awaiting a plan with its lag while blocked on one.
"""

from __future__ import annotations

import asyncio
import os
import signal
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest

from gcs.allocation.anytime import PlanProblem
from gcs.allocation.planner import Planner
from gcs.allocation.reference import solve_exact
from tests.gcs.allocation.strategies import random_instance

pytestmark = pytest.mark.integration

START_WAIT_S = 300.0  # a loaded machine can take long to import the worker's modules


def problem(seed: int, n: int, m: int) -> PlanProblem:
    inst = random_instance(seed, n, m)
    return PlanProblem(inst.dist, n, np.zeros(n), np.ones(n, bool))


@pytest.fixture(scope="module")
def planner() -> Iterator[Planner]:
    p = Planner(use_gat=False)
    assert p.start(wait_s=START_WAIT_S), "planner worker did not start"
    yield p
    p.close()


def test_worker_answers_with_a_complete_plan(planner: Planner) -> None:
    p = problem(1, 2, 8)
    out = planner.plan_sync(p, 30.0)
    assert out.status == "complete" and not out.fallback and out.reason is None
    # the optimum (the exact DP proves it; an earlier stage may have found it first and keeps its name)
    opt = solve_exact(p.dist[:2, 2:], p.dist[2:, 2:]).makespan
    assert out.plan is not None and out.plan.makespan == pytest.approx(opt)
    assert sorted(k for r in out.plan.routes for k in r) == list(range(8))


def test_a_stalled_worker_overruns_and_reports_a_fallback(planner: Planner) -> None:
    out = planner.plan_sync(problem(2, 3, 10), 0.2, stall_s=3.0)
    assert out.status == "overrun" and out.fallback and out.plan is None
    assert "no plan within 0.2 s" in (out.reason or "")
    # the next request is served: by the same worker once it is done, or by a replacement
    planner.start(wait_s=START_WAIT_S)
    again = planner.plan_sync(problem(3, 2, 6), 60.0)
    assert again.plan is not None and not again.fallback


def test_a_killed_worker_is_reported_and_replaced(planner: Planner) -> None:
    result = {}
    waiting = threading.Thread(
        target=lambda: result.setdefault("out", planner.plan_sync(problem(4, 3, 10), 60.0, stall_s=60.0))
    )
    pid = planner.pid
    assert pid is not None
    waiting.start()
    while planner._busy is None and waiting.is_alive():  # the request is on its way
        time.sleep(0.01)
    os.kill(pid, signal.SIGKILL)
    waiting.join(timeout=120)
    out = result["out"]
    assert out.status == "died" and out.fallback and "died" in (out.reason or "")
    assert planner.start(wait_s=START_WAIT_S)
    assert planner.pid not in (None, pid)
    assert planner.plan_sync(problem(5, 2, 6), 60.0).plan is not None


def test_event_loop_stays_responsive_while_the_worker_plans(planner: Planner) -> None:
    """Max loop lag while awaiting a plan is far below the lag of blocking on the same plan."""
    prob = problem(6, 5, 40)  # OR-Tools fills the deadline at this size
    deadline = 1.5

    async def probe(stop: asyncio.Event) -> float:
        worst = 0.0
        while not stop.is_set():
            t = time.perf_counter()
            await asyncio.sleep(0.005)
            worst = max(worst, time.perf_counter() - t - 0.005)
        return worst

    async def measure(blocking: bool) -> tuple[float, float]:
        stop = asyncio.Event()
        task = asyncio.create_task(probe(stop))
        await asyncio.sleep(0.05)
        t = time.perf_counter()
        out = planner.plan_sync(prob, deadline) if blocking else await planner.plan(prob, deadline)
        took = time.perf_counter() - t
        assert out.plan is not None
        await asyncio.sleep(0.05)
        stop.set()
        return await task, took

    blocked_lag, blocked_took = asyncio.run(measure(blocking=True))
    free_lag, _ = asyncio.run(measure(blocking=False))
    assert blocked_lag >= 0.5 * blocked_took  # the baseline really froze the loop for the plan
    assert free_lag < 0.25 * blocked_lag, (free_lag, blocked_lag)


def test_deadline_must_be_positive(planner: Planner) -> None:
    with pytest.raises(ValueError, match="deadline_s"):
        planner.plan_sync(problem(7, 2, 4), 0.0)


def test_gat_worker_sends_the_greedy_decision_first() -> None:
    p = Planner(use_gat=True)
    try:
        assert p.start(wait_s=START_WAIT_S)
        assert p.gat_loaded, p.worker_error
        out = p.plan_sync(problem(8, 3, 12), 30.0)
        assert out.first is not None and out.first.method == "gat" and not out.first.complete
        assert all(len(r) <= 1 for r in out.first.routes)
        assert out.plan is not None and out.plan.makespan < float("inf")
    finally:
        p.close()


def test_worker_runs_at_a_lower_priority_than_the_server(planner: Planner) -> None:
    """The worker is niced (WORKER_NICE): on a busy CPU the drone links go first."""
    from gcs.allocation.planner import WORKER_NICE

    assert planner.pid is not None
    mine = os.getpriority(os.PRIO_PROCESS, 0)
    assert os.getpriority(os.PRIO_PROCESS, planner.pid) == min(19, mine + WORKER_NICE)
