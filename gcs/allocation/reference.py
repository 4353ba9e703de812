"""Reference solver for the whole min-max open-path routing problem (the yardstick).

Given start nodes, per-UAV distance already flown and the free tasks, find routes that
visit every task once and minimise the makespan: the largest distance one UAV flies
(open paths: no return home), ties broken by total distance.

- :func:`solve_exact`: exact dynamic programming, Held-Karp per UAV over task subsets,
  then an optimal split of the tasks between UAVs. Used up to :func:`exact_limit` tasks
  (12, or 13 for two UAVs: 2x10 and the shipped scenarios).
- :func:`solve_ortools`: OR-Tools routing for larger instances, an open-path model (every
  route ends at a dummy node at zero cost) with a distance dimension and a global span
  cost; several (span coefficient, guided-local-search lambda) settings are tried, each
  warm-started from the best classical allocation, and the best is kept.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from gcs.allocation.base import IDLE, AllocationState, Assignment

EXACT_MAX_TASKS = 12
"""Largest task count solved exactly for any UAV count (2^12 subsets per UAV)."""

EXACT_MAX_TASKS_TWO = 13
"""Largest task count solved exactly for two UAVs (the split needs no subset enumeration)."""

SETTINGS: tuple[tuple[int, float], ...] = ((1, 1.0), (10, 1.0))
"""(global span cost coefficient, guided local search lambda) pairs tried by OR-Tools."""

_SCALE = 1000.0


@dataclass
class Plan:
    """Routes of a solution.

    Attributes:
        routes: task indices (into the problem's task list) of each UAV, in order.
        per_uav: total distance of each UAV (its offset plus its route).
        makespan: ``per_uav.max()``.
        method: "exact", "ortools(c=..,lambda=..)" or "warm-start".
    """

    routes: list[list[int]]
    per_uav: NDArray[np.float64]
    makespan: float
    method: str


def route_lengths(
    start_to_task: NDArray[np.float64], task_to_task: NDArray[np.float64], offsets: NDArray[np.float64], routes
) -> NDArray[np.float64]:
    """Offset plus open-path length of every route."""
    out = np.asarray(offsets, dtype=np.float64).copy()
    for u, r in enumerate(routes):
        if r:
            out[u] += start_to_task[u, r[0]] + sum(task_to_task[a, b] for a, b in itertools.pairwise(r))
    return out


def _plan(start_to_task, task_to_task, offsets, routes, method: str) -> Plan:
    per = route_lengths(start_to_task, task_to_task, offsets, routes)
    return Plan([list(map(int, r)) for r in routes], per, float(per.max()), method)


class SolveTimeout(TimeoutError):
    """An exact search passed its deadline (anytime use: the caller keeps its best plan)."""


def _check(deadline: float | None, s: int) -> None:
    if deadline is not None and s & 63 == 0 and time.perf_counter() > deadline:
        raise SolveTimeout("exact search passed its deadline")


def held_karp(
    first: NDArray[np.float64], tt: NDArray[np.float64], deadline: float | None = None
) -> tuple[NDArray, NDArray]:
    """``f[S, j]``: shortest open path from the start through set ``S`` ending at ``j``, and its parents.

    Args:
        first: ``(M,)`` distance from the start to each task.
        tt: ``(M, M)`` task-to-task distances.
        deadline: a ``time.perf_counter()`` instant after which :class:`SolveTimeout` is raised.
    """
    m = len(first)
    full = 1 << m
    f = np.full((full, m), np.inf)
    parent = np.full((full, m), -1, dtype=np.int64)
    for j in range(m):
        f[1 << j, j] = first[j]
    bits = np.array([[(s >> j) & 1 for j in range(m)] for s in range(full)], dtype=bool)
    for s in range(1, full):
        _check(deadline, s)
        row = f[s]
        if not np.isfinite(row).any():
            continue
        cand = row[:, None] + tt  # from i in s to j
        for j in np.flatnonzero(~bits[s]):
            i = int(np.argmin(cand[:, j]))
            t = s | (1 << j)
            if cand[i, j] < f[t, j]:
                f[t, j] = cand[i, j]
                parent[t, j] = i
    return f, parent


def _unwind(f: NDArray, parent: NDArray, s: int) -> list[int]:
    if s == 0:
        return []
    j = int(np.argmin(f[s]))
    out = []
    while s:
        out.append(j)
        i = int(parent[s, j])
        s &= ~(1 << j)
        j = i
    return out[::-1]


def exact_limit(n_uavs: int) -> int:
    """Largest task count :func:`solve_exact` accepts for ``n_uavs`` UAVs."""
    return EXACT_MAX_TASKS_TWO if n_uavs <= 2 else EXACT_MAX_TASKS


def solve_exact(
    start_to_task: NDArray[np.float64],
    task_to_task: NDArray[np.float64],
    offsets: NDArray[np.float64] | None = None,
    deadline: float | None = None,
) -> Plan:
    """Optimal min-max open-path routes (makespan first, then total distance).

    Args:
        start_to_task: ``(N, M)`` distance from each UAV's start to each task.
        task_to_task: ``(M, M)`` distances between tasks.
        offsets: ``(N,)`` distance each UAV has already flown (default zeros).
        deadline: a ``time.perf_counter()`` instant; past it :class:`SolveTimeout` is raised.

    Raises:
        ValueError: when ``M`` exceeds :data:`EXACT_MAX_TASKS`.
        SolveTimeout: when ``deadline`` passes before the search ends.
    """
    n, m = start_to_task.shape
    if m > exact_limit(n):
        raise ValueError(f"exact search handles at most {exact_limit(n)} tasks for {n} UAVs, got {m}")
    off = np.zeros(n) if offsets is None else np.asarray(offsets, dtype=np.float64)
    if m == 0:
        return Plan([[] for _ in range(n)], off.copy(), float(off.max()), "exact")
    full = 1 << m
    tables = [held_karp(start_to_task[u], task_to_task, deadline) for u in range(n)]
    g = np.stack([off[u] + np.concatenate([[0.0], tables[u][0][1:].min(axis=1)]) for u in range(n)])
    totals = np.stack([np.concatenate([[0.0], tables[u][0][1:].min(axis=1)]) for u in range(n)])
    masks = np.arange(full)
    # h[k][S] = (makespan, total) of the best split of S among UAVs 0..k; choice[k][S] = UAV k's subset.
    h_mk, h_tot = g[0].copy(), totals[0].copy()
    choices = []
    for k in range(1, n):
        new_mk = np.empty(full)
        new_tot = np.empty(full)
        choice = np.empty(full, dtype=np.int64)
        for s in range(full):
            _check(deadline, s)
            sub = masks[(masks & ~s) == 0]
            mk = np.maximum(h_mk[s & ~sub], g[k][sub])
            tot = h_tot[s & ~sub] + totals[k][sub]
            key = np.lexsort((tot, np.round(mk, 9)))[0]
            new_mk[s], new_tot[s], choice[s] = mk[key], tot[key], sub[key]
        h_mk, h_tot = new_mk, new_tot
        choices.append(choice)
    subsets = [0] * n
    s = full - 1
    for k in range(n - 1, 0, -1):
        subsets[k] = int(choices[k - 1][s])
        s &= ~subsets[k]
    subsets[0] = s
    routes = [_unwind(tables[u][0], tables[u][1], subsets[u]) for u in range(n)]
    return _plan(start_to_task, task_to_task, off, routes, "exact")


def solve_ortools(
    start_to_task: NDArray[np.float64],
    task_to_task: NDArray[np.float64],
    offsets: NDArray[np.float64] | None = None,
    time_limit_s: float = 5.0,
    settings: tuple[tuple[int, float], ...] = SETTINGS,
    initial: list[list[int]] | None = None,
) -> Plan:
    """Best min-max routes found by OR-Tools over ``settings`` (each run ``time_limit_s``).

    The model: nodes ``0..M-1`` are tasks, ``M..M+N-1`` the UAV starts, ``M+N`` a dummy end
    reached at zero cost (open paths). The distance dimension's start cumul of UAV ``u``
    is fixed to its offset, so the global span (max end minus min start) is the makespan up
    to a constant. ``initial`` routes (for example the best classical allocation) seed
    every run and are kept if nothing beats them.
    """
    from ortools.constraint_solver import pywrapcp, routing_enums_pb2

    n, m = start_to_task.shape
    off = np.zeros(n) if offsets is None else np.asarray(offsets, dtype=np.float64)
    if m == 0:
        return Plan([[] for _ in range(n)], off.copy(), float(off.max()), "ortools")
    size = m + n + 1
    cost = np.zeros((size, size))
    cost[:m, :m] = task_to_task
    cost[m : m + n, :m] = start_to_task
    cost[:m, m : m + n] = 1e6  # never fly back into a start
    cost[m : m + n, m : m + n] = 1e6
    cost[m + n, :] = 1e6
    cost[:, m + n] = 0.0
    icost = np.round(cost * _SCALE).astype(np.int64).tolist()
    best: Plan | None = None
    if initial is not None:
        best = _plan(start_to_task, task_to_task, off, initial, "warm-start")
    for coef, lam in settings:
        manager = pywrapcp.RoutingIndexManager(size, n, list(range(m, m + n)), [m + n] * n)
        routing = pywrapcp.RoutingModel(manager)

        def arc(i: int, j: int, manager=manager) -> int:
            return icost[manager.IndexToNode(i)][manager.IndexToNode(j)]

        cb = routing.RegisterTransitCallback(arc)
        routing.SetArcCostEvaluatorOfAllVehicles(cb)
        horizon = int(_SCALE * (off.max() + cost[cost < 1e6].sum() + 1))
        routing.AddDimension(cb, 0, horizon, False, "distance")
        dim = routing.GetDimensionOrDie("distance")
        for u in range(n):
            dim.CumulVar(routing.Start(u)).SetValue(round(off[u] * _SCALE))
        dim.SetGlobalSpanCostCoefficient(coef)
        params = pywrapcp.DefaultRoutingSearchParameters()
        params.first_solution_strategy = routing_enums_pb2.FirstSolutionStrategy.PATH_CHEAPEST_ARC
        params.local_search_metaheuristic = routing_enums_pb2.LocalSearchMetaheuristic.GUIDED_LOCAL_SEARCH
        params.guided_local_search_lambda_coefficient = lam
        params.time_limit.FromMilliseconds(int(time_limit_s * 1000))
        routing.CloseModelWithParameters(params)
        solution = None
        if best is not None:
            seed = routing.ReadAssignmentFromRoutes([list(r) for r in best.routes], True)
            if seed is not None:
                solution = routing.SolveFromAssignmentWithParameters(seed, params)
        if solution is None:
            solution = routing.SolveWithParameters(params)
        if solution is None:
            continue
        routes = []
        for u in range(n):
            idx, r = routing.Start(u), []
            idx = solution.Value(routing.NextVar(idx))
            while not routing.IsEnd(idx):
                r.append(manager.IndexToNode(idx))
                idx = solution.Value(routing.NextVar(idx))
            routes.append(r)
        plan = _plan(start_to_task, task_to_task, off, routes, f"ortools(c={coef},lambda={lam})")
        if best is None or (plan.makespan, plan.per_uav.sum()) < (best.makespan - 1e-9, best.per_uav.sum()):
            best = plan
    if best is None:
        raise RuntimeError("OR-Tools found no solution")
    return best


def solve(
    start_to_task: NDArray[np.float64],
    task_to_task: NDArray[np.float64],
    offsets: NDArray[np.float64] | None = None,
    time_limit_s: float = 5.0,
    initial: list[list[int]] | None = None,
) -> Plan:
    """Exact search when ``M <= exact_limit(N)``, otherwise :func:`solve_ortools`."""
    if start_to_task.shape[1] <= exact_limit(start_to_task.shape[0]):
        return solve_exact(start_to_task, task_to_task, offsets)
    return solve_ortools(start_to_task, task_to_task, offsets, time_limit_s, initial=initial)


class ReferenceAllocator:
    """Follows the reference solver's routes; re-solves when the mission leaves the plan.

    At the first epoch the whole remaining problem is solved from the state (UAV rows,
    ``travelled`` as offsets, free tasks); later epochs hand out the next task of each
    asking UAV's route. If that task is no longer free, or an asking UAV's route is empty
    while tasks remain free, the plan is recomputed from the current state.

    Args:
        time_limit_s: OR-Tools time per setting on large instances.
    """

    name = "reference"

    def __init__(self, time_limit_s: float = 5.0) -> None:
        self.time_limit_s = time_limit_s
        self._queues: list[list[int]] | None = None

    def reset(self) -> None:
        self._queues = None

    def _solve(self, state: AllocationState) -> None:
        free = np.flatnonzero(state.available())
        st = state.uav_to_task()[:, free]
        tt = state.task_to_task()[np.ix_(free, free)]
        plan = solve(st, tt, state.travelled, self.time_limit_s)
        self._queues = [[int(free[k]) for k in r] for r in plan.routes]

    def _consistent(self, state: AllocationState) -> bool:
        if self._queues is None or len(self._queues) != state.n_uavs:
            return False  # first epoch, or a UAV joined or left the team: plan again
        free = state.available()
        for u in np.flatnonzero(state.needs):
            q = self._queues[u]
            if (q and not free[q[0]]) or (not q and free.any() and not any(self._queues)):
                return False
        return True

    def allocate(self, state: AllocationState) -> Assignment:
        out = np.full(state.n_uavs, IDLE, dtype=np.int64)
        if not state.available().any():
            return out
        if not self._consistent(state):
            self._solve(state)
        assert self._queues is not None
        for u in np.flatnonzero(state.needs):
            if self._queues[u]:
                out[u] = self._queues[u].pop(0)
        return out
