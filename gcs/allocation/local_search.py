"""Local search for min-max open-path routes: relocate, swap and 2-opt moves.

Used to polish a plan (for example the bundle auction's) into a strong teacher for the
GAT's imitation phase, and by the anytime planner (:mod:`gcs.allocation.planner`). The
objective is lexicographic: makespan first, then total cost. Routes start at each UAV's
row of ``dist`` with its ``offset`` already flown. ``dist`` may be asymmetric (the time
cost model charges a task's dwell on arrival): every move is priced in its direction.
"""

from __future__ import annotations

import time

import numpy as np
from numpy.typing import NDArray

_EPS = 1e-9


def route_cost(dist: NDArray[np.float64], start: int, route: list[int], n: int, offset: float) -> float:
    """Offset plus the open-path length from ``start`` through task indices ``route``."""
    if not route:
        return float(offset)
    nodes = np.array([start] + [n + k for k in route])
    return float(offset + dist[nodes[:-1], nodes[1:]].sum())


def _better(a: tuple[float, float], b: tuple[float, float]) -> bool:
    return a[0] < b[0] - _EPS or (a[0] <= b[0] + _EPS and a[1] < b[1] - _EPS)


def improve(
    dist: NDArray[np.float64],
    n: int,
    routes: list[list[int]],
    offsets: NDArray[np.float64],
    max_passes: int = 200,
    deadline: float | None = None,
) -> list[list[int]]:
    """Best-improvement local search; returns new routes (the input is not modified).

    Moves, evaluated in O(1) each: relocate a task to any position of any route, swap two
    tasks of different routes, reverse a segment of one route (open-path 2-opt).

    Args:
        deadline: a ``time.perf_counter()`` instant; the search stops after the pass that
            crosses it (anytime use), returning the best routes so far.
    """
    routes = [list(r) for r in routes]
    costs = np.array([route_cost(dist, u, r, n, offsets[u]) for u, r in enumerate(routes)])
    for _ in range(max_passes):
        if deadline is not None and time.perf_counter() > deadline:
            break
        cur = (float(costs.max()), float(costs.sum()))
        best: tuple[tuple[float, float], tuple] | None = None
        nodes = [np.array([u] + [n + k for k in r]) for u, r in enumerate(routes)]
        for a, ra in enumerate(routes):
            na = nodes[a]
            for i in range(len(ra)):
                prev, node = na[i], na[i + 1]
                nxt = na[i + 2] if i + 2 < len(na) else -1
                gain = dist[prev, node] + (dist[node, nxt] - dist[prev, nxt] if nxt >= 0 else 0.0)
                cost_a = costs[a] - gain
                for b in range(len(routes)):
                    if b == a:
                        nb = np.delete(na, i + 1)
                        base_b = cost_a
                    else:
                        nb = nodes[b]
                        base_b = costs[b]
                    # insert after position j of nb (j = 0 is right after the start)
                    left = nb
                    right = np.append(nb[1:], -1)
                    add = dist[left, node] + np.where(right >= 0, dist[node, np.maximum(right, 0)], 0.0)
                    add -= np.where(right >= 0, dist[left, np.maximum(right, 0)], 0.0)
                    new_b = base_b + add
                    if b == a:
                        others = np.delete(costs, a)
                        rest = others.max() if others.size else 0.0
                        mk = np.maximum(rest, new_b)
                        tot = costs.sum() - costs[a] + new_b
                    else:
                        others = np.delete(costs, [a, b])
                        rest = others.max() if others.size else 0.0
                        mk = np.maximum(np.maximum(rest, cost_a), new_b)
                        tot = costs.sum() - costs[a] - costs[b] + cost_a + new_b
                    j = int(np.lexsort((tot, np.round(mk, 9)))[0])
                    cand = (float(mk[j]), float(tot[j]))
                    if _better(cand, cur) and (best is None or _better(cand, best[0])):
                        best = (cand, ("move", a, i, b, j))
        for a in range(len(routes)):
            for b in range(a + 1, len(routes)):
                na, nb = nodes[a], nodes[b]
                if len(na) < 2 or len(nb) < 2:
                    continue
                for i in range(1, len(na)):
                    pa, xa = na[i - 1], na[i]
                    sa = na[i + 1] if i + 1 < len(na) else -1
                    pb, xb = nb[:-1], nb[1:]
                    sb = np.append(nb[2:], -1)
                    ca = costs[a] - dist[pa, xa] + dist[pa, xb]
                    if sa >= 0:
                        ca = ca - dist[xa, sa] + dist[xb, sa]
                    cb = costs[b] - dist[pb, xb] + dist[pb, xa]
                    cb = cb + np.where(sb >= 0, dist[xa, np.maximum(sb, 0)] - dist[xb, np.maximum(sb, 0)], 0.0)
                    others = np.delete(costs, [a, b])
                    rest = others.max() if others.size else 0.0
                    mk = np.maximum(np.maximum(rest, ca), cb)
                    tot = costs.sum() - costs[a] - costs[b] + ca + cb
                    j = int(np.lexsort((tot, np.round(mk, 9)))[0])
                    cand = (float(mk[j]), float(tot[j]))
                    if _better(cand, cur) and (best is None or _better(cand, best[0])):
                        best = (cand, ("swap", a, i - 1, b, j))
        for a in range(len(routes)):
            na = nodes[a]
            length = len(na)
            if length < 3:
                continue
            # reverse na[i..j], 1 <= i < j <= length-1
            ii, jj = np.triu_indices(length, k=1)
            keep = ii >= 1
            ii, jj = ii[keep], jj[keep]
            after = np.where(jj + 1 < length, na[np.minimum(jj + 1, length - 1)], -1)
            delta = dist[na[ii - 1], na[jj]] - dist[na[ii - 1], na[ii]]
            delta += np.where(after >= 0, dist[na[ii], np.maximum(after, 0)] - dist[na[jj], np.maximum(after, 0)], 0.0)
            # the reversed segment itself, priced in both directions (asymmetric costs: dwell on arrival)
            fwd = np.concatenate([[0.0], np.cumsum(dist[na[:-1], na[1:]])])
            bwd = np.concatenate([[0.0], np.cumsum(dist[na[1:], na[:-1]])])
            delta += (bwd[jj] - bwd[ii]) - (fwd[jj] - fwd[ii])
            new_a = costs[a] + delta
            others = np.delete(costs, a)
            rest = others.max() if others.size else 0.0
            mk = np.maximum(rest, new_a)
            tot = costs.sum() - costs[a] + new_a
            j = int(np.lexsort((tot, np.round(mk, 9)))[0])
            cand = (float(mk[j]), float(tot[j]))
            if _better(cand, cur) and (best is None or _better(cand, best[0])):
                best = (cand, ("rev", a, int(ii[j]), int(jj[j]), 0))
        if best is None:
            break
        kind, a, i, b, j = best[1]
        if kind == "move":
            task = routes[a].pop(i)
            routes[b].insert(j, task)
        elif kind == "swap":
            routes[a][i], routes[b][j] = routes[b][j], routes[a][i]
        else:
            routes[a][i - 1 : b] = routes[a][i - 1 : b][::-1]
        for u in {a, b} if kind != "rev" else {a}:
            costs[u] = route_cost(dist, u, routes[u], n, offsets[u])
    return routes
