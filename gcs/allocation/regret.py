"""Exact regret of every first move in small two-UAV states (richer imitation labels).

A one-hot teacher label says which task is best, not how bad the others are. For two UAVs
and few free tasks the optimal makespan *after committing an asking UAV to each candidate
task* is cheap to get exactly, from three Held-Karp tables:

- ``G[S, k]``: the shortest open path covering task set ``S`` that starts at ``k`` (the
  distances are symmetric, so it is the free-start table's path ending at ``k``);
- ``F_u[S]``: UAV ``u``'s shortest open path from its node covering ``S``;

and then ``best(u, k) = min over S containing k of max(off_u + d(u, k) + G[S, k],
off_v + F_v[rest])`` for the peer ``v``, vectorised over all subsets. When both UAVs ask,
they are decoded in index order, so the second asker's values are conditioned on the first
asker's labelled task, as the imitation loss masks it.

The regret of a candidate is ``best(u, k) / min_k best(u, k) - 1``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from gcs.allocation.base import AllocationState
from gcs.allocation.reference import held_karp

MAX_FREE = 10
"""Largest free-task count for which regrets are computed (tables of 2^M rows)."""


def _path_table(first: NDArray[np.float64], tt: NDArray[np.float64]) -> NDArray[np.float64]:
    """``F[S]``: shortest open path from a start (``first`` = its distances) covering ``S``."""
    f = held_karp(first, tt)[0]
    return np.concatenate([[0.0], f[1:].min(axis=1)])


def exact_regrets(state: AllocationState, labels: NDArray[np.int64]) -> NDArray[np.float64] | None:
    """``(2, M)`` relative regret of each asking UAV taking each free task (NaN elsewhere).

    Args:
        state: a decision epoch with two UAVs.
        labels: the teacher's task per UAV (``-1``: none); a first asker's label
            conditions the second asker's regrets.

    Returns:
        None when the state is out of scope (not two UAVs, no or too many free tasks,
        asymmetric distances).
    """
    n = state.n_uavs
    free = np.flatnonzero(state.available())
    m = free.size
    if n != 2 or not 1 <= m <= MAX_FREE or not state.needs.any():
        return None
    tt = state.task_to_task()[np.ix_(free, free)]
    if not np.allclose(tt, tt.T):
        return None
    st = state.uav_to_task()[:, free]
    off = state.travelled
    full = (1 << m) - 1
    masks = np.arange(full + 1)
    g = held_karp(np.zeros(m), tt)[0]
    route = [off[u] + _path_table(st[u], tt) for u in range(n)]
    out = np.full((n, state.n_tasks), np.nan)
    committed: dict[int, int] = {}
    for u in np.flatnonzero(state.needs):
        v = 1 - u
        values = np.full(m, np.inf)
        for j in range(m):
            if j in committed.values():
                continue
            mine = (masks >> j) & 1 == 1
            cost_u = off[u] + st[u, j] + g[:, j]
            if v in committed:
                jv = committed[v]
                theirs = (masks >> jv) & 1 == 0
                cost_v = off[v] + st[v, jv] + g[full & ~masks, jv]
                ok = mine & theirs
            else:
                cost_v = route[v][full & ~masks]
                ok = mine
            values[j] = np.maximum(cost_u, cost_v)[ok].min()
        best = values.min()
        if not np.isfinite(best) or best <= 0:
            return None
        seen = np.isfinite(values)
        out[u, free[seen]] = values[seen] / best - 1.0
        lab = int(labels[u])
        if lab >= 0 and lab in free:
            committed[u] = int(np.flatnonzero(free == lab)[0])
    return out
