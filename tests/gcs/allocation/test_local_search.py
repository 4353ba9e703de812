"""Local search keeps a permutation of the tasks and never makes the plan worse."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.allocation.auction import AuctionAllocator
from gcs.allocation.base import IDLE, AllocationState
from gcs.allocation.local_search import improve, route_cost
from gcs.allocation.reference import solve_exact
from tests.gcs.allocation.strategies import random_instance


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 4), m=st.integers(1, 9))
def test_improve_is_monotone_and_complete(seed: int, n: int, m: int) -> None:
    inst = random_instance(seed, n, m)
    offs = np.random.default_rng(seed).uniform(0, 3, n)
    state = AllocationState(inst.dist, np.zeros(m, bool), np.full(m, IDLE), np.ones(n, bool), offs)
    start = AuctionAllocator().bundles(state)
    before = max(route_cost(inst.dist, u, r, n, offs[u]) for u, r in enumerate(start))
    after_routes = improve(inst.dist, n, start, offs)
    after = max(route_cost(inst.dist, u, r, n, offs[u]) for u, r in enumerate(after_routes))
    assert sorted(k for r in after_routes for k in r) == list(range(m))
    assert after <= before + 1e-9
    assert after >= solve_exact(inst.dist[:n, n:], inst.dist[n:, n:], offs).makespan - 1e-9


def _with_dwell(dist: np.ndarray, n: int, seed: int) -> np.ndarray:
    """The time model's shape: a task's dwell charged on arrival (asymmetric)."""
    out = dist.copy()
    out[:, n:] += np.random.default_rng(seed).uniform(0.0, 30.0, dist.shape[0] - n)[None, :]
    np.fill_diagonal(out, 0.0)
    return out


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 2), m=st.integers(5, 8))
def test_improve_with_dwell_ends_at_a_true_two_opt_optimum(seed: int, n: int, m: int) -> None:
    """With asymmetric costs no single segment reversal may improve the result (priced exactly)."""
    dist = _with_dwell(random_instance(seed, n, m).dist, n, seed)
    offs = np.zeros(n)
    state = AllocationState(dist, np.zeros(m, bool), np.full(m, IDLE), np.ones(n, bool), offs)
    start = AuctionAllocator().bundles(state)
    routes = improve(dist, n, start, offs)
    costs = [route_cost(dist, u, r, n, 0.0) for u, r in enumerate(routes)]
    assert max(costs) <= max(route_cost(dist, u, r, n, 0.0) for u, r in enumerate(start)) + 1e-9
    for u, r in enumerate(routes):
        for i in range(len(r)):
            for j in range(i + 1, len(r)):
                rev = r[:i] + r[i : j + 1][::-1] + r[j + 1 :]
                new = costs.copy()
                new[u] = route_cost(dist, u, rev, n, 0.0)
                assert (max(new), sum(new)) >= (max(costs) - 1e-9, sum(costs) - 1e-9)
