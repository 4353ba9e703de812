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
