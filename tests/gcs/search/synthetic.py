"""Synthetic clouds with known answers: the surfaces of boxes, sampled on a grid, with noise."""

from __future__ import annotations

import numpy as np

from coopsar.geometry import Boxes
from coopsar.objects import object_parts
from coopsar.scenario import Clutter, Scenario, Target

_FACES = [(0, -1), (0, 1), (1, -1), (1, 1), (2, 1)]  # (axis, side): every face but the bottom


def box_surface(
    lo: np.ndarray, hi: np.ndarray, step: float, faces: list[tuple[int, int]] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Grid points on the chosen faces of one box, and each point's outward normal (its view)."""
    pts, nrm = [], []
    for axis, side in faces or _FACES:
        a, b = [k for k in range(3) if k != axis]
        ua = np.arange(lo[a], hi[a] + 1e-9, step)
        ub = np.arange(lo[b], hi[b] + 1e-9, step)
        ga, gb = np.meshgrid(ua, ub, indexing="ij")
        p = np.zeros((ga.size, 3))
        p[:, a], p[:, b] = ga.ravel(), gb.ravel()
        p[:, axis] = hi[axis] if side > 0 else lo[axis]
        n = np.zeros_like(p)
        n[:, axis] = side
        pts.append(p)
        nrm.append(n)
    return np.concatenate(pts), np.concatenate(nrm)


def structure_cloud(s: Scenario, step: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """The floor (inside the walls) and every structure box's faces."""
    b = Boxes.from_scenario(s)
    inner_lo, inner_hi = b.lo.min(axis=0), b.hi.max(axis=0)
    gx, gy = np.meshgrid(np.arange(inner_lo[0], inner_hi[0], step), np.arange(inner_lo[1], inner_hi[1], step))
    floor = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, s.arena.min[2])], axis=1)
    pts, nrm = [floor], [np.tile([0.0, 0.0, 1.0], (floor.shape[0], 1))]
    for lo, hi in zip(b.lo, b.hi, strict=True):
        p, n = box_surface(lo, hi, step)
        pts.append(p)
        nrm.append(n)
    return np.concatenate(pts), np.concatenate(nrm)


def object_cloud(
    obj: Target | Clutter, step: float = 0.04, faces: list[tuple[int, int]] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Points on the object's parts (the chosen faces of each)."""
    lo, hi = object_parts(obj)
    both = [box_surface(lo[i], hi[i], step, faces) for i in range(lo.shape[0])]
    return np.concatenate([p for p, _ in both]), np.concatenate([n for _, n in both])


def scene_cloud(
    s: Scenario, objects: list[Target | Clutter], noise: float, seed: int, faces: list[tuple[int, int]] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Structure plus objects, with Gaussian noise of ``noise`` metres on every coordinate."""
    parts = [structure_cloud(s)] + [object_cloud(o, faces=faces) for o in objects]
    pts = np.concatenate([p for p, _ in parts])
    views = np.concatenate([n for _, n in parts])
    rng = np.random.default_rng(seed)
    return pts + rng.normal(0.0, noise, pts.shape), views
