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

_PARALLEL = [False]


def set_parallel(enabled: bool) -> None:
    """Use numba's thread pool across vehicles (default off).

    Off by default: on a shared machine whose cores are busy, the pool's barrier waits cost
    more than the work (measured 2.4x slower at load 3.7 on 2 cores); on an idle multi-core
    machine turn it on (``numba.set_num_threads`` sets the pool size).
    """
    _PARALLEL[0] = bool(enabled)


def parallel_enabled() -> bool:
    return _PARALLEL[0]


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


_FASTMATH = {"nsz", "arcp", "contract", "afn"}
"""LLVM fast-math flags that keep ``inf`` semantics (no ``nnan``/``ninf``): misses are ``inf``."""

_TINY = 1e-300
_TINY32 = 1e-30
_NO_PLANES = np.zeros((0, 3))


@nb.njit(cache=True, inline="always")
def _culled(
    b: int, ox: float, oy: float, oz: float, c: float, s: float, lo: F64, hi: F64, planes: F64, cull_range: float
) -> bool:
    """True when no ray of the pattern can hit box ``b``.

    A box is culled when it lies farther than ``cull_range`` from the origin, or wholly on
    the outer side of one of the pattern's bounding planes (body-frame normals through
    the origin, turned by the yaw): the minimum of ``n . (corner - origin)`` over the
    box's corners is positive.
    """
    gx = max(lo[b, 0] - ox, 0.0, ox - hi[b, 0])
    gy = max(lo[b, 1] - oy, 0.0, oy - hi[b, 1])
    gz = max(lo[b, 2] - oz, 0.0, oz - hi[b, 2])
    if gx * gx + gy * gy + gz * gz > cull_range * cull_range:
        return True
    for p in range(planes.shape[0]):
        nx = c * planes[p, 0] - s * planes[p, 1]
        ny = s * planes[p, 0] + c * planes[p, 1]
        nz = planes[p, 2]
        m = min(nx * (lo[b, 0] - ox), nx * (hi[b, 0] - ox))
        m += min(ny * (lo[b, 1] - oy), ny * (hi[b, 1] - oy))
        m += min(nz * (lo[b, 2] - oz), nz * (hi[b, 2] - oz))
        if m > 0.0:
            return True
    return False


@nb.njit(cache=True, fastmath=_FASTMATH)
def _cast_pattern(
    ox: float,
    oy: float,
    oz: float,
    c: float,
    s: float,
    dirs: F64,
    lo: F64,
    hi: F64,
    ground_z: float,
    max_range: float,
    planes: F64,
    cull_range: float,
    inv: F64,
    best: F64,
) -> None:
    """Cast one turned ray pattern from one origin into ``best`` (``(K,)``).

    Box-major loop order with branch-free slab arithmetic so the inner loop over rays
    vectorises (AVX2). A zero direction component becomes ``1e-300``: its slab then either
    bounds nothing (origin inside the slab) or excludes the ray, which is the rule of
    :func:`coopsar.geometry.raycast`; only an origin within ~1e-290 m of that slab's plane
    (physically the plane itself) counts as inside it. Boxes that :func:`_culled` rules
    out are skipped (exactly: no ray of the pattern could reach them).
    """
    k = dirs.shape[0]
    for j in range(k):
        dx = c * dirs[j, 0] - s * dirs[j, 1]
        dy = s * dirs[j, 0] + c * dirs[j, 1]
        dz = dirs[j, 2]
        inv[0, j] = 1.0 / (dx if dx != 0.0 else _TINY)
        inv[1, j] = 1.0 / (dy if dy != 0.0 else _TINY)
        inv[2, j] = 1.0 / (dz if dz != 0.0 else _TINY)
        tg = (ground_z - oz) * inv[2, j]
        best[j] = tg if (dz < 0.0 and tg >= 0.0) else _INF
    for b in range(lo.shape[0]):
        if _culled(b, ox, oy, oz, c, s, lo, hi, planes, cull_range):
            continue
        lx, ly, lz = lo[b, 0] - ox, lo[b, 1] - oy, lo[b, 2] - oz
        hx, hy, hz = hi[b, 0] - ox, hi[b, 1] - oy, hi[b, 2] - oz
        for j in range(k):
            ix, iy, iz = inv[0, j], inv[1, j], inv[2, j]
            ax, bx = lx * ix, hx * ix
            ay, by = ly * iy, hy * iy
            az, bz = lz * iz, hz * iz
            tn = max(max(min(ax, bx), min(ay, by)), min(az, bz))
            tf = min(min(max(ax, bx), max(ay, by)), max(az, bz))
            t = max(tn, 0.0)
            hit = (tn <= tf) & (tf >= 0.0) & (t < best[j])
            best[j] = t if hit else best[j]
    for j in range(k):
        if best[j] > max_range:
            best[j] = _INF


