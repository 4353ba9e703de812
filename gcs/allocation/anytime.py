"""The anytime search behind the ``auto`` allocator: a quick decision, then better plans until a deadline.

:func:`search` works on a :class:`PlanProblem` (UAV rows, the free tasks, the cost each UAV
has already flown) and reports every improvement through ``emit`` as it is found, so that
a caller that stops listening at its deadline holds the best plan found by then. Stages,
each skipped once the deadline has passed:

1. ``gat``: the GAT's greedy decision for the UAVs that ask (one forward pass,
   milliseconds). It is a decision, not a plan (:attr:`PlanResult.complete` is False).
2. ``auction-bundles``: the bundle auction's routes for the whole problem (milliseconds),
   then ``auction-bundles+ls``, the same at a local optimum of ruin and recreate's moves
   (:func:`ruin_recreate.polish`, 2 ms at 5 x 50, which took one from 55.4 to 32.0 m).
3. Whole missions simulated with each classical baseline (``greedy``, ``matching``,
   ``auction``); each mission's routes are a plan, so the result is never worse than the
   best baseline run from the same state.
4. On small problems (up to :func:`reference.exact_limit` tasks) the ``exact`` Held-Karp
   DP with :data:`EXACT_SHARE` of the time left; it ends the search with the optimum when
   it finishes in time.
5. ``gat``: a whole mission with the GAT's greedy decoding, one more start (not for
   deadlines up to :data:`SHORT_DEADLINE_S`).
6. ``+rr``: ruin and recreate (:mod:`gcs.allocation.ruin_recreate`) from the best plan so
   far for the rest of the deadline, each improvement emitted as it is found (at most every
   :data:`EMIT_EVERY_S`).

Why no OR-Tools and no sampled GAT missions (the stages before 2026-12-18): on 8 unseen
5 x 50 instances, ruin and recreate for 0.5 s from the auction's bundles came out 4.0 %
below OR-Tools' guided local search given 5 s per setting (never above it), and on 3 x 20
and 2 x 10 within 0.3 % of it; with one second it leaves neither anything to add.

Plans are compared by makespan, then total cost, in the units of the matrix (metres or
seconds, :mod:`coopsar.costs`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs.allocation.base import IDLE, AllocationState
from gcs.allocation.instance import AllocationInstance

EXACT_SHARE = 0.6
"""Share of the time left given to the exact DP on small problems, tried right after the
classical plans: when it finishes the optimum is returned at once, else ruin and recreate
gets the rest."""

SHORT_DEADLINE_S = 0.2
"""Deadlines up to this skip the GAT's whole mission (tens of milliseconds at 5 x 50): ruin
and recreate does more with the time."""

EMIT_EVERY_S = 0.02
"""Least time between two improvements emitted by the ruin-and-recreate stage."""

_EPS = 1e-9


@dataclass(frozen=True)
class PlanProblem:
    """What a plan is asked for: the remaining min-max open-path problem.

    Attributes:
        dist: ``(N+M, N+M)`` costs, UAV rows first, then the ``M`` free tasks only.
        n_uavs: ``N``.
        offsets: ``(N,)`` cost each UAV has already flown (it counts in the makespan).
        needs: ``(N,)`` UAVs asking now (the GAT's first decision is theirs).
    """

    dist: NDArray[np.float64]
    n_uavs: int
    offsets: NDArray[np.float64]
    needs: NDArray[np.bool_]

    def __post_init__(self) -> None:
        p = self.n_uavs + self.n_tasks
        if self.dist.shape != (p, p):
            raise ValueError(f"plan problem: dist must be square ({p}, {p}), got {self.dist.shape}")
        if self.offsets.shape != (self.n_uavs,) or self.needs.shape != (self.n_uavs,):
            raise ValueError(f"plan problem: offsets and needs must have {self.n_uavs} entries")
        if not np.all(np.isfinite(self.dist)):
            raise ValueError("plan problem: some task is unreachable (inf cost)")

    @property
    def n_tasks(self) -> int:
        return self.dist.shape[0] - self.n_uavs

    @classmethod
    def from_state(cls, state: AllocationState) -> tuple[PlanProblem, NDArray[np.int64]]:
        """The problem of a decision epoch's free tasks, and the state's index of each."""
        free = np.flatnonzero(state.available())
        idx = np.concatenate([np.arange(state.n_uavs), state.n_uavs + free])
        prob = cls(state.dist[np.ix_(idx, idx)].copy(), state.n_uavs, state.travelled.astype(float), state.needs.copy())
        return prob, free

    def state(self) -> AllocationState:
        """The epoch as an allocator sees it: nothing visited or held."""
        m = self.n_tasks
        return AllocationState(self.dist, np.zeros(m, bool), np.full(m, IDLE), self.needs, self.offsets)

    def instance(self) -> AllocationInstance:
        return AllocationInstance(self.dist, self.n_uavs, "plan")


@dataclass
class PlanResult:
    """One plan (or the first decision) for a :class:`PlanProblem`.

    Attributes:
        routes: task indices (into the problem's tasks) each UAV visits, in order.
        makespan: largest ``offset + route cost`` (inf for an incomplete decision).
        total: sum of the UAVs' costs.
        method: what produced it: ``gat``, ``auction-bundles``, ``greedy``, ``auction``,
            ``matching``, ``gat-sample``, ``exact``, ``ortools(...)``, a ``+ls`` suffix
            when local search polished it.
        elapsed_s: seconds from the start of the search.
        complete: True when every task is in a route (False for the first decision).
    """

    routes: list[list[int]]
    makespan: float
    total: float
    method: str
    elapsed_s: float = 0.0
    complete: bool = True
    history: list[tuple[float, str, float]] = field(default_factory=list)

    def key(self) -> tuple[float, float]:
        return (round(self.makespan, 9), self.total)


def route_costs(problem: PlanProblem, routes: list[list[int]]) -> NDArray[np.float64]:
    """``offset + open-path cost`` of every route."""
    n, d = problem.n_uavs, problem.dist
    out = problem.offsets.astype(np.float64).copy()
    for u, r in enumerate(routes):
        if r:
            nodes = np.array([u] + [n + k for k in r])
            out[u] += float(d[nodes[:-1], nodes[1:]].sum())
    return out


def make_result(problem: PlanProblem, routes: list[list[int]], method: str, t0: float) -> PlanResult:
    """A complete plan's result, costed on ``problem``.

    Raises:
        ValueError: when ``routes`` is not a partition of the problem's tasks.
    """
    flat = sorted(int(k) for r in routes for k in r)
    if flat != list(range(problem.n_tasks)) or len(routes) != problem.n_uavs:
        raise ValueError(f"{method}: routes {routes} do not cover the {problem.n_tasks} tasks once each")
    per = route_costs(problem, routes)
    return PlanResult(
        [list(map(int, r)) for r in routes], float(per.max()), float(per.sum()), method, time.perf_counter() - t0
    )


class _Best:
    """The incumbent plan; emits every strict improvement."""

    def __init__(self, emit: Callable[[PlanResult], None], t0: float) -> None:
        self.emit, self.t0 = emit, t0
        self.plan: PlanResult | None = None
        self.history: list[tuple[float, str, float]] = []

    def offer(self, result: PlanResult) -> bool:
        cur = self.plan
        if cur is not None and not (
            result.makespan < cur.makespan - _EPS
            or (result.makespan <= cur.makespan + _EPS and result.total < cur.total - _EPS)
        ):
            return False
        self.history.append((round(result.elapsed_s, 6), result.method, result.makespan))
        result.history = list(self.history)
        self.plan = result
        self.emit(result)
        return True


def first_decision(problem: PlanProblem, gat: Any | None) -> list[list[int]] | None:
    """The GAT's greedy decision for the askers as one-task routes (None without a GAT)."""
    if gat is None:
        return None
    gat.reset()
    a = np.asarray(gat.allocate(problem.state()), dtype=np.int64)
    return [[int(k)] if k != IDLE else [] for k in a]


def fly(allocator: Any, problem: PlanProblem, deadline: float) -> list[list[int]] | None:
    """The routes of a whole mission flown with ``allocator`` from the problem's state, or None
    when the ``time.perf_counter()`` instant ``deadline`` passes first (checked every epoch)."""
    from gcs.allocation.env import AllocationEnv, EnvConfig

    env = AllocationEnv(problem.instance(), EnvConfig(strict=True))
    state = env.reset(problem.offsets)
    allocator.reset()
    done = False
    while not done:
        if time.perf_counter() > deadline:
            return None
        state, _, done, info = env.step(np.asarray(allocator.allocate(state), dtype=np.int64))
        if info.truncated:
            return None
    return env.routes


def search(
    problem: PlanProblem,
    deadline_s: float,
    emit: Callable[[PlanResult], None],
    gat: Any | None = None,
) -> PlanResult:
    """Run the stages of the module docstring until ``deadline_s`` seconds have passed.

    Args:
        problem: the remaining problem.
        deadline_s: budget in seconds, counted from this call.
        emit: called with the first decision and with every better complete plan.
        gat: a loaded :class:`~gcs.allocation.gat_allocator.GATAllocator`, or None to skip
            the learned stages.

    Returns:
        The best complete plan (the auction's bundles at least: that stage always runs).
    """
    from gcs.allocation import ruin_recreate
    from gcs.allocation.auction import AuctionAllocator
    from gcs.allocation.reference import SolveTimeout, exact_limit, solve_exact
    from gcs.allocation.registry import make_allocator

    t0 = time.perf_counter()
    end = t0 + deadline_s
    n, m = problem.n_uavs, problem.n_tasks
    best = _Best(emit, t0)
    if m == 0:
        best.offer(make_result(problem, [[] for _ in range(n)], "empty", t0))
        assert best.plan is not None
        return best.plan

    def left() -> float:
        return end - time.perf_counter()

    decision = first_decision(problem, gat)
    if decision is not None:
        emit(PlanResult(decision, float("inf"), float("inf"), "gat", time.perf_counter() - t0, complete=False))
    bundles = AuctionAllocator().bundles(problem.state())
    best.offer(make_result(problem, bundles, "auction-bundles", t0))
    if left() > 0:
        polished = ruin_recreate.polish(problem.dist, n, bundles, problem.offsets)
        best.offer(make_result(problem, polished, "auction-bundles+ls", t0))
    for name in ("greedy", "matching", "auction"):
        if left() <= 0:
            break
        routes = fly(make_allocator(name), problem, end)
        if routes is not None:
            best.offer(make_result(problem, routes, name, t0))
    if m <= exact_limit(n) and left() > 0:
        st, tt = problem.dist[:n, n:], problem.dist[n:, n:]
        try:
            plan = solve_exact(st, tt, problem.offsets, deadline=time.perf_counter() + EXACT_SHARE * left())
            best.offer(make_result(problem, plan.routes, "exact", t0))
            assert best.plan is not None
            return best.plan  # the optimum: nothing left to improve
        except SolveTimeout:
            pass
    if gat is not None and deadline_s > SHORT_DEADLINE_S and left() > 0:
        routes = fly(gat, problem, end)
        if routes is not None:
            best.offer(make_result(problem, routes, "gat", t0))
    if left() > 0:
        _ruin_and_recreate(problem, best, end, t0)
    assert best.plan is not None
    return best.plan


def _ruin_and_recreate(problem: PlanProblem, best: _Best, end: float, t0: float) -> None:
    """Stage 6: improve the incumbent until ``end``, offering each better plan on the way."""
    from gcs.allocation import ruin_recreate

    assert best.plan is not None
    method = f"{best.plan.method}+rr"
    last = [0.0]

    def better(routes: list[list[int]]) -> None:
        now = time.perf_counter()
        if now - last[0] >= EMIT_EVERY_S:
            last[0] = now
            best.offer(make_result(problem, routes, method, t0))

    routes = ruin_recreate.search(
        problem.dist, problem.n_uavs, best.plan.routes, problem.offsets, end, on_better=better
    )
    best.offer(make_result(problem, routes, method, t0))
