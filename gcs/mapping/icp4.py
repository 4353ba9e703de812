"""Gravity-aligned (4-DOF: x, y, z, yaw) point-to-plane ICP with a Tukey loss.

Both odometry frames are levelled by their IMUs, so the true relative pose has no roll or
pitch. A 6-DOF ICP still estimates them, and small tilts fitted to noise (a drifting z, a
floor seen from one side only) turn into centimetres of z error at a frame origin several
metres from the overlap. Solving for x, y, z and yaw only removes that coupling. open3d's
estimators are 6-DOF, so this step is a small Gauss-Newton on the same quantities (target
normals from open3d, nearest neighbours from a k-d tree).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from gcs.mapping.transforms import matrix_to_pose, pose_to_matrix

F64 = NDArray[np.float64]


@dataclass
class Icp4Result:
    """Outcome of :func:`icp_4dof`."""

    transformation: F64
    iterations: int
    inliers: int


def tukey_weights(r: F64, k: float) -> F64:
    """Tukey biweight: ``(1 - (r/k)^2)^2`` inside ``|r| < k``, zero outside."""
    u = np.clip(1.0 - (r / k) ** 2, 0.0, None)
    return u * u


def icp_4dof(
    source: F64,
    target: F64,
    target_normals: F64,
    init: F64,
    max_correspondence: float,
    loss_k: float,
    iterations: int = 20,
    tree: cKDTree | None = None,
    tol: float = 1e-6,
    *,
    source_normals: F64 | None = None,
    min_normal_cos: float | None = None,
    oriented: bool = False,
) -> Icp4Result:
    """Refine ``init`` (4x4, source -> target) over x, y, z and yaw only.

    Args:
        source: ``(N, 3)`` moving points.
        target: ``(M, 3)`` fixed points; ``target_normals`` their unit normals.
        init: starting transform; its roll and pitch are dropped.
        max_correspondence: pairs farther apart than this are ignored.
        loss_k: Tukey width for the point-to-plane residual.
        iterations: Gauss-Newton steps at most.
        tree: a k-d tree over ``target`` to reuse.
        tol: stop when the step is below this (metres and radians).
        source_normals: ``(N, 3)`` unit normals of ``source``, for the compatibility check.
        min_normal_cos: with ``source_normals``, a pair is used only when the cosine between
            the moved source normal and the target normal is at least this (a floor point
            next to a wall must not be pulled onto the wall's plane).
        oriented: both normal sets are oriented (towards the sensor), so the sign counts:
            the two faces of a thin wall, a few centimetres apart, face opposite ways and
            never pair. Otherwise the check is up to sign.
    """
    tree = tree or cKDTree(target)
    x, y, z, yaw = matrix_to_pose(init)
    t = pose_to_matrix((x, y, z, yaw))
    inliers, it = 0, 0
    for it in range(1, iterations + 1):  # noqa: B007
        p = source @ t[:3, :3].T + t[:3, 3]
        d, idx = tree.query(p, distance_upper_bound=max_correspondence, workers=-1)
        ok = np.isfinite(d)
        if source_normals is not None and min_normal_cos is not None:
            cos = np.einsum("ij,ij->i", source_normals[ok] @ t[:3, :3].T, target_normals[idx[ok]])
            ok[ok] = (cos if oriented else np.abs(cos)) >= min_normal_cos
        inliers = int(ok.sum())
        if inliers < 6:
            break
        pp, q, n = p[ok], target[idx[ok]], target_normals[idx[ok]]
        c = pp.mean(axis=0)
        r = np.einsum("ij,ij->i", pp - q, n)
        w = tukey_weights(r, loss_k)
        rel = pp - c
        jac = np.column_stack([n[:, 0], n[:, 1], n[:, 2], n[:, 1] * rel[:, 0] - n[:, 0] * rel[:, 1]])
        h = jac.T @ (jac * w[:, None])
        g = jac.T @ (w * r)
        try:
            delta = -np.linalg.solve(h + 1e-9 * np.eye(4), g)
        except np.linalg.LinAlgError:
            break
        step = pose_to_matrix((0.0, 0.0, 0.0, float(delta[3])))
        step[:3, 3] = c - step[:3, :3] @ c + delta[:3]
        t = step @ t
        if np.abs(delta).max() < tol:
            break
    x, y, z, yaw = matrix_to_pose(t)
    return Icp4Result(pose_to_matrix((x, y, z, yaw)), it, inliers)