@nb.njit(cache=True, fastmath=_FASTMATH)
def _cast_pattern32(
    ox: float,
    oy: float,
    oz: float,
    c: float,
    s: float,
    dirs: F64,
    lo: F64,
    hi: F64,
    ground_z: float,
    max_range: float,
    planes: F64,
    cull_range: float,
    inv: NDArray[np.float32],
    best32: NDArray[np.float32],
    best: F64,
) -> None:
    """:func:`_cast_pattern` with the slab arithmetic in float32 (8 rays per AVX2 op).

    Box corners are taken relative to the origin in float64 first, so the error is that of
    float32 on sensor-scale distances (about 1e-6 m at 10 m); the ground plane and the range
    limit are applied in float64.
    """
    k = dirs.shape[0]
    for j in range(k):
        dx = c * dirs[j, 0] - s * dirs[j, 1]
        dy = s * dirs[j, 0] + c * dirs[j, 1]
        dz = dirs[j, 2]
        inv[0, j] = np.float32(1.0 / (dx if dx != 0.0 else _TINY32))
        inv[1, j] = np.float32(1.0 / (dy if dy != 0.0 else _TINY32))
        inv[2, j] = np.float32(1.0 / (dz if dz != 0.0 else _TINY32))
        best32[j] = np.float32(_INF)
    zero = np.float32(0.0)
    for b in range(lo.shape[0]):
        if _culled(b, ox, oy, oz, c, s, lo, hi, planes, cull_range):
            continue
        lx, ly, lz = np.float32(lo[b, 0] - ox), np.float32(lo[b, 1] - oy), np.float32(lo[b, 2] - oz)
        hx, hy, hz = np.float32(hi[b, 0] - ox), np.float32(hi[b, 1] - oy), np.float32(hi[b, 2] - oz)
        for j in range(k):
            ix, iy, iz = inv[0, j], inv[1, j], inv[2, j]
            ax, bx = lx * ix, hx * ix
            ay, by = ly * iy, hy * iy
            az, bz = lz * iz, hz * iz
            tn = max(max(min(ax, bx), min(ay, by)), min(az, bz))
            tf = min(min(max(ax, bx), max(ay, by)), max(az, bz))
            t = max(tn, zero)
            hit = (tn <= tf) & (tf >= zero) & (t < best32[j])
            best32[j] = t if hit else best32[j]
    for j in range(k):
        dz = dirs[j, 2]
        r = float(best32[j])
        if dz < 0.0:
            tg = (ground_z - oz) / dz
            if 0.0 <= tg < r:
                r = tg
        best[j] = r if r <= max_range else _INF


@nb.njit(cache=True)
def _cast_body_rays_seq32(
    pos: F64,
    yaw: F64,
    dirs: F64,
    lo: F64,
    hi: F64,
    ground_z: float,
    max_range: float,
    planes: F64,
    cull_range: float,
    out: F64,
) -> None:
    k = dirs.shape[0]
    inv = np.empty((3, k), np.float32)
    b32 = np.empty(k, np.float32)
    for v in range(pos.shape[0]):
        c, s = math.cos(yaw[v]), math.sin(yaw[v])
        _cast_pattern32(
            pos[v, 0],
            pos[v, 1],
            pos[v, 2],
            c,
            s,
            dirs,
            lo,
            hi,
            ground_z,
            max_range,
            planes,
            cull_range,
            inv,
            b32,
            out[v],
        )


@nb.njit(cache=True, parallel=True)
def _cast_body_rays_par32(
    pos: F64,
    yaw: F64,
    dirs: F64,
    lo: F64,
    hi: F64,
    ground_z: float,
    max_range: float,
    planes: F64,
    cull_range: float,
    out: F64,
) -> None:
    k = dirs.shape[0]
    for v in nb.prange(pos.shape[0]):
        inv = np.empty((3, k), np.float32)
        b32 = np.empty(k, np.float32)
        c, s = math.cos(yaw[v]), math.sin(yaw[v])
        _cast_pattern32(
            pos[v, 0],
            pos[v, 1],
            pos[v, 2],
            c,
            s,
            dirs,
            lo,
            hi,
            ground_z,
            max_range,
            planes,
            cull_range,
            inv,
            b32,
            out[v],
        )


