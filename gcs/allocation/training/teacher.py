"""The imitation teacher: a polished whole-mission plan, re-planned when the student deviates.

At the first epoch of an episode the teacher plans every remaining task: exact search for
two UAVs and at most :attr:`PlanTeacher.exact_max` free tasks, otherwise the bundle
auction polished by :func:`gcs.allocation.local_search.improve`. Each asking UAV's label
is the head of its route. When the executed actions leave the plan (the student sent a
UAV elsewhere), the plan is pruned of taken tasks and polished again from there, so the
labels always come from a good plan of the state the student actually reached (DAgger).
"""

from __future__ import annotations

import numpy as np

from gcs.allocation.auction import AuctionAllocator
from gcs.allocation.base import IDLE, AllocationState
from gcs.allocation.features import EpochBatch
from gcs.allocation.local_search import improve
from gcs.allocation.reference import solve_exact


def state_of(ep: EpochBatch, i: int) -> AllocationState:
    """Episode ``i`` of a batch as an :class:`AllocationState` (scaled units)."""
    held = ep.held[i].numpy().astype(np.int64)
    return AllocationState(
        ep.dist[i].numpy().astype(np.float64),
        ep.visited[i].numpy().copy(),
        np.where(held < 0, IDLE, held),
        ep.needs[i].numpy().copy(),
        ep.travelled[i].numpy().astype(np.float64),
    )


class PlanTeacher:
    """Labels for :func:`gcs.allocation.training.batch_env.run_batch` (call :meth:`start` per batch).

    Args:
        exact_max: largest free-task count solved exactly for two UAVs.
    """

    def __init__(self, exact_max: int = 10) -> None:
        self.exact_max = exact_max
        self.plans: list[list[list[int]] | None] = []

    def start(self, batch: int) -> None:
        self.plans = [None] * batch

    def plan(self, state: AllocationState, warm: list[list[int]] | None = None) -> list[list[int]]:
        """A polished plan of the state's free tasks (task indices per UAV)."""
        free = np.flatnonzero(state.available())
        n = state.n_uavs
        if n == 2 and 0 < free.size <= self.exact_max:
            st = state.uav_to_task()[:, free]
            tt = state.task_to_task()[np.ix_(free, free)]
            p = solve_exact(st, tt, state.travelled)
            return [[int(free[k]) for k in r] for r in p.routes]
        routes = warm if warm is not None else AuctionAllocator().bundles(state)
        return improve(state.dist, n, routes, state.travelled)

    def __call__(self, i: int, ep: EpochBatch) -> np.ndarray:
        return self.label(i, state_of(ep, i))

    def label(self, i: int, state: AllocationState) -> np.ndarray:
        """The teacher's task for every asking UAV of episode ``i`` (``-1``: none)."""
        free = state.available()
        plan = self.plans[i]
        if plan is None:
            plan = self.plan(state)
        else:
            deviated = False
            pruned = []
            for u, route in enumerate(plan):
                keep = []
                for pos, k in enumerate(route):
                    if free[k]:
                        keep.append(k)
                    elif not (pos == 0 and state.held[k] == u):
                        deviated = True
                pruned.append(keep)
            plan = self.plan(state, pruned) if deviated else pruned
        self.plans[i] = plan
        out = np.full(state.n_uavs, -1, dtype=np.int64)
        for u in np.flatnonzero(state.needs):
            if plan[u]:
                out[u] = plan[u][0]
        return out
