"""The route of a UAV flying alone: nothing to allocate, only an order to choose.

The GAT is trained on teams of 2 to 5 UAVs. With one UAV every team feature is constant
(it reaches every task first and owns the whole territory), the network is outside what it
learned, and on sapience it flew 88.7 graph metres where 46.5 suffice. A lone UAV's task
order is a shortest open path instead: exact (Held-Karp, :class:`reference.ReferenceAllocator`) up
to :data:`EXACT_MAX` free tasks, otherwise the bundle auction's order polished by
:func:`local_search.improve` (relocate and 2-opt, milliseconds).
"""

from __future__ import annotations

from gcs.allocation.auction import AuctionAllocator
from gcs.allocation.base import AllocationState, Assignment
from gcs.allocation.local_search import improve
from gcs.allocation.reference import ReferenceAllocator, exact_limit

EXACT_MAX = exact_limit(1)
"""Largest free-task count ordered exactly (13: 2^13 x 13 states, a fraction of a second)."""


class SoloRoute(ReferenceAllocator):
    """The reference allocator's plan-and-follow for one UAV, with a fast heuristic past the exact limit.

    The reference would hand larger instances to OR-Tools for seconds per setting, on the
    server's event loop; a lone UAV's order is polished by local search instead.
    """

    name = "solo"

    def _solve(self, state: AllocationState) -> None:
        if int(state.available().sum()) <= EXACT_MAX:
            super()._solve(state)
            return
        routes = AuctionAllocator().bundles(state)
        self._queues = [list(improve(state.dist, 1, routes, state.travelled)[0])]

    def allocate(self, state: AllocationState) -> Assignment:
        """``state`` must have exactly one UAV row."""
        if state.n_uavs != 1:
            raise ValueError(f"SoloRoute plans for one UAV, got {state.n_uavs}")
        return super().allocate(state)