@nb.njit(cache=True, parallel=True)
def _cast_body_rays_par(
    pos: F64,
    yaw: F64,
    dirs: F64,
    lo: F64,
    hi: F64,
    ground_z: float,
    max_range: float,
    planes: F64,
    cull_range: float,
    out: F64,
) -> None:
    k = dirs.shape[0]
    for v in nb.prange(pos.shape[0]):
        inv = np.empty((3, k))
        c, s = math.cos(yaw[v]), math.sin(yaw[v])
        _cast_pattern(
            pos[v, 0], pos[v, 1], pos[v, 2], c, s, dirs, lo, hi, ground_z, max_range, planes, cull_range, inv, out[v]
        )


@nb.njit(cache=True)
def _cast_body_rays_seq(
    pos: F64,
    yaw: F64,
    dirs: F64,
    lo: F64,
    hi: F64,
    ground_z: float,
    max_range: float,
    planes: F64,
    cull_range: float,
    out: F64,
) -> None:
    inv = np.empty((3, dirs.shape[0]))
    for v in range(pos.shape[0]):
        c, s = math.cos(yaw[v]), math.sin(yaw[v])
        _cast_pattern(
            pos[v, 0], pos[v, 1], pos[v, 2], c, s, dirs, lo, hi, ground_z, max_range, planes, cull_range, inv, out[v]
        )


def bounding_planes(dirs_body: ArrayLike) -> F64:
    """Body-frame outward normals of planes through the origin that bound a ray pattern.

    Tries the planes that matter for the sensors here: ``x = 0`` (a forward camera), the
    horizontal plane (a level planar scan: both sides), and the left/right/top/bottom planes
    of a camera frustum through the pattern's extreme rays. Only planes with every ray on
    their inner side (``n . d <= 0``) are returned, so culling with them is exact.
    """
    d = np.asarray(dirs_body, dtype=np.float64).reshape(-1, 3)
    cand = [np.array([-1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -1.0])]
    fwd = d[:, 0] > 1e-9
    if fwd.all():
        yaw_max = float(np.max(d[:, 1] / d[:, 0]))
        yaw_min = float(np.min(d[:, 1] / d[:, 0]))
        el_max = float(np.max(d[:, 2] / d[:, 0]))
        el_min = float(np.min(d[:, 2] / d[:, 0]))
        cand += [
            np.array([-yaw_max, 1.0, 0.0]),
            np.array([yaw_min, -1.0, 0.0]),
            np.array([-el_max, 0.0, 1.0]),
            np.array([el_min, 0.0, -1.0]),
        ]
    keep = [n / np.linalg.norm(n) for n in cand if np.all(d @ n <= 1e-12)]
    return np.ascontiguousarray(np.array(keep, dtype=np.float64).reshape(-1, 3))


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
    planes: ArrayLike | None = None,
    cull_range: float = np.inf,
    single: bool = False,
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
        planes: optional ``(P, 3)`` body-frame bounding planes of the pattern
            (:func:`bounding_planes`) for exact box culling.
        cull_range: boxes farther than this from the origin are skipped (use it only when
            every hit beyond it would be discarded anyway).
        single: do the slab arithmetic in float32 (~1.4x faster; ranges within ~1e-6
            relative of the float64 result, which the sensors' noise dwarfs).
    """
    p = np.ascontiguousarray(np.asarray(pos, dtype=np.float64).reshape(-1, 3))
    y = np.ascontiguousarray(np.broadcast_to(np.asarray(yaw, dtype=np.float64), (p.shape[0],)))
    d = np.ascontiguousarray(np.asarray(dirs_body, dtype=np.float64).reshape(-1, 3))
    if out is None:
        out = np.empty((p.shape[0], d.shape[0]))
    if single:
        kernel = _cast_body_rays_par32 if parallel_enabled() else _cast_body_rays_seq32
    else:
        kernel = _cast_body_rays_par if parallel_enabled() else _cast_body_rays_seq
    pl = _NO_PLANES if planes is None else np.ascontiguousarray(np.asarray(planes, dtype=np.float64).reshape(-1, 3))
    cull = min(float(cull_range), float(max_range))
    kernel(p, y, d, _boxes(lo), _boxes(hi), float(ground_z), float(max_range), pl, cull, out)
    return out


def _boxes(a: ArrayLike) -> F64:
    return np.ascontiguousarray(np.asarray(a, dtype=np.float64).reshape(-1, 3))
