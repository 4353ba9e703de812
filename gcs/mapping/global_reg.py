"""Global feature registration (FPFH with RANSAC or FGR): the merge's fallback, never its first try.

Feature matching needs no prior, which is exactly why it is not trusted on its own: in a
symmetric indoor hall, FPFH descriptors of one corner match every corner, and RANSAC
happily returns a 90- or 180-degree-wrong alignment with a good score. :mod:`gcs.mapping.merge`
calls this only when the prior-seeded search fails and accepts its answer only inside the
prior's bounds.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray


def fpfh(pcd: Any, voxel: float) -> Any:
    """FPFH features of a downsampled cloud (normals estimated here when missing)."""
    import open3d as o3d

    if not pcd.has_normals():
        pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2.5 * voxel, max_nn=30))
    return o3d.pipelines.registration.compute_fpfh_feature(
        pcd, o3d.geometry.KDTreeSearchParamHybrid(radius=5.0 * voxel, max_nn=100)
    )


def global_register(
    source: Any,
    target: Any,
    voxel: float,
    method: Literal["ransac", "fgr"] = "ransac",
    iterations: int = 50_000,
    seed: int = 0,
) -> NDArray[np.float64] | None:
    """Prior-free alignment of two open3d clouds downsampled at ``voxel``.

    Returns:
        The 4x4 source -> target transform, or None when matching found nothing.
    """
    import open3d as o3d

    reg = o3d.pipelines.registration
    src = o3d.geometry.PointCloud(source)
    tgt = o3d.geometry.PointCloud(target)
    if len(src.points) < 10 or len(tgt.points) < 10:
        return None
    fs, ft = fpfh(src, voxel), fpfh(tgt, voxel)
    dist = 1.5 * voxel
    if method == "fgr":
        r = reg.registration_fgr_based_on_feature_matching(
            src, tgt, fs, ft, reg.FastGlobalRegistrationOption(maximum_correspondence_distance=dist)
        )
    elif method == "ransac":
        o3d.utility.random.seed(seed)
        r = reg.registration_ransac_based_on_feature_matching(
            src,
            tgt,
            fs,
            ft,
            True,
            dist,
            reg.TransformationEstimationPointToPoint(False),
            3,
            [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(dist)],
            reg.RANSACConvergenceCriteria(iterations, 0.999),
        )
    else:
        raise ValueError(f"unknown global registration method {method!r} (use 'ransac' or 'fgr')")
    if r.fitness <= 0.0:
        return None
    return np.asarray(r.transformation).copy()
