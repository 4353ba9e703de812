"""The anytime search in-process: complete plans, never worse than the baselines, exact when it can."""

from __future__ import annotations

import time

import numpy as np
import pytest

from gcs.allocation.anytime import PlanProblem, fly, make_result, search
from gcs.allocation.base import IDLE, AllocationState
from gcs.allocation.reference import solve_exact
from gcs.allocation.registry import make_allocator
from gcs.allocation.training.rollout import rollout
from tests.gcs.allocation.strategies import random_instance


def problem(seed: int, n: int, m: int, offsets: np.ndarray | None = None) -> PlanProblem:
    inst = random_instance(seed, n, m)
    return PlanProblem(inst.dist, n, np.zeros(n) if offsets is None else offsets, np.ones(n, bool))


@pytest.mark.parametrize(("seed", "n", "m"), [(1, 2, 8), (2, 3, 9), (3, 1, 7)])
def test_search_reaches_the_exact_optimum_on_small_problems(seed: int, n: int, m: int) -> None:
    p = problem(seed, n, m, offsets=np.arange(n, dtype=float))
    seen = []
    best = search(p, 30.0, seen.append)
    opt = solve_exact(p.dist[:n, n:], p.dist[n:, n:], p.offsets)
    assert best.complete and best.makespan == pytest.approx(opt.makespan)
    assert sorted(k for r in best.routes for k in r) == list(range(m))
    # every emitted complete plan is strictly better than the one before
    mk = [r.makespan for r in seen if r.complete]
    assert mk == sorted(mk, reverse=True) and best.history[-1][1] == best.method


def test_search_is_never_worse_than_a_baseline_run_from_the_same_state() -> None:
    for seed in range(3):
        p = problem(seed, 4, 16)
        best = search(p, 0.5, lambda _r: None)
        for name in ("greedy", "auction", "matching"):
            assert best.makespan <= rollout(make_allocator(name), p.instance()).makespan + 1e-9


def test_an_expired_deadline_still_gives_a_complete_plan() -> None:
    p = problem(4, 3, 12)
    best = search(p, 1e-9, lambda _r: None)
    assert best.complete and best.method == "auction-bundles"
    assert fly(make_allocator("greedy"), p, time.perf_counter() - 1.0) is None


def test_problem_from_state_keeps_only_free_tasks() -> None:
    inst = random_instance(5, 2, 5)
    held = np.array([IDLE, 0, IDLE, IDLE, IDLE])
    visited = np.array([True, False, False, False, False])
    state = AllocationState(inst.dist, visited, held, np.array([True, False]), np.array([1.0, 2.0]))
    p, free = PlanProblem.from_state(state)
    assert free.tolist() == [2, 3, 4]
    assert p.n_tasks == 3 and p.offsets.tolist() == [1.0, 2.0]
    np.testing.assert_array_equal(p.dist[2:, 2:], inst.dist[4:, 4:])


def test_bad_routes_are_refused() -> None:
    p = problem(6, 2, 3)
    with pytest.raises(ValueError, match="cover"):
        make_result(p, [[0], [0, 1]], "broken", time.perf_counter())
    with pytest.raises(ValueError, match="square"):
        PlanProblem(np.zeros((3, 4)), 1, np.zeros(1), np.ones(1, bool))
