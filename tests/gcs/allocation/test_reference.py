"""The reference solver: exact search is optimal (checked by brute force), OR-Tools agrees."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.allocation.instance import AllocationInstance
from gcs.allocation.reference import ReferenceAllocator, solve, solve_exact, solve_ortools
from gcs.allocation.training.rollout import rollout, route_costs
from tests.gcs.allocation.strategies import random_instance


def brute_force(inst: AllocationInstance, offsets: np.ndarray) -> float:
    """Min-max open-path makespan by enumerating every task order and every split of it."""
    n, m = inst.n_uavs, inst.n_tasks
    best = np.inf
    for order in itertools.permutations(range(m)):
        for cuts in itertools.combinations_with_replacement(range(m + 1), n - 1):
            bounds = (0, *cuts, m)
            routes = [list(order[bounds[u] : bounds[u + 1]]) for u in range(n)]
            for perm in itertools.permutations(range(n)) if n > 1 else [(0,)]:
                assigned = [routes[perm[u]] for u in range(n)]
                best = min(best, float((route_costs(inst, assigned) + offsets).max()))
    return best


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 3), m=st.integers(1, 5), offset=st.booleans())
def test_exact_matches_brute_force(seed: int, n: int, m: int, offset: bool) -> None:
    inst = random_instance(seed, n, m)
    offs = np.random.default_rng(seed).uniform(0, 5, n) if offset else np.zeros(n)
    plan = solve_exact(inst.dist[:n, n:], inst.dist[n:, n:], offs)
    assert sorted(k for r in plan.routes for k in r) == list(range(m))
    np.testing.assert_allclose(route_costs(inst, plan.routes) + offs, plan.per_uav)
    assert plan.makespan == pytest.approx(brute_force(inst, offs), abs=1e-9)


def test_ortools_never_beats_exact_and_comes_close_on_small_instances() -> None:
    for seed in range(3):
        inst = random_instance(seed, 2, 7)
        st_, tt = inst.dist[:2, 2:], inst.dist[2:, 2:]
        exact = solve_exact(st_, tt)
        ort = solve_ortools(st_, tt, time_limit_s=1.0)
        assert ort.makespan >= exact.makespan - 1e-6
        assert ort.makespan == pytest.approx(exact.makespan, rel=0.03)


def test_large_instances_go_to_ortools() -> None:
    inst = random_instance(0, 3, 13)
    with pytest.raises(ValueError, match="at most 12 tasks"):
        solve_exact(inst.dist[:3, 3:], inst.dist[3:, 3:])
    plan = solve(inst.dist[:3, 3:], inst.dist[3:, 3:], time_limit_s=0.3)
    assert sorted(k for r in plan.routes for k in r) == list(range(13))


def test_reference_allocator_flies_the_optimal_plan() -> None:
    inst = random_instance(5, 2, 8)
    plan = solve_exact(inst.dist[:2, 2:], inst.dist[2:, 2:])
    res = rollout(ReferenceAllocator(), inst)
    assert res.makespan == pytest.approx(plan.makespan)
