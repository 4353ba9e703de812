"""Ruin-and-recreate search for min-max open-path routes: the anytime planner's long stage.

The local search of :mod:`gcs.allocation.local_search` stops at the first local optimum,
and OR-Tools' guided local search needs seconds on 50 tasks to get out of it. This module
keeps going until its deadline: each iteration *ruins* the incumbent (removes a few tasks
that lie near each other, half the time round a task of the longest route, which is the
one the makespan is made of), *recreates* it (puts each removed task back where it raises
the makespan least, then the total), and polishes the result with a complete local search
(relocate and swap between any routes, the tail exchange ``2-opt*`` between two routes,
reversal inside one). A result replaces the current routes when it is better, or a little
worse while the threshold lasts (it starts at :data:`THRESHOLD` of the makespan and falls
to zero at the deadline), so that the search can leave a local optimum; the best routes
seen are returned. The scheme is the ruin-and-recreate family of Schrimpf et al. (2000)
and the string removals of Christiaens and Vanden Berghe (2020), on our lexicographic
objective (makespan, then total cost).

The kernels are numba functions (cached on disk, compiled once per machine; the planner
worker warms them up before its first request), so an iteration on a 5 x 50 problem takes
tens of microseconds and a one-second deadline holds thousands of them. Costs may be
asymmetric (the time model charges a task's dwell on arrival): every move is priced in its
direction. UAV ``u`` starts at row ``u`` of ``dist`` with ``offsets[u]`` already flown;
task ``k`` is row ``n + k``.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable

import numba as nb
import numpy as np
from numpy.typing import NDArray

THRESHOLD = 0.03
"""Largest relative makespan increase an iteration may keep, at the start (falls to 0)."""

RUIN_SHARE = 0.4
"""Most tasks one ruin removes, as a share of the tasks (at least :data:`RUIN_LEAST`)."""

RUIN_LEAST = 8

REASSIGN_MAX_UAVS = 6
"""Largest team whose every hand-over of whole routes is tried (6! = 720 orders)."""

DESCENT_MOVES = 50
"""Most moves one descent applies, per task."""

SETTLED_LEAST = 1000
"""The search stops before its deadline once the best routes have not improved for as many
iterations as it took to find them, and for at least this many: on unseen 5 x 50 problems
the last improvement of a one-second search came within its first 0.24 s, so the rest of
the second only kept a core busy beside the server (and the UAVs waited for nothing)."""

CHUNK = 25
"""Iterations per kernel call between two looks at the clock."""

_EPS = 1e-9


@nb.njit(cache=True)
def _better(mk: float, tot: float, mk0: float, tot0: float) -> bool:
    return mk < mk0 - _EPS or (mk <= mk0 + _EPS and tot < tot0 - _EPS)


@nb.njit(cache=True)
def _node(routes: NDArray[np.int64], u: int, i: int, n: int) -> int:
    """Row of ``dist`` of position ``i`` of route ``u`` (0 is the UAV's start)."""
    return u if i == 0 else n + routes[u, i - 1]


@nb.njit(cache=True)
def _route_cost(dist, routes, lens, offsets, u: int, n: int) -> float:
    c = offsets[u]
    prev = u
    for i in range(lens[u]):
        nxt = n + routes[u, i]
        c += dist[prev, nxt]
        prev = nxt
    return c


@nb.njit(cache=True)
def _route_costs(dist, routes, lens, offsets, n: int, costs) -> None:
    """Fill ``costs`` with every route's cost."""
    for u in range(costs.shape[0]):
        costs[u] = _route_cost(dist, routes, lens, offsets, u, n)


@nb.njit(cache=True)
def _recost(dist, routes, lens, costs, offsets, n: int, a: int, b: int) -> None:
    """Price again the two routes ``a`` and ``b`` a move has changed."""
    costs[a] = _route_cost(dist, routes, lens, offsets, a, n)
    costs[b] = _route_cost(dist, routes, lens, offsets, b, n)


@nb.njit(cache=True)
def _max_except(costs, a: int, b: int) -> float:
    out = -np.inf
    for u in range(costs.shape[0]):
        if u != a and u != b and costs[u] > out:
            out = costs[u]
    return out


@nb.njit(cache=True)
def _insert(routes, lens, u: int, pos: int, task: int) -> None:
    for i in range(lens[u], pos, -1):
        routes[u, i] = routes[u, i - 1]
    routes[u, pos] = task
    lens[u] += 1


@nb.njit(cache=True)
def _remove(routes, lens, u: int, pos: int) -> int:
    task = routes[u, pos]
    for i in range(pos, lens[u] - 1):
        routes[u, i] = routes[u, i + 1]
    lens[u] -= 1
    return task


@nb.njit(cache=True)
def _insert_delta(dist, routes, lens, u: int, j: int, x: int, n: int) -> float:
    """Added cost of putting task row ``x`` after position ``j`` of route ``u``."""
    left = _node(routes, u, j, n)
    add = dist[left, x]
    if j < lens[u]:
        right = n + routes[u, j]
        add += dist[x, right] - dist[left, right]
    return add


@nb.njit(cache=True)
def _relocate(dist, routes, lens, costs, offsets, n: int) -> bool:
    """Apply the best single-task move (any route to any route); False when none improves."""
    nu = costs.shape[0]
    mk0, tot0 = costs.max(), costs.sum()
    best_mk, best_tot = mk0, tot0
    move = (-1, -1, -1, -1)
    for a in range(nu):
        for i in range(lens[a]):
            x = n + routes[a, i]
            prev = _node(routes, a, i, n)
            gain = dist[prev, x]
            if i + 1 < lens[a]:
                nxt = n + routes[a, i + 1]
                gain += dist[x, nxt] - dist[prev, nxt]
            ca = costs[a] - gain
            task = _remove(routes, lens, a, i)  # price insertions against the route without it
            for b in range(nu):
                base = ca if b == a else costs[b]
                rest = _max_except(costs, a, b)
                for j in range(lens[b] + 1):
                    if b == a and j == i:
                        continue
                    cb = base + _insert_delta(dist, routes, lens, b, j, x, n)
                    mk = max(rest, cb) if b == a else max(rest, ca, cb)
                    tot = tot0 - costs[a] + cb if b == a else tot0 - costs[a] - costs[b] + ca + cb
                    if _better(mk, tot, best_mk, best_tot):
                        best_mk, best_tot, move = mk, tot, (a, i, b, j)
            _insert(routes, lens, a, i, task)
    if move[0] < 0:
        return False
    a, i, b, j = move
    task = _remove(routes, lens, a, i)
    _insert(routes, lens, b, j, task)
    _recost(dist, routes, lens, costs, offsets, n, a, b)
    return True


@nb.njit(cache=True)
def _swap(dist, routes, lens, costs, offsets, n: int) -> bool:
    """Apply the best exchange of two tasks of different routes; False when none improves."""
    nu = costs.shape[0]
    mk0, tot0 = costs.max(), costs.sum()
    best_mk, best_tot = mk0, tot0
    move = (-1, -1, -1, -1)
    for a in range(nu):
        for b in range(a + 1, nu):
            rest = _max_except(costs, a, b)
            for i in range(lens[a]):
                pa, xa = _node(routes, a, i, n), n + routes[a, i]
                sa = n + routes[a, i + 1] if i + 1 < lens[a] else -1
                for j in range(lens[b]):
                    pb, xb = _node(routes, b, j, n), n + routes[b, j]
                    sb = n + routes[b, j + 1] if j + 1 < lens[b] else -1
                    ca = costs[a] - dist[pa, xa] + dist[pa, xb]
                    if sa >= 0:
                        ca += dist[xb, sa] - dist[xa, sa]
                    cb = costs[b] - dist[pb, xb] + dist[pb, xa]
                    if sb >= 0:
                        cb += dist[xa, sb] - dist[xb, sb]
                    mk = max(rest, ca, cb)
                    tot = tot0 - costs[a] - costs[b] + ca + cb
                    if _better(mk, tot, best_mk, best_tot):
                        best_mk, best_tot, move = mk, tot, (a, i, b, j)
    if move[0] < 0:
        return False
    a, i, b, j = move
    routes[a, i], routes[b, j] = routes[b, j], routes[a, i]
    _recost(dist, routes, lens, costs, offsets, n, a, b)
    return True


@nb.njit(cache=True)
def _prefix(dist, routes, lens, u: int, n: int, out) -> None:
    """``out[i]``: cost from the start of route ``u`` to its position ``i`` (``out[0] = 0``)."""
    out[0] = 0.0
    for i in range(1, lens[u] + 1):
        out[i] = out[i - 1] + dist[_node(routes, u, i - 1, n), n + routes[u, i - 1]]


@nb.njit(cache=True)
def _tails(dist, routes, lens, costs, offsets, n: int) -> bool:
    """Apply the best tail exchange (``2-opt*``) between two routes; False when none improves.

    Route ``a`` keeps its first ``i`` tasks and takes ``b``'s tasks after its ``j``-th, and
    the other way round: long routes hand their ends to short ones.
    """
    nu = costs.shape[0]
    m = routes.shape[1]
    mk0, tot0 = costs.max(), costs.sum()
    best_mk, best_tot = mk0, tot0
    move = (-1, -1, -1, -1)
    pa = np.empty(m + 1)
    pb = np.empty(m + 1)
    for a in range(nu):
        _prefix(dist, routes, lens, a, n, pa)
        la = lens[a]
        for b in range(a + 1, nu):
            _prefix(dist, routes, lens, b, n, pb)
            lb = lens[b]
            rest = _max_except(costs, a, b)
            for i in range(la + 1):
                ea = _node(routes, a, i, n)
                for j in range(lb + 1):
                    if (i == la and j == lb) or (i == 0 and j == 0 and la == 0 and lb == 0):
                        continue
                    eb = _node(routes, b, j, n)
                    ca = offsets[a] + pa[i]
                    if j < lb:
                        ca += dist[ea, n + routes[b, j]] + pb[lb] - pb[j + 1]
                    cb = offsets[b] + pb[j]
                    if i < la:
                        cb += dist[eb, n + routes[a, i]] + pa[la] - pa[i + 1]
                    mk = max(rest, ca, cb)
                    tot = tot0 - costs[a] - costs[b] + ca + cb
                    if _better(mk, tot, best_mk, best_tot):
                        best_mk, best_tot, move = mk, tot, (a, i, b, j)
    if move[0] < 0:
        return False
    a, i, b, j = move
    ta = routes[a, i : lens[a]].copy()
    tb = routes[b, j : lens[b]].copy()
    routes[a, i : i + tb.shape[0]] = tb
    routes[b, j : j + ta.shape[0]] = ta
    lens[a], lens[b] = i + tb.shape[0], j + ta.shape[0]
    _recost(dist, routes, lens, costs, offsets, n, a, b)
    return True


@nb.njit(cache=True)
def _reverse(dist, routes, lens, costs, offsets, n: int) -> bool:
    """Apply the best reversal of a stretch of one route; False when none improves."""
    nu = costs.shape[0]
    m = routes.shape[1]
    mk0, tot0 = costs.max(), costs.sum()
    best_mk, best_tot = mk0, tot0
    move = (-1, -1, -1)
    fwd = np.empty(m + 1)
    bwd = np.empty(m + 1)
    for a in range(nu):
        la = lens[a]
        if la < 2:
            continue
        _prefix(dist, routes, lens, a, n, fwd)
        bwd[0] = 0.0
        bwd[1] = 0.0
        for t in range(2, la + 1):
            bwd[t] = bwd[t - 1] + dist[n + routes[a, t - 1], n + routes[a, t - 2]]
        rest = _max_except(costs, a, a)
        for i in range(1, la):
            p = _node(routes, a, i - 1, n)
            xi = n + routes[a, i - 1]
            for k in range(i + 1, la + 1):
                xk = n + routes[a, k - 1]
                delta = dist[p, xk] - dist[p, xi] + (bwd[k] - bwd[i]) - (fwd[k] - fwd[i])
                if k < la:
                    s = n + routes[a, k]
                    delta += dist[xi, s] - dist[xk, s]
                ca = costs[a] + delta
                mk = max(rest, ca)
                tot = tot0 + delta
                if _better(mk, tot, best_mk, best_tot):
                    best_mk, best_tot, move = mk, tot, (a, i, k)
    if move[0] < 0:
        return False
    a, i, k = move
    routes[a, i - 1 : k] = routes[a, i - 1 : k][::-1].copy()
    costs[a] = _route_cost(dist, routes, lens, offsets, a, n)
    return True


@nb.njit(cache=True)
def _reassign(dist, routes, lens, costs, offsets, n: int, perms) -> bool:
    """Apply the best hand-over of whole routes between UAVs, each flown the better way round
    (``perms``: every order of the UAVs, or none on large teams); False when none improves.

    Two UAVs trading routes is a tail exchange, but three in a ring is no sequence of
    improving moves of the others: each step worsens somebody's route first.
    """
    nu = costs.shape[0]
    if perms.shape[0] == 0:
        return False
    fwd, bwd = np.zeros(nu), np.zeros(nu)
    for r in range(nu):
        for i in range(1, lens[r]):
            a, b = n + routes[r, i - 1], n + routes[r, i]
            fwd[r] += dist[a, b]
            bwd[r] += dist[b, a]
    mk0, tot0 = costs.max(), costs.sum()
    best_mk, best_tot, best_p = mk0, tot0, -1
    for p in range(perms.shape[0]):
        mk, tot = -np.inf, 0.0
        for u in range(nu):
            r = perms[p, u]
            c = offsets[u]
            if lens[r] > 0:  # flown either way round, from the new start
                c += min(dist[u, n + routes[r, 0]] + fwd[r], dist[u, n + routes[r, lens[r] - 1]] + bwd[r])
            mk = max(mk, c)
            tot += c
        if _better(mk, tot, best_mk, best_tot):
            best_mk, best_tot, best_p = mk, tot, p
    if best_p < 0:
        return False
    old, old_lens = routes.copy(), lens.copy()
    for u in range(nu):
        r = perms[best_p, u]
        ln = old_lens[r]
        lens[u] = ln
        routes[u, :] = old[r, :]
        if ln > 0 and dist[u, n + old[r, ln - 1]] + bwd[r] < dist[u, n + old[r, 0]] + fwd[r]:
            routes[u, :ln] = old[r, :ln][::-1].copy()
    _route_costs(dist, routes, lens, offsets, n, costs)
    return True


@nb.njit(cache=True)
def _descend(dist, routes, lens, costs, offsets, n: int, perms) -> None:
    """Local search to a local optimum of all five neighbourhoods.

    Every applied move improves (makespan, total) strictly, so the descent ends; the cap of
    :data:`DESCENT_MOVES` moves per task only guards against a mispriced move cycling.
    """
    for _ in range(DESCENT_MOVES * (routes.shape[1] + 1)):
        if _relocate(dist, routes, lens, costs, offsets, n):
            continue
        if _swap(dist, routes, lens, costs, offsets, n):
            continue
        if _tails(dist, routes, lens, costs, offsets, n):
            continue
        if _reverse(dist, routes, lens, costs, offsets, n):
            continue
        if not _reassign(dist, routes, lens, costs, offsets, n, perms):
            return


@nb.njit(cache=True)
def _find(routes, lens, task: int) -> tuple[int, int]:
    for u in range(lens.shape[0]):
        for i in range(lens[u]):
            if routes[u, i] == task:
                return u, i
    return -1, -1


@nb.njit(cache=True)
def _ruin(dist, routes, lens, costs, n: int, near, most: int, removed) -> int:
    """Remove a seed task and its nearest neighbours (2 to ``most`` tasks); returns how many."""
    m = near.shape[0]
    u = int(np.argmax(costs)) if np.random.random() < 0.5 else -1  # half the time, a task the makespan is made of
    seed = routes[u, np.random.randint(lens[u])] if u >= 0 and lens[u] > 0 else np.random.randint(m)
    count = np.random.randint(2, most + 1)
    for r in range(count):
        task = near[seed, r]
        v, i = _find(routes, lens, task)
        _remove(routes, lens, v, i)
        removed[r] = task
    return count


@nb.njit(cache=True)
def _recreate(dist, routes, lens, costs, offsets, n: int, removed, count: int) -> None:
    """Put each removed task (in random order) where the makespan, then the total, grows least."""
    nu = costs.shape[0]
    _route_costs(dist, routes, lens, offsets, n, costs)
    order = np.random.permutation(count)
    for r in order:
        x = n + removed[r]
        best_mk, best_add = np.inf, np.inf
        bu, bj = -1, -1
        for u in range(nu):
            rest = _max_except(costs, u, u)
            for j in range(lens[u] + 1):
                add = _insert_delta(dist, routes, lens, u, j, x, n)
                mk = max(rest, costs[u] + add)
                if mk < best_mk - _EPS or (mk <= best_mk + _EPS and add < best_add):
                    best_mk, best_add, bu, bj = mk, add, u, j
        _insert(routes, lens, bu, bj, removed[r])
        costs[bu] += best_add


@nb.njit(cache=True)
def _iterate(dist, n, offsets, near, most, perms, cur, cur_lens, best, best_lens, iters, threshold, seed) -> int:
    """``iters`` ruin-recreate-descend iterations from ``cur``; updates ``cur`` and ``best`` in place.

    Returns how many iterations improved the best routes.
    """
    np.random.seed(seed)
    nu = cur.shape[0]
    costs = np.empty(nu)
    _route_costs(dist, cur, cur_lens, offsets, n, costs)
    best_costs = np.empty(nu)
    _route_costs(dist, best, best_lens, offsets, n, best_costs)
    removed = np.empty(most, np.int64)
    gains = 0
    for _ in range(iters):
        cand, cand_lens = cur.copy(), cur_lens.copy()
        cc = costs.copy()
        count = _ruin(dist, cand, cand_lens, cc, n, near, most, removed)
        _recreate(dist, cand, cand_lens, cc, offsets, n, removed, count)
        _descend(dist, cand, cand_lens, cc, offsets, n, perms)
        mk, tot = cc.max(), cc.sum()
        if _better(mk, tot, costs.max(), costs.sum()) or mk <= costs.max() * (1.0 + threshold):
            cur[:], cur_lens[:], costs[:] = cand, cand_lens, cc
        if _better(mk, tot, best_costs.max(), best_costs.sum()):
            best[:], best_lens[:], best_costs[:] = cand, cand_lens, cc
            gains += 1
    return gains


def _pack(routes: list[list[int]], m: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    arr = np.full((len(routes), max(m, 1)), -1, dtype=np.int64)
    for u, r in enumerate(routes):
        arr[u, : len(r)] = r
    return arr, np.array([len(r) for r in routes], dtype=np.int64)


def _unpack(arr: NDArray[np.int64], lens: NDArray[np.int64]) -> list[list[int]]:
    return [[int(k) for k in arr[u, : lens[u]]] for u in range(arr.shape[0])]


def _orders(n: int) -> NDArray[np.int64]:
    """Every order of ``n`` UAVs for :func:`_reassign`, up to :data:`REASSIGN_MAX_UAVS` (none above)."""
    if n > REASSIGN_MAX_UAVS:
        return np.zeros((0, n), dtype=np.int64)
    return np.array(list(itertools.permutations(range(n))), dtype=np.int64).reshape(-1, n)


def _ruin_most(m: int) -> int:
    """Most tasks one ruin of an ``m``-task problem removes (:data:`RUIN_SHARE`, :data:`RUIN_LEAST`)."""
    return int(min(m, max(RUIN_LEAST, round(RUIN_SHARE * m))))


def _neighbours(dist: NDArray[np.float64], n: int) -> NDArray[np.int64]:
    """Each task's tasks by symmetric distance, itself first."""
    tt = dist[n:, n:]
    sym = tt + tt.T
    np.fill_diagonal(sym, -1.0)
    return np.argsort(sym, axis=1, kind="stable").astype(np.int64)


def polish(
    dist: NDArray[np.float64],
    n: int,
    routes: list[list[int]],
    offsets: NDArray[np.float64],
) -> list[list[int]]:
    """The routes at a local optimum of relocate, swap, tail exchange and reversal."""
    m = dist.shape[0] - n
    arr, lens = _pack(routes, m)
    dist, offsets = np.ascontiguousarray(dist, dtype=np.float64), np.asarray(offsets, dtype=np.float64)
    costs = np.empty(n)
    _route_costs(dist, arr, lens, offsets, n, costs)
    if m:
        _descend(dist, arr, lens, costs, offsets, n, _orders(n))
    return _unpack(arr, lens)


def iterate(
    dist: NDArray[np.float64],
    n: int,
    routes: list[list[int]],
    offsets: NDArray[np.float64],
    iterations: int,
    seed: int = 0,
    threshold: float = THRESHOLD,
) -> list[list[int]]:
    """The best routes after a fixed number of iterations at a fixed threshold (no clock:
    the same arguments give the same routes; for tests and experiments)."""
    m = dist.shape[0] - n
    dist, offsets = np.ascontiguousarray(dist, dtype=np.float64), np.asarray(offsets, dtype=np.float64)
    cur, lens = _pack(routes, m)
    best, best_lens = cur.copy(), lens.copy()
    most = _ruin_most(m)
    if m >= 2:
        _iterate(
            dist,
            n,
            offsets,
            _neighbours(dist, n),
            most,
            _orders(n),
            cur,
            lens,
            best,
            best_lens,
            iterations,
            threshold,
            seed,
        )
    return _unpack(best, best_lens)


def search(
    dist: NDArray[np.float64],
    n: int,
    routes: list[list[int]],
    offsets: NDArray[np.float64],
    deadline: float,
    seed: int = 0,
    on_better: Callable[[list[list[int]]], None] | None = None,
) -> list[list[int]]:
    """Ruin and recreate from ``routes`` until the ``time.perf_counter()`` instant ``deadline``.

    Args:
        dist: ``(n + m, n + m)`` costs, UAV rows first.
        n: number of UAVs.
        routes: a complete plan (task indices ``0..m-1`` per UAV) to start from.
        offsets: ``(n,)`` cost each UAV has already flown.
        deadline: when to stop at the latest (checked every :data:`CHUNK` iterations); it
            stops earlier once settled (:data:`SETTLED_LEAST`).
        seed: random seed (the search is deterministic for a given number of chunks).
        on_better: called with the best routes after each chunk that improved them (an
            anytime caller keeps them in case it has to stop listening).

    Returns:
        The best routes found: the input polished to a local optimum at least, never worse.
    """
    dist = np.ascontiguousarray(dist, dtype=np.float64)
    offsets = np.asarray(offsets, dtype=np.float64)
    m = dist.shape[0] - n
    if m < 2:
        return polish(dist, n, routes, offsets)
    start = time.perf_counter()
    cur, cur_lens = _pack(polish(dist, n, routes, offsets), m)
    best, best_lens = cur.copy(), cur_lens.copy()
    near = _neighbours(dist, n)
    perms = _orders(n)
    most = _ruin_most(m)
    chunk, last_gain = 0, 0
    while (now := time.perf_counter()) < deadline and chunk - last_gain < max(SETTLED_LEAST // CHUNK, last_gain):
        span = max(deadline - start, 1e-9)
        threshold = THRESHOLD * max(0.0, (deadline - now) / span)
        gains = _iterate(
            dist, n, offsets, near, most, perms, cur, cur_lens, best, best_lens, CHUNK, threshold, seed + chunk
        )
        chunk += 1
        if gains:
            last_gain = chunk
            if on_better is not None:
                on_better(_unpack(best, best_lens))
    return _unpack(best, best_lens)


def warm_up() -> None:
    """Compile (or load from numba's disk cache) every kernel, on a tiny problem.

    The planner worker calls it before it reports ready, and the set-up script once, so
    that no request pays the first compilation (about 10 s).
    """
    rng = np.random.default_rng(0)
    pts = rng.random((6, 2))
    dist = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
    iterate(dist, 2, [[0, 1], [2, 3]], np.zeros(2), 2)  # by count: a clock may run out before the first compile ends
