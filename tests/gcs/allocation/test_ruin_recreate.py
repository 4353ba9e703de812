"""Ruin and recreate: complete plans, priced right on asymmetric costs, local optima, never worse."""

from __future__ import annotations

import itertools
import time

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.allocation import ruin_recreate as rr
from gcs.allocation.auction import AuctionAllocator
from gcs.allocation.base import IDLE, AllocationState
from gcs.allocation.local_search import route_cost
from gcs.allocation.reference import solve_exact
from tests.gcs.allocation.strategies import random_instance


def _with_dwell(dist: np.ndarray, n: int, seed: int) -> np.ndarray:
    """The time model's shape: a task's dwell charged on arrival, so ``dist`` is asymmetric."""
    out = dist.copy()
    out[:, n:] += np.random.default_rng(seed).uniform(0.0, 10.0, dist.shape[0] - n)[None, :]
    np.fill_diagonal(out, 0.0)
    return out


def _case(seed: int, n: int, m: int, dwell: bool) -> tuple[np.ndarray, np.ndarray, list[list[int]]]:
    dist = random_instance(seed, n, m).dist
    if dwell:
        dist = _with_dwell(dist, n, seed)
    offs = np.random.default_rng(seed).uniform(0, 3, n)
    state = AllocationState(dist, np.zeros(m, bool), np.full(m, IDLE), np.ones(n, bool), offs)
    return dist, offs, AuctionAllocator().bundles(state)


def _key(dist: np.ndarray, n: int, routes: list[list[int]], offs: np.ndarray) -> tuple[float, float]:
    costs = [route_cost(dist, u, r, n, offs[u]) for u, r in enumerate(routes)]
    return max(costs), sum(costs)


def _better(a: tuple[float, float], b: tuple[float, float]) -> bool:
    return a[0] < b[0] - 1e-7 or (a[0] <= b[0] + 1e-7 and a[1] < b[1] - 1e-7)


def _one_moves(routes: list[list[int]]):
    """Every plan one relocation or one exchange away, written out without the kernels' deltas."""
    for a, ra in enumerate(routes):
        for i in range(len(ra)):
            for b in range(len(routes)):
                rest = [list(r) for r in routes]
                task = rest[a].pop(i)
                for j in range(len(rest[b]) + 1):
                    out = [list(r) for r in rest]
                    out[b].insert(j, task)
                    yield out
    for a, b in itertools.combinations(range(len(routes)), 2):
        for i, j in itertools.product(range(len(routes[a])), range(len(routes[b]))):
            out = [list(r) for r in routes]
            out[a][i], out[b][j] = out[b][j], out[a][i]
            yield out


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 4), m=st.integers(1, 9), dwell=st.booleans())
def test_polish_ends_at_a_local_optimum_that_no_single_move_improves(seed: int, n: int, m: int, dwell: bool) -> None:
    dist, offs, start = _case(seed, n, m, dwell)
    out = rr.polish(dist, n, start, offs)
    assert sorted(k for r in out for k in r) == list(range(m))
    assert not _better(_key(dist, n, start, offs), _key(dist, n, out, offs))
    mine = _key(dist, n, out, offs)
    for other in _one_moves(out):
        assert not _better(_key(dist, n, other, offs), mine), (out, other)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 4), m=st.integers(2, 12), dwell=st.booleans())
def test_ruin_and_recreate_keep_every_task_once_and_price_the_insertions_right(
    seed: int, n: int, m: int, dwell: bool
) -> None:
    """The recreate step adds each insertion's price to its route's cost: it must equal costing
    from scratch (the ruin draws from numba's own generator, so any draw must pass)."""
    dist, offs, start = _case(seed, n, m, dwell)
    arr, lens = rr._pack(start, m)
    costs = np.array([route_cost(dist, u, r, n, offs[u]) for u, r in enumerate(start)])
    removed = np.empty(m, np.int64)
    count = rr._ruin(dist, arr, lens, costs, n, rr._neighbours(dist, n), min(m, 5), removed)
    assert 2 <= count <= min(m, 5) and len(set(removed[:count].tolist())) == count
    assert sum(lens) == m - count
    rr._recreate(dist, arr, lens, costs, offs, n, removed, count)
    routes = rr._unpack(arr, lens)
    assert sorted(k for r in routes for k in r) == list(range(m))
    want = [route_cost(dist, u, r, n, offs[u]) for u, r in enumerate(routes)]
    np.testing.assert_allclose(costs, want, rtol=0, atol=1e-9)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 4), m=st.integers(2, 12), dwell=st.booleans())
def test_iterations_never_lose_a_task_or_end_worse_than_the_start(seed: int, n: int, m: int, dwell: bool) -> None:
    dist, offs, start = _case(seed, n, m, dwell)
    out = rr.iterate(dist, n, start, offs, 40, seed)
    assert sorted(k for r in out for k in r) == list(range(m))
    assert not _better(_key(dist, n, start, offs), _key(dist, n, out, offs))
    assert _key(dist, n, out, offs)[0] >= solve_exact(dist[:n, n:], dist[n:, n:], offs).makespan - 1e-7


def test_a_fixed_number_of_iterations_reaches_the_optimum_where_one_descent_stops_short() -> None:
    """Deterministic (seeded, counted iterations): the escape from local optima is what the stage adds."""
    stuck = 0
    for seed in range(12):
        dist, offs, start = _case(seed, 3, 10, dwell=seed % 2 == 1)
        opt = solve_exact(dist[:3, 3:], dist[3:, 3:], offs).makespan
        stuck += _key(dist, 3, rr.polish(dist, 3, start, offs), offs)[0] > opt + 1e-7
        found = _key(dist, 3, rr.iterate(dist, 3, start, offs, 400, seed), offs)[0]
        assert abs(found - opt) <= 1e-7, seed
    assert stuck > 0  # else this test would not show the stage doing anything a descent does not


def test_search_reports_each_improvement_and_returns_the_last() -> None:
    dist, offs, start = _case(7, 5, 40, dwell=False)
    seen: list[list[list[int]]] = []
    t0 = time.perf_counter()
    out = rr.search(dist, 5, start, offs, t0 + 0.3, on_better=seen.append)
    assert sorted(k for r in out for k in r) == list(range(40))
    keys = [_key(dist, 5, r, offs) for r in seen]
    assert all(_better(b, a) for a, b in itertools.pairwise(keys))
    assert not seen or _key(dist, 5, out, offs) == keys[-1]
    assert not _better(_key(dist, 5, start, offs), _key(dist, 5, out, offs))


def test_tiny_problems_pass_through() -> None:
    dist, offs, _ = _case(3, 2, 1, dwell=False)
    assert sorted(k for r in rr.search(dist, 2, [[0], []], offs, time.perf_counter() + 0.05) for k in r) == [0]
    assert rr.search(np.zeros((2, 2)), 2, [[], []], np.zeros(2), time.perf_counter() + 0.05) == [[], []]
