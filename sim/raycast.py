"""Batched ray casting against axis-aligned boxes and the ground plane (numba).

The semantics are those of :func:`coopsar.geometry.raycast` (slab test; a ray that starts
inside a box has range 0; misses are ``inf``; hits beyond ``max_range`` are misses), which
the tests check ray by ray. Two additions the sensors need: the ground plane ``z =
ground_z`` is a surface when ``ground_z`` is finite, and :func:`cast_body_rays` turns one
set of body-frame directions by each vehicle's yaw, so a whole batch of vehicles x rays is
one parallel kernel call with no Python loop per vehicle.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
from numpy.typing import ArrayLike, NDArray

F64 = NDArray[np.float64]

_INF = np.inf


@nb.njit(cache=True, inline="always")
def _slab_axis(o: float, d: float, lo: float, hi: float, t0: float, t1: float) -> tuple[float, float]:
    """Clip the interval ``[t0, t1]`` by one slab; an empty result has ``t0 > t1``."""
    if d == 0.0:
        if o < lo or o > hi:
            return 1.0, -1.0
        return t0, t1
    inv = 1.0 / d
    ta = (lo - o) * inv
    tb = (hi - o) * inv
    if ta > tb:
        ta, tb = tb, ta
    return max(t0, ta), min(t1, tb)


@nb.njit(cache=True, inline="always")
def ray_first_hit(
    ox: float,
    oy: float,
    oz: float,
    dx: float,
    dy: float,
    dz: float,
    lo: F64,
    hi: F64,
    ground_z: float,
    max_range: float,
) -> float:
    """Range to the first surface along one ray (``inf`` on a miss or beyond ``max_range``)."""
    best = _INF
    for b in range(lo.shape[0]):
        t0, t1 = _slab_axis(ox, dx, lo[b, 0], hi[b, 0], -_INF, _INF)
        if t0 > t1:
            continue
        t0, t1 = _slab_axis(oy, dy, lo[b, 1], hi[b, 1], t0, t1)
        if t0 > t1:
            continue
        t0, t1 = _slab_axis(oz, dz, lo[b, 2], hi[b, 2], t0, t1)
        if t0 > t1 or t1 < 0.0:
            continue
        t = max(t0, 0.0)
        if t < best:
            best = t
    if dz < 0.0 and oz >= ground_z:
        t = (ground_z - oz) / dz
        if t < best:
            best = t
    if best > max_range:
        return _INF
    return best


@nb.njit(cache=True, parallel=True)
def _cast_rays(o: F64, d: F64, lo: F64, hi: F64, ground_z: float, max_range: float, out: F64) -> None:
    for i in nb.prange(o.shape[0]):
        out[i] = ray_first_hit(o[i, 0], o[i, 1], o[i, 2], d[i, 0], d[i, 1], d[i, 2], lo, hi, ground_z, max_range)


@nb.njit(cache=True, parallel=True)
def _cast_body_rays(
    pos: F64, yaw: F64, dirs: F64, lo: F64, hi: F64, ground_z: float, max_range: float, out: F64
) -> None:
    n_veh = pos.shape[0]
    k = dirs.shape[0]
    for idx in nb.prange(n_veh * k):
        v = idx // k
        j = idx - v * k
        c = math.cos(yaw[v])
        s = math.sin(yaw[v])
        bx, by, bz = dirs[j, 0], dirs[j, 1], dirs[j, 2]
        out[v, j] = ray_first_hit(
            pos[v, 0], pos[v, 1], pos[v, 2], c * bx - s * by, s * bx + c * by, bz, lo, hi, ground_z, max_range
        )


def cast_rays(
    origins: ArrayLike,
    dirs: ArrayLike,
    lo: ArrayLike,
    hi: ArrayLike,
    max_range: float = np.inf,
    ground_z: float = -np.inf,
) -> F64:
    """Range along each unit ray ``(R, 3)`` to the first box (or ground) surface: ``(R,)``.

    Args:
        origins: ``(R, 3)`` world-frame origins.
        dirs: ``(R, 3)`` unit directions.
        lo: ``(B, 3)`` box minimum corners; hi: ``(B, 3)`` maximum corners.
        max_range: hits beyond this are misses (``inf``).
        ground_z: height of a ground plane that downward rays hit; ``-inf`` for none (the
            semantics of :func:`coopsar.geometry.raycast`).
    """
    o = np.ascontiguousarray(np.asarray(origins, dtype=np.float64).reshape(-1, 3))
    d = np.ascontiguousarray(np.asarray(dirs, dtype=np.float64).reshape(-1, 3))
    o, d = (np.ascontiguousarray(a) for a in np.broadcast_arrays(o, d))
    out = np.empty(o.shape[0])
    _cast_rays(o, d, _boxes(lo), _boxes(hi), float(ground_z), float(max_range), out)
    return out


def cast_body_rays(
    pos: ArrayLike,
    yaw: ArrayLike,
    dirs_body: ArrayLike,
    lo: ArrayLike,
    hi: ArrayLike,
    max_range: float = np.inf,
    ground_z: float = -np.inf,
    out: F64 | None = None,
) -> F64:
    """Cast one body-frame ray pattern from each of ``V`` vehicles: ranges ``(V, K)``.

    Args:
        pos: ``(V, 3)`` sensor origins, world frame.
        yaw: ``(V,)`` vehicle yaws (CCW from +x); the pattern is turned about z only.
        dirs_body: ``(K, 3)`` unit directions in the body frame (FLU).
        lo, hi: ``(B, 3)`` box corners.
        max_range: hits beyond this are ``inf``.
        ground_z: ground plane height (``-inf``: none).
        out: optional ``(V, K)`` float64 buffer to fill.
    """
    p = np.ascontiguousarray(np.asarray(pos, dtype=np.float64).reshape(-1, 3))
    y = np.ascontiguousarray(np.broadcast_to(np.asarray(yaw, dtype=np.float64), (p.shape[0],)))
    d = np.ascontiguousarray(np.asarray(dirs_body, dtype=np.float64).reshape(-1, 3))
    if out is None:
        out = np.empty((p.shape[0], d.shape[0]))
    _cast_body_rays(p, y, d, _boxes(lo), _boxes(hi), float(ground_z), float(max_range), out)
    return out


def _boxes(a: ArrayLike) -> F64:
    return np.ascontiguousarray(np.asarray(a, dtype=np.float64).reshape(-1, 3))
