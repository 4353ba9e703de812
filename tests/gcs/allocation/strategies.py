"""Hypothesis strategies: random connected weighted graphs as allocation instances."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import shortest_path

from gcs.allocation.instance import AllocationInstance


def random_instance(seed: int, n_uavs: int, n_tasks: int) -> AllocationInstance:
    """Shortest paths of a random connected graph (a random tree plus random chords)."""
    rng = np.random.default_rng(seed)
    p = n_uavs + n_tasks + int(rng.integers(0, 4))
    pts = rng.uniform(0, 20, size=(p, 2))
    w = np.zeros((p, p))
    order = rng.permutation(p)
    for i in range(1, p):
        a, b = order[i], order[int(rng.integers(0, i))]
        w[a, b] = w[b, a] = np.linalg.norm(pts[a] - pts[b]) + 0.1
    for _ in range(p):
        a, b = rng.integers(0, p, size=2)
        if a != b:
            w[a, b] = w[b, a] = np.linalg.norm(pts[a] - pts[b]) + 0.1
    d = shortest_path(csr_matrix(w), directed=False)
    idx = rng.permutation(p)[: n_uavs + n_tasks]
    return AllocationInstance(d[np.ix_(idx, idx)], n_uavs, f"random#{seed}", seed)


@st.composite
def instances(draw, max_uavs: int = 5, max_tasks: int = 14) -> AllocationInstance:
    n = draw(st.integers(1, max_uavs))
    m = draw(st.integers(1, max_tasks))
    return random_instance(draw(st.integers(0, 2**31 - 1)), n, m)
