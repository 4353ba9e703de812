"""One-step optimal matching: a minimum-cost assignment recomputed at every epoch."""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from gcs.allocation.base import IDLE, AllocationState, Assignment


class MatchingAllocator:
    """Minimum total distance matching of UAVs to free tasks (scipy's Hungarian solver).

    It is recomputed after each completed task, i.e. at every decision epoch. All UAVs
    take part: a UAV in flight is matched from the node it is flying to, so its next task
    is reserved in the matching, and only the UAVs that asked receive their match. That
    keeps a UAV that asks from grabbing a task a busy peer will reach much sooner.
    """

    name = "matching"

    def reset(self) -> None:
        """Matching keeps no plan."""

    def allocate(self, state: AllocationState) -> Assignment:
        out = np.full(state.n_uavs, IDLE, dtype=np.int64)
        free = np.flatnonzero(state.available())
        if free.size == 0 or not state.needs.any():
            return out
        cost = state.uav_to_task()[:, free]
        rows, cols = linear_sum_assignment(cost)
        if not np.isin(np.flatnonzero(state.needs), rows).all():
            # More UAVs than free tasks: match the askers first among themselves.
            askers = np.flatnonzero(state.needs)
            r, c = linear_sum_assignment(cost[askers])
            rows, cols = askers[r], c
        for u, c in zip(rows.tolist(), cols.tolist(), strict=True):
            if state.needs[u]:
                out[u] = free[c]
        return out
