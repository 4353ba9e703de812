"""Sequential single-item auction with bundles and min-max bids.

Each epoch the free tasks are auctioned one at a time. Every UAV bids on every task the
length its whole path would have if it appended that task to its bundle: distance flown
(``travelled``, which includes the leg in flight) plus its bundle's path plus the leg to
the task, so bids are proportional to path cost. The lowest bid over all (UAV, task)
pairs wins the round; rounds repeat until every free task is in a bundle. The UAVs that
asked then fly to the first task of their bundle; bundles are re-auctioned at the next
epoch (a centralised stand-in for consensus-based bundle auctions). A UAV that asked
but won nothing waits (``IDLE``) and bids again at the next epoch; waiting costs no
distance.
"""

from __future__ import annotations

import numpy as np

from gcs.allocation.base import IDLE, AllocationState, Assignment


class AuctionAllocator:
    """Sequential single-item auction (SSI) with the MiniMax bidding rule.

    Args:
        bundle: build whole bundles (default). With ``False`` only the UAVs that asked bid,
            one item each, with bid ``travelled + distance`` (plain single-item auction).
    """

    name = "auction"

    def __init__(self, bundle: bool = True) -> None:
        self.bundle = bundle

    def reset(self) -> None:
        """Bundles are rebuilt at every epoch; nothing to forget."""

    def allocate(self, state: AllocationState) -> Assignment:
        out = np.full(state.n_uavs, IDLE, dtype=np.int64)
        if not state.available().any() or not state.needs.any():
            return out
        won = self.bundles(state)
        for u in np.flatnonzero(state.needs):
            if won[u]:
                out[u] = won[u][0]
        return out

    def bundles(self, state: AllocationState) -> list[list[int]]:
        """The bundle (ordered free tasks) each UAV wins in this epoch's auction."""
        n = state.n_uavs
        free = state.available()
        d = state.dist
        bidders = np.arange(n) if self.bundle else np.flatnonzero(state.needs)
        length = state.travelled.astype(np.float64).copy()
        last = np.arange(n)
        first = np.full(n, IDLE, dtype=np.int64)
        won: list[list[int]] = [[] for _ in range(n)]
        open_tasks = free.copy()
        while open_tasks.any():
            tasks = np.flatnonzero(open_tasks)
            bids = length[bidders, None] + d[last[bidders][:, None], n + tasks[None, :]]
            if not self.bundle:
                bids[first[bidders] != IDLE, :] = np.inf
                if not np.isfinite(bids).any():
                    break
            i, j = np.unravel_index(int(np.argmin(bids)), bids.shape)
            u, k = int(bidders[i]), int(tasks[j])
            length[u] = bids[i, j]
            last[u] = n + k
            if first[u] == IDLE:
                first[u] = k
            won[u].append(k)
            open_tasks[k] = False
        return won
