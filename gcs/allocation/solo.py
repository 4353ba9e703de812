"""The route of a UAV flying alone: nothing to allocate, only an order to choose.

The GAT is trained on teams of 2 to 5 UAVs. With one UAV every team feature is constant
(it reaches every task first and owns the whole territory), the network is outside what it
learned, and on sapience it flew 88.7 graph metres where 46.5 suffice. A lone UAV's task
order is a shortest open path instead: exact (Held-Karp, :func:`reference.solve_exact`) up
to :data:`EXACT_MAX` free tasks, otherwise the bundle auction's order polished by
:func:`local_search.improve` (relocate and 2-opt, milliseconds).
"""

from __future__ import annotations

import numpy as np

from gcs.allocation.auction import AuctionAllocator
from gcs.allocation.base import IDLE, AllocationState, Assignment
from gcs.allocation.local_search import improve
from gcs.allocation.reference import solve_exact

EXACT_MAX = 13
"""Largest free-task count ordered exactly (2^13 x 13 states, as the reference solver does for two UAVs)."""


class SoloRoute:
    """Plans the lone UAV's order once and hands it out task by task; re-plans if the mission leaves it."""

    def __init__(self) -> None:
        self._queue: list[int] | None = None

    def reset(self) -> None:
        self._queue = None

    def _plan(self, state: AllocationState) -> list[int]:
        free = np.flatnonzero(state.available())
        if free.size == 0:
            return []
        if free.size <= EXACT_MAX:
            st = state.uav_to_task()[:, free]
            tt = state.task_to_task()[np.ix_(free, free)]
            plan = solve_exact(st, tt, state.travelled)
            return [int(free[k]) for k in plan.routes[0]]
        routes = AuctionAllocator().bundles(state)
        return list(improve(state.dist, 1, routes, state.travelled)[0])

    def allocate(self, state: AllocationState) -> Assignment:
        """``state`` must have exactly one UAV row."""
        if state.n_uavs != 1:
            raise ValueError(f"SoloRoute plans for one UAV, got {state.n_uavs}")
        out = np.full(1, IDLE, dtype=np.int64)
        if not state.needs[0]:
            return out
        free = state.available()
        if not self._queue or not free[self._queue[0]]:
            self._queue = self._plan(state)
        if self._queue:
            out[0] = self._queue.pop(0)
        return out
