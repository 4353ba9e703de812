"""Greedy nearest-task allocation: every UAV that asks flies to the closest free task."""

from __future__ import annotations

import numpy as np

from gcs.allocation.base import IDLE, AllocationState, Assignment


class GreedyAllocator:
    """Nearest free task by shortest-path distance.

    When several UAVs ask at once, the globally closest (UAV, task) pair is fixed first,
    then the next closest among the rest, so no task is given twice. UAVs that did not ask
    keep their current tasks; a UAV gets ``IDLE`` only when no task is free.
    """

    name = "greedy"

    def reset(self) -> None:
        """Greedy keeps no plan."""

    def allocate(self, state: AllocationState) -> Assignment:
        out = np.full(state.n_uavs, IDLE, dtype=np.int64)
        cost = state.uav_to_task().copy()
        cost[:, ~state.available()] = np.inf
        cost[~state.needs, :] = np.inf
        while np.isfinite(cost).any():
            u, k = np.unravel_index(int(np.argmin(cost)), cost.shape)
            out[u] = k
            cost[u, :] = np.inf
            cost[:, k] = np.inf
        return out
