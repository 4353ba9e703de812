"""Registration of one UAV's cloud onto another's, seeded by a prior, with refusal.

The prior is the relative pose of the two odometry frames (from the scenario's home poses,
or typed by an operator). It is trusted only to within bounds (default: 20 degrees of yaw
and 1.5 m), and the result is checked against those bounds, not merely polished:

1. **Bounded search**: an FFT cross-correlation of orientation-split occupancy grids over a
   fan of yaws about the source origin and every shift inside the bounds
   (:mod:`gcs.mapping.correlate`); coarse point-to-plane ICP polishes the best peaks and the
   one putting most points on walls wins (a single ICP start is not enough for a 15-degree
   error: points 10 m from the pivot are 2.6 m off, and big floors let ICP slide).
2. **Refinement**, coarse to fine (10 and 5 cm with the gravity-aligned 4-DOF solver of
   :mod:`gcs.mapping.icp4`), point-to-plane with a Tukey loss so that non-overlapping parts
   of the two clouds do not pull, and with **normal compatibility**: a pair counts only when
   the two points' normals agree. With view directions (:meth:`MapBuilder.views`) the
   normals are oriented, so a point on one face of a thin wall is never paired with the
   other face, 10 cm behind it. Without that check, sapience's 10 cm walls, seen from one
   side by one UAV and from the other by the other, pull the merge ~0.6 degrees and ~8 cm
   into a wrong optimum as soon as the loss is wide enough to reach across a wall.
3. **Fitness and inlier RMSE** at the finest level.
4. **Symmetry check.** Indoor halls are often symmetric, so a fit can be perfect and wrong.
   The chosen alignment turned by 90, 180 and 270 degrees about the target's centre is
   refined too; if one of those (distinct, outside the bounds) explains the clouds about as
   well (:func:`hypothesis_score` coarse and :func:`detail_score` at 10 cm), the merge is
   refused as ambiguous, or as inconsistent with the prior when it does better. The
   geometry then cannot confirm the prior.
5. **Global matching** (FPFH + RANSAC or FGR, :mod:`gcs.mapping.global_reg`) only as the
   fallback when the local result fails (its answer is used only inside the prior's
   bounds), and as a cross-check hypothesis when the local fitness is mediocre.

Refusals carry a reason in words. Nothing here writes files; see :mod:`gcs.mapping.mission`.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from gcs.mapping.freespace import FreeSpace, crossing_share, free_space, occupied_share, refutes
from gcs.mapping.icp4 import icp_4dof
from gcs.mapping.transforms import matrix_to_pose, rotation_angle_deg, tilt_deg, yaw_matrix

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class MergeConfig:
    """Registration settings. Distances are metres; scale them together for other units.

    Attributes:
        voxel_sizes: coarse-to-fine voxel sizes; the first drives the seeded search.
        correspondence_factors: max correspondence distance per level, as a multiple of its voxel.
        iterations: ICP iterations per level.
        loss_factors: Tukey loss width per level, as a multiple of its voxel (tight at the
            finest level, so the far face of a thin wall seen from the other side does not pull).
        yaw_search_deg: half-width of the yaw fan of coarse seeds around the prior.
        yaw_step_deg: spacing of that fan (each yaw is one FFT correlation over all shifts).
        correlation_cell: grid cell of the correlation search, metres.
        correlation_peaks: best (yaw, shift) peaks polished by coarse ICP.
        max_vertical_correction: the prior's height bound (z of the source origin), metres.
        max_yaw_correction_deg: the prior's yaw bound: larger corrections are refused.
        max_translation_correction: the prior's position bound (of the source frame's origin).
        max_tilt_deg: largest roll/pitch a correction may contain (both frames are gravity-aligned).
        min_fitness: least share of source points with a partner within ``inlier_distance``.
        inlier_distance: distance for fitness and RMSE at the finest level (default 2x finest voxel).
        symmetry_check: test the 90/180/270-degree alternatives.
        symmetry_fan_deg: yaw offsets of the seeds tried around each alternative.
        ambiguity_ratio: a distinct alternative whose :func:`hypothesis_score` reaches this
            share of the chosen one's makes the merge ambiguous (symmetric spaces tie at ~1.0).
        global_fallback: method tried when the local result fails ("ransac", "fgr" or "none").
        confident_fitness: below this fitness an accepted local result is cross-checked
            against global matching too (a wrong local optimum has a mediocre fitness).
        ransac_iterations: RANSAC iterations of the global matching.
        normal_max_nn: neighbours for normal estimation.
        dof: 4 solves the finest levels for x, y, z and yaw only (both frames gravity-aligned,
            as UAV odometry frames are); 6 keeps open3d's full 6-DOF point-to-plane ICP.
        four_dof_from_level: first level (0 = coarsest) refined with the 4-DOF solver.
        max_source_points: the moving cloud is thinned evenly to at most this many points per
            level (the target keeps its density, for its normals); None keeps all.
        normal_compat_deg: in the 4-DOF levels, a pair is used only when the source and target
            normals are within this angle (oriented normals when both clouds come with view
            directions, else up to sign); None disables the check.
        fine_anneal: extra, tighter Tukey widths (m) run after each 4-DOF level's own.
        icp_tolerance: a 4-DOF level stops when a step is below this (m and rad; 1e-5 is
            0.01 mm and 0.0006 degrees, far below the noise).
        free_space_check: with view directions, an alternative that puts surfaces where the
            other cloud's rays passed (:mod:`gcs.mapping.freespace`, on the 10 cm level) does
            not compete, and a chosen alignment that does so next to a clean alternative is refused.
        free_space_depths: depths (m) along each view at which free space is sampled (physical
            clearances of the sensor from what it saw; not scaled by :meth:`for_voxel`).
        free_space_ratio, free_space_margin: an alignment is contradicted by free space when its
            conflict share is this many times the other's and this much (share) higher.
        free_space_max_conflict: an alignment whose own conflict exceeds this is refused
            whatever the alternatives (right merges of the generated buildings and of sapience
            measure at most 0.001; a wrong one that no alternative exposed, 0.017).
    """

    voxel_sizes: tuple[float, ...] = (0.25, 0.1, 0.05)
    correspondence_factors: tuple[float, ...] = (3.0, 3.0, 2.0)
    iterations: tuple[int, ...] = (30, 20, 30)
    loss_factors: tuple[float, ...] = (2.0, 1.0, 1.0)
    yaw_search_deg: float = 20.0
    yaw_step_deg: float = 5.0
    correlation_cell: float = 0.25
    correlation_peaks: int = 3
    max_vertical_correction: float = 1.0
    max_yaw_correction_deg: float = 20.0
    max_translation_correction: float = 1.5
    max_tilt_deg: float = 3.0
    min_fitness: float = 0.2
    inlier_distance: float | None = None
    symmetry_check: bool = True
    ambiguity_ratio: float = 0.95
    global_fallback: Literal["ransac", "fgr", "none"] = "ransac"
    confident_fitness: float = 0.5
    ransac_iterations: int = 50_000
    normal_max_nn: int = 15
    max_source_points: int | None = 8_000
    dof: Literal[4, 6] = 4
    four_dof_from_level: int = 1
    normal_compat_deg: float | None = 60.0
    fine_anneal: tuple[float, ...] = ()
    icp_tolerance: float = 1e-5
    symmetry_fan_deg: tuple[float, ...] = (0.0,)
    free_space_check: bool = True
    free_space_depths: tuple[float, ...] = (0.2, 0.35, 0.5)
    free_space_ratio: float = 3.0
    free_space_margin: float = 0.0015
    free_space_max_conflict: float = 0.005

    def __post_init__(self) -> None:
        n = len(self.voxel_sizes)
        if n == 0 or not len(self.correspondence_factors) == len(self.iterations) == len(self.loss_factors) == n:
            raise ValueError(
                "voxel_sizes, correspondence_factors, iterations and loss_factors need one entry per level"
            )
        if any(not (v > 0 and math.isfinite(v)) for v in self.voxel_sizes):
            raise ValueError(f"voxel sizes must be positive, got {self.voxel_sizes}")
        if not 0.0 < self.ambiguity_ratio <= 1.0:
            raise ValueError("ambiguity_ratio must be in (0, 1]")

    @classmethod
    def for_voxel(cls, finest: float, **overrides: Any) -> MergeConfig:
        """Config scaled to a finest voxel size (for clouds in other units or densities)."""
        s = finest / 0.05
        base = cls()
        scaled: dict[str, Any] = {
            "voxel_sizes": tuple(v * s for v in base.voxel_sizes),
            "max_translation_correction": base.max_translation_correction * s,
            "max_vertical_correction": base.max_vertical_correction * s,
            "correlation_cell": base.correlation_cell * s,
        }
        return cls(**{**scaled, **overrides})

    @property
    def fine_inlier_distance(self) -> float:
        return self.inlier_distance if self.inlier_distance is not None else 2.0 * self.voxel_sizes[-1]


@dataclass
class Candidate:
    """One alignment hypothesis met during the search."""

    transformation: F64
    fitness: float
    rmse: float
    origin: str
    free_space_conflict: float | None = None

    def summary(self) -> dict[str, Any]:
        x, y, z, yaw = matrix_to_pose(self.transformation)
        out: dict[str, Any] = {
            "origin": self.origin,
            "pose": [round(x, 4), round(y, 4), round(z, 4), round(math.degrees(yaw), 3)],
            "fitness": round(self.fitness, 4),
            "rmse": round(self.rmse, 5),
        }
        if self.free_space_conflict is not None:
            out["free_space_conflict"] = round(self.free_space_conflict, 5)
        return out


@dataclass
class MergeResult:
    """The outcome of registering ``source`` onto ``target``.

    Attributes:
        transformation: 4x4 taking source coordinates into the target frame (the prior when
            refused before any estimate).
        prior: the 4x4 prior it was seeded with.
        accepted: whether the transform may be used.
        reason: why it was refused ("" when accepted).
        fitness: share of (downsampled) source points with a target point within ``inlier_distance``.
        inlier_rmse: RMS distance of those pairs, metres.
        method: "icp" (seeded local search) or "global" (fallback).
        correction_yaw_deg, correction_translation, correction_tilt_deg: how far the result
            moved from the prior (yaw and origin position of the source frame, and tilt).
        alternatives: symmetric or global hypotheses examined, best first.
        timings: seconds per stage.
        free_space_conflict: the transform's free-space conflict (:mod:`gcs.mapping.freespace`;
            None without view directions or before any estimate).
    """

    transformation: F64
    prior: F64
    accepted: bool
    reason: str
    fitness: float
    inlier_rmse: float
    inlier_distance: float
    method: str
    correction_yaw_deg: float
    correction_translation: float
    correction_tilt_deg: float
    source_points: int
    target_points: int
    alternatives: list[dict[str, Any]] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)
    free_space_conflict: float | None = None

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["transformation"] = np.asarray(self.transformation).tolist()
        d["prior"] = np.asarray(self.prior).tolist()
        x, y, z, yaw = matrix_to_pose(self.transformation)
        d["pose"] = {"x": x, "y": y, "z": z, "yaw_deg": math.degrees(yaw)}
        return d


def _o3d():
    import open3d as o3d

    return o3d


def to_pcd(points: F64):
    """An open3d point cloud from an ``(N, 3)`` array."""
    o3d = _o3d()
    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(np.ascontiguousarray(points, dtype=np.float64))
    return pcd


@dataclass
class _FreeState:
    """What the free-space test of one level needs, built once (:meth:`_Level.free_state`).

    Attributes:
        source: ``(n, 3)`` source points (the level's whole source cloud, thinned evenly to a
            cap) and ``source_normals`` their normals, estimated on the whole cloud.
        source_free: the source's free space, in the source frame.
        target_free: the target's free space, and ``target_tree`` a k-d tree of its samples
            (None when it has none).
    """

    source: F64
    source_normals: F64
    source_free: FreeSpace
    target_free: FreeSpace
    target_tree: Any


@dataclass
class _Level:
    voxel: float
    corr: float
    iters: int
    loss_k: float
    source: Any
    target: Any
    oriented: bool = False
    source_full: Any = None
    target_views: F64 | None = None
    _arrays: tuple[F64, F64, F64, Any] | None = None
    _free: _FreeState | None = None
    _conflicts: dict[tuple[bytes, tuple[float, ...], int], float] = field(default_factory=dict)

    def arrays(self) -> tuple[F64, F64, F64, Any]:
        """Source points, target points, target normals and a k-d tree of the target."""
        if self._arrays is None:
            from scipy.spatial import cKDTree

            tgt = np.asarray(self.target.points)
            self._arrays = (np.asarray(self.source.points), tgt, np.asarray(self.target.normals), cKDTree(tgt))
        return self._arrays

    @property
    def source_normals(self) -> F64:
        return np.asarray(self.source.normals)

    def free_state(self, depths: tuple[float, ...], cap: int) -> _FreeState:
        """Both clouds' free space at this level (cached; needs the views: ``oriented``).

        Samples near a cloud's own points (within 1.5 voxels) are dropped. The source side is
        the level's whole source cloud (``source_full``, before the thinning to
        ``max_source_points``): a thinned cloud has gaps, samples in them next to its own
        surfaces would survive, and normals estimated on it are poor. Source points and
        source free samples are then thinned evenly to ``cap``.
        """
        if self._free is None:
            from scipy.spatial import cKDTree

            if self.source_full is None or self.target_views is None:
                raise ValueError("free space needs the view directions of both clouds")
            _, tgt, _, tgt_tree = self.arrays()
            full = self.source_full
            views = np.asarray(full.normals).copy()
            full.estimate_normals(_o3d().geometry.KDTreeSearchParamHybrid(radius=2.5 * self.voxel, max_nn=15))
            pts, nrm = np.asarray(full.points), np.asarray(full.normals)
            clear = 1.5 * self.voxel
            s_free = free_space(pts, views, cKDTree(pts), clear, depths)
            t_free = free_space(tgt, self.target_views, tgt_tree, clear, depths)
            keep = _even(len(pts), cap)
            f_keep = _even(len(s_free.samples), cap)
            self._free = _FreeState(
                pts[keep], nrm[keep], FreeSpace(s_free.samples[f_keep], s_free.rays[f_keep]), t_free,
                cKDTree(t_free.samples) if len(t_free.samples) else None,
            )  # fmt: skip
        return self._free

    def conflict(self, t: F64, depths: tuple[float, ...], cap: int) -> float:
        """Free-space conflict of alignment ``t`` (:mod:`gcs.mapping.freespace`): mean of both directions' shares.

        Source points (moved by ``t``) lying where the target's rays passed, and the source's
        free space (moved) occupied by target points; each counts only where the ray crosses
        the surface steeply. Kept per transform: the chosen alignment is asked for by the
        acceptance check, by each alternative it is compared with and by the result.
        """
        key = (np.ascontiguousarray(t, dtype=np.float64).tobytes(), depths, cap)
        if key not in self._conflicts:
            self._conflicts[key] = self._conflict(t, depths, cap)
        return self._conflicts[key]

    def _conflict(self, t: F64, depths: tuple[float, ...], cap: int) -> float:
        fs = self.free_state(depths, cap)
        _, _, tgt_n, tgt_tree = self.arrays()
        r = t[:3, :3]
        into_target = 0.0
        if fs.target_tree is not None:
            moved = fs.source @ r.T + t[:3, 3]
            into_target = crossing_share(moved, fs.source_normals @ r.T, fs.target_free, fs.target_tree, self.voxel)
        into_source = occupied_share(fs.source_free.moved(t), tgt_tree, tgt_n, self.voxel)
        return 0.5 * (into_target + into_source)


def _even(n: int, cap: int) -> slice:
    """An even stride through ``n`` items keeping at most ``cap``."""
    return slice(None, None, max(1, math.ceil(n / max(cap, 1))))


def _with_views(points: F64, views: F64 | None):
    """A point cloud carrying the view directions in its normal slot (or none).

    open3d averages normals inside each voxel when downsampling, and ``estimate_normals``
    orients the new normals along the normals already present: parking the view directions
    there gives oriented surface normals at every level for free.
    """
    pcd = to_pcd(points)
    if views is not None:
        pcd.normals = _o3d().utility.Vector3dVector(np.ascontiguousarray(views, dtype=np.float64))
    return pcd


def _levels(
    source: F64, target: F64, cfg: MergeConfig, source_views: F64 | None = None, target_views: F64 | None = None
) -> list[_Level]:
    """Downsampled clouds per level, with normals (oriented towards the sensor when views are given)."""
    o3d = _o3d()
    oriented = source_views is not None and target_views is not None
    src = _with_views(source, source_views if oriented else None)
    tgt = _with_views(target, target_views if oriented else None)
    out = []
    for v, f, it, lf in zip(cfg.voxel_sizes, cfg.correspondence_factors, cfg.iterations, cfg.loss_factors, strict=True):
        search = o3d.geometry.KDTreeSearchParamHybrid(radius=2.5 * v, max_nn=cfg.normal_max_nn)
        s = src.voxel_down_sample(v)
        # The free-space test samples the source before thinning, and both clouds' voxel-
        # averaged view directions (before estimate_normals turns them into normals).
        s_full = o3d.geometry.PointCloud(s) if oriented else None
        if cfg.max_source_points and len(s.points) > cfg.max_source_points:
            s = s.uniform_down_sample(math.ceil(len(s.points) / cfg.max_source_points))
        t = tgt.voxel_down_sample(v)
        t_views = np.asarray(t.normals).copy() if oriented else None
        t.estimate_normals(search)
        s.estimate_normals(search)
        out.append(_Level(v, f * v, it, lf * v, s, t, oriented, s_full, t_views))
    return out


def _icp(level: _Level, init: F64, cfg: MergeConfig, corr: float | None = None) -> Candidate:
    o3d = _o3d()
    reg = o3d.pipelines.registration
    est = reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=level.loss_k))
    r = reg.registration_icp(
        level.source,
        level.target,
        level.corr if corr is None else corr,
        init,
        est,
        reg.ICPConvergenceCriteria(relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=level.iters),
    )
    return Candidate(np.asarray(r.transformation).copy(), float(r.fitness), float(r.inlier_rmse), "icp")


def structure_score(level: _Level, t: F64, distance: float, max_normal_z: float = 0.7) -> float:
    """Share of source points lying within ``distance`` of a target point on a non-horizontal surface.

    Fitness alone prefers whatever alignment puts the most source points over the target,
    and large floors match under any horizontal shift: with partial overlap, sliding one
    cloud over the other raises the fitness. Walls, pillars and edges are what pin x, y and
    yaw, so candidates are ranked by how many points land on those.
    """
    src, _, nrm, tree = level.arrays()
    p = src @ t[:3, :3].T + t[:3, 3]
    d, idx = tree.query(p, distance_upper_bound=distance, workers=-1)
    ok = np.isfinite(d)
    if not ok.any():
        return 0.0
    walls = np.abs(nrm[idx[ok], 2]) < max_normal_z
    return float(walls.sum()) / max(len(src), 1)


def _evaluate(level: _Level, t: F64, distance: float) -> tuple[float, float]:
    """Fitness and inlier RMSE of ``t`` at a level, as open3d's ``evaluate_registration`` gives them.

    On the level's cached k-d tree of the target: open3d builds a new one on every call, and
    a merge evaluates eight to a dozen hypotheses (issue 27: reuse the trees).
    """
    src, _, _, tree = level.arrays()
    if len(src) == 0:
        return 0.0, 0.0
    p = src @ t[:3, :3].T + t[:3, 3]
    d, _ = tree.query(p, distance_upper_bound=distance, workers=-1)
    ok = np.isfinite(d)
    n = int(ok.sum())
    if n == 0:
        return 0.0, 0.0
    return n / len(src), float(np.sqrt(np.mean(d[ok] ** 2)))


def correction(prior: F64, estimate: F64) -> tuple[float, float, float]:
    """Yaw (deg), origin displacement (m) and tilt (deg) of ``estimate`` relative to ``prior``."""
    d = np.linalg.inv(prior) @ estimate
    yaw = math.degrees(math.atan2(d[1, 0], d[0, 0]))
    return abs(yaw), float(np.linalg.norm(estimate[:3, 3] - prior[:3, 3])), tilt_deg(d)


def _within(prior: F64, t: F64, cfg: MergeConfig) -> bool:
    yaw, trans, tilt = correction(prior, t)
    dz = abs(float(t[2, 3] - prior[2, 3]))
    return (
        yaw <= cfg.max_yaw_correction_deg
        and trans <= cfg.max_translation_correction
        and dz <= cfg.max_vertical_correction
        and tilt <= cfg.max_tilt_deg
    )


def _spin(t: F64, angle: float, pivot: F64) -> F64:
    """Turn a transform by ``angle`` about the vertical through ``pivot`` (target frame)."""
    m = np.eye(4)
    m[:3, :3] = yaw_matrix(angle)
    m[:3, 3] = pivot - m[:3, :3] @ pivot
    return m @ t


def _seeded_search(level: _Level, prior: F64, cfg: MergeConfig) -> Candidate:
    """Best coarse alignment inside the prior's bounds.

    An FFT correlation over yaw (a fan about the source origin, the prior's own error
    model) and translation (the prior's position bounds) proposes a few seeds
    (:mod:`gcs.mapping.correlate`); coarse ICP polishes each, and the one that puts most
    points on walls wins (:func:`structure_score`).
    """
    from gcs.mapping.correlate import peak_transform, search

    src = np.asarray(level.source.points) @ prior[:3, :3].T + prior[:3, 3]
    src_n = level.source_normals @ prior[:3, :3].T
    _, tgt, tgt_n, _ = level.arrays()
    half = cfg.yaw_search_deg
    yaws = np.radians(np.arange(-half, half + 1e-9, max(cfg.yaw_step_deg, 1e-3)))
    pivot = prior[:3, 3].copy()
    peaks = search(
        src, src_n, tgt, tgt_n, yaws, pivot, cfg.max_translation_correction,
        min(cfg.max_translation_correction, cfg.max_vertical_correction), cfg.correlation_cell, cfg.correlation_peaks,
    )  # fmt: skip
    seeds = [peak_transform(prior, p, pivot) for p in peaks] or [prior]
    best: Candidate | None = None
    best_key = (-1.0, -1.0)
    for seed in seeds:
        c = _icp(level, seed, cfg)
        c.fitness, c.rmse = _evaluate(level, c.transformation, level.voxel)
        key = (structure_score(level, c.transformation, level.voxel), c.fitness)
        if _within(prior, c.transformation, cfg) and (best is None or key > best_key):
            best, best_key = c, key
    if best is None:
        best = _icp(level, seeds[0], cfg)
    return best


def _refine(levels: list[_Level], init: F64, cfg: MergeConfig) -> F64:
    """ICP down the finer levels; the 4-DOF solver replaces open3d's where ``cfg.dof == 4``."""
    t = init
    for i, level in enumerate(levels[1:], start=1):
        if cfg.dof == 4 and i >= cfg.four_dof_from_level:
            src, tgt, nrm, tree = level.arrays()
            compat = None if cfg.normal_compat_deg is None else math.cos(math.radians(cfg.normal_compat_deg))
            # Anneal the loss width: a tight Tukey loss ignores residuals beyond it, so it
            # only helps once a wider one has brought the clouds within reach.
            widths = sorted({level.loss_k, *(k for k in cfg.fine_anneal if k < level.loss_k)}, reverse=True)
            for k in widths:
                t = icp_4dof(
                    src, tgt, nrm, t, level.corr, k, level.iters, tree, cfg.icp_tolerance,
                    source_normals=level.source_normals, min_normal_cos=compat, oriented=level.oriented,
                ).transformation  # fmt: skip
        else:
            t = _icp(level, t, cfg).transformation
    return t


def register(
    source: F64,
    target: F64,
    prior: F64,
    config: MergeConfig | None = None,
    source_views: F64 | None = None,
    target_views: F64 | None = None,
) -> MergeResult:
    """Register ``source`` onto ``target`` starting from ``prior`` (4x4, source -> target).

    Args:
        source: ``(N, 3)`` cloud to move.
        target: ``(M, 3)`` reference cloud.
        prior: approximate 4x4 transform source -> target.
        config: settings; see :class:`MergeConfig`.
        source_views, target_views: optional ``(N, 3)`` / ``(M, 3)`` directions from each point
            towards the sensor that saw it (:meth:`gcs.mapping.ingest.MapBuilder.views`; any
            vector on the seen side of the surface will do). With both, normals are oriented
            and the two faces of a thin wall are told apart; without, normals are compared up
            to sign.

    Returns:
        A :class:`MergeResult`; check ``accepted`` and ``reason``.

    Raises:
        ValueError: when a cloud is not ``(N, 3)`` finite, or has too few points to register.
    """
    cfg = config or MergeConfig()
    source = _check_cloud(source, "source")
    target = _check_cloud(target, "target")
    prior = np.asarray(prior, dtype=np.float64)
    if prior.shape != (4, 4) or not np.isfinite(prior).all():
        raise ValueError(f"prior must be a finite 4x4 matrix, got shape {prior.shape}")
    source_views = _check_views(source_views, source, "source")
    target_views = _check_views(target_views, target, "target")
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    levels = _levels(source, target, cfg, source_views, target_views)
    timings["preprocess"] = time.perf_counter() - t0
    coarse, fine = levels[0], levels[-1]
    n_src, n_tgt = len(fine.source.points), len(fine.target.points)

    def result(t: F64, accepted: bool, reason: str, method: str, alts: list[Candidate]) -> MergeResult:
        fit, rmse = _evaluate(fine, t, cfg.fine_inlier_distance)
        yaw, trans, tilt = correction(prior, t)
        alts = sorted(alts, key=lambda a: -a.fitness)
        conflict = None if method == "none" else _conflict(levels, t, cfg)
        timings["total"] = time.perf_counter() - t0
        return MergeResult(
            t, prior, accepted, reason, fit, rmse, cfg.fine_inlier_distance, method, yaw, trans, tilt,
            n_src, n_tgt, [a.summary() for a in alts], dict(timings), conflict,
        )  # fmt: skip

    if len(coarse.source.points) < 10 or len(coarse.target.points) < 10:
        return result(prior, False, "too few points to register (fewer than 10 at the coarse voxel size)", "none", [])

    t1 = time.perf_counter()
    local = _seeded_search(coarse, prior, cfg)
    timings["coarse"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    chosen = _refine(levels, local.transformation, cfg)
    timings["refine"] = time.perf_counter() - t1
    method = "icp"
    fit, _ = _evaluate(fine, chosen, cfg.fine_inlier_distance)
    ok = fit >= cfg.min_fitness and _within(prior, chosen, cfg)
    alternatives: list[Candidate] = []

    # Global matching: the fallback when the local result fails, and a cross-check when it
    # passes with a mediocre fitness (a wrong local optimum inside the bounds looks like that).
    g_cand: Candidate | None = None
    if cfg.global_fallback != "none" and (not ok or fit < cfg.confident_fitness):
        t1 = time.perf_counter()
        g_cand = _global_candidate(levels, cfg)
        timings["global"] = time.perf_counter() - t1
        if g_cand is not None:
            g_ok = _within(prior, g_cand.transformation, cfg) and g_cand.fitness >= cfg.min_fitness
            if not ok and g_ok and g_cand.fitness > fit:
                chosen, fit, method, ok = g_cand.transformation, g_cand.fitness, "global", True
            else:
                alternatives.append(g_cand)

    if not ok:
        yaw, trans, tilt = correction(prior, chosen)
        if fit < cfg.min_fitness:
            reason = f"fitness {fit:.3f} below the minimum {cfg.min_fitness:.3f}: the clouds do not overlap enough"
        else:
            reason = (
                f"correction beyond the prior's bounds (yaw {yaw:.1f} deg of {cfg.max_yaw_correction_deg:.0f}, "
                f"origin {trans:.2f} m of {cfg.max_translation_correction:.2f}, tilt {tilt:.1f} deg "
                f"of {cfg.max_tilt_deg:.0f})"
            )
        return result(chosen, False, reason, method, alternatives)

    own = _conflict(levels, chosen, cfg)
    if own is not None and own > cfg.free_space_max_conflict:
        reason = (
            f"inconsistent with the free space: the alignment puts surfaces where the other UAV's rays passed "
            f"(conflict {own:.4f}, at most {cfg.free_space_max_conflict:.4f}); the prior is likely wrong"
        )
        return result(chosen, False, reason, method, alternatives)
    for cand in alternatives:
        verdict = _competes(levels, prior, chosen, cand, cfg)
        if verdict:
            return result(chosen, False, verdict, method, alternatives)
    if cfg.symmetry_check:
        t1 = time.perf_counter()
        verdict = _symmetry(levels, prior, chosen, fit, cfg, alternatives)
        timings["symmetry"] = time.perf_counter() - t1
        if verdict:
            return result(chosen, False, verdict, method, alternatives)
    return result(chosen, True, "", method, alternatives)


def _global_candidate(levels: list[_Level], cfg: MergeConfig) -> Candidate | None:
    """Prior-free FPFH matching at the coarse level, refined down the levels."""
    from gcs.mapping.global_reg import global_register

    coarse, fine = levels[0], levels[-1]
    g = global_register(coarse.source, coarse.target, coarse.voxel, cfg.global_fallback, cfg.ransac_iterations)
    if g is None:
        return None
    g = _icp(coarse, g, cfg).transformation
    t = _refine(levels, g, cfg)
    fit, rmse = _evaluate(fine, t, cfg.fine_inlier_distance)
    return Candidate(t, fit, rmse, f"global ({cfg.global_fallback})")


def hypothesis_score(levels: list[_Level], t: F64) -> float:
    """How well an alignment explains the clouds, for comparing distinct hypotheses.

    Measured on the coarse level (voxel-thinned, so the dense floor rings next to each UAV
    do not outvote the rest of the building) as :func:`structure_score` within two coarse
    voxels: the share of points that land on walls, pillars and edges of the other cloud.
    """
    coarse = levels[0]
    return structure_score(coarse, t, 2.0 * coarse.voxel)


def detail_score(levels: list[_Level], t: F64) -> float:
    """:func:`hypothesis_score`'s companion at the 10 cm level, within two of its voxels.

    The coarse score's 50 cm tolerance cannot tell a building from its near-symmetric copy
    when what breaks the symmetry is small (the demo building's T-shaped obstacle, 40 cm
    thick, turned 180 degrees, lands half on itself). At 20 cm, and with oriented normals
    (a wall point counts only when its normal faces the way the other cloud's does), the
    copy loses: 0.62 against 0.70 on a real demo flight, while a truly symmetric hall still
    ties (0.595 against 0.597).
    """
    lv = levels[min(1, len(levels) - 1)]
    src, _, nrm, tree = lv.arrays()
    p = src @ t[:3, :3].T + t[:3, 3]
    d, idx = tree.query(p, distance_upper_bound=2.0 * lv.voxel, workers=-1)
    ok = np.isfinite(d)
    hit = np.zeros(len(src), dtype=bool)
    hit[ok] = np.abs(nrm[idx[ok], 2]) < 0.7
    if lv.oriented:
        cos = np.einsum("ij,ij->i", lv.source_normals[ok] @ t[:3, :3].T, nrm[idx[ok]])
        agree = np.zeros(len(src), dtype=bool)
        agree[ok] = cos >= 0.5
        hit &= agree
    return float(hit.sum()) / max(len(src), 1)


def _competes(levels: list[_Level], prior: F64, chosen: F64, cand: Candidate, cfg: MergeConfig) -> str:
    """A refusal reason when a distinct alternative explains the clouds about as well or better.

    Scored twice, coarse (:func:`hypothesis_score`) and in detail (:func:`detail_score`).
    The chosen alignment stands only if it wins clearly (by ``ambiguity_ratio``) on at least
    one and loses clearly on neither; a symmetric space ties on both and is refused.
    """
    d = np.linalg.inv(chosen) @ cand.transformation
    distinct = (
        rotation_angle_deg(d) > cfg.max_yaw_correction_deg
        or np.linalg.norm(cand.transformation[:3, 3] - chosen[:3, 3]) > cfg.max_translation_correction
    )
    if not distinct:
        return ""
    _, _, _, yaw = matrix_to_pose(np.linalg.inv(prior) @ cand.transformation)
    away = f"{cand.origin}, {abs(math.degrees(yaw)):.0f} deg from the prior"
    free = _free_space_conflicts(levels, chosen, cand, cfg)
    if free is not None:
        mine_c, theirs_c = free
        if refutes(theirs_c, mine_c, cfg.free_space_ratio, cfg.free_space_margin):
            return ""
        if refutes(mine_c, theirs_c, cfg.free_space_ratio, cfg.free_space_margin):
            return (
                f"inconsistent with the free space: the chosen alignment puts surfaces where the other UAV's rays "
                f"passed (conflict {mine_c:.4f}) and another alignment ({away}) does not ({theirs_c:.4f}); "
                "the prior is likely wrong"
            )
    r = cfg.ambiguity_ratio
    mine, theirs = hypothesis_score(levels, chosen), hypothesis_score(levels, cand.transformation)
    mine_d, theirs_d = detail_score(levels, chosen), detail_score(levels, cand.transformation)
    better = theirs > mine / r or theirs_d > mine_d / r
    if not better and (theirs < r * mine or theirs_d < r * mine_d):
        return ""
    kind = "inconsistent with the prior" if better else "ambiguous"
    free_txt = "" if free is None else f", free-space conflict {free[1]:.4f} vs {free[0]:.4f}"
    return (
        f"{kind}: another alignment ({away}) explains "
        f"the clouds {'better' if better else 'as well'} (structure score {theirs:.3f} vs {mine:.3f}, in detail "
        f"{theirs_d:.3f} vs {mine_d:.3f}, fitness {cand.fitness:.3f} vs the chosen one's{free_txt}); the geometry "
        "(a symmetric space?) cannot confirm the prior"
    )


def _conflict(levels: list[_Level], t: F64, cfg: MergeConfig) -> float | None:
    """Free-space conflict of ``t`` on the 10 cm level, or None without views (or with the check off)."""
    lv = levels[min(1, len(levels) - 1)]
    if not (cfg.free_space_check and lv.oriented):
        return None
    return lv.conflict(t, cfg.free_space_depths, 3 * (cfg.max_source_points or 8_000))


def _free_space_conflicts(
    levels: list[_Level], chosen: F64, cand: Candidate, cfg: MergeConfig
) -> tuple[float, float] | None:
    """Free-space conflicts of the chosen alignment and of ``cand`` (None without views).

    The candidate's is kept on it (``free_space_conflict``), so the merge record shows it.
    """
    mine = _conflict(levels, chosen, cfg)
    if mine is None:
        return None
    cand.free_space_conflict = _conflict(levels, cand.transformation, cfg)
    return mine, cand.free_space_conflict or 0.0


def _symmetry(levels: list[_Level], prior: F64, chosen: F64, fit: float, cfg: MergeConfig, out: list[Candidate]) -> str:
    """Try the chosen alignment turned 90/180/270 degrees about the target's centre.

    If the space has a rotational symmetry, its axis sits near the centre of the target
    cloud's footprint, and the chosen alignment turned about it fits just as well: that is
    the hypothesis to beat. Returns a refusal reason, or "" when no alternative competes.
    """
    coarse, fine = levels[0], levels[-1]
    lo, hi = np.asarray(coarse.target.get_min_bound()), np.asarray(coarse.target.get_max_bound())
    pivot = (lo + hi) / 2.0
    c_score = hypothesis_score(levels, chosen)
    contenders: list[Candidate] = []
    for angle in (90.0, 180.0, 270.0):
        best: Candidate | None = None
        for off in cfg.symmetry_fan_deg:
            c = _icp(coarse, _spin(chosen, math.radians(angle + off), pivot), cfg)
            c.fitness, c.rmse = _evaluate(coarse, c.transformation, coarse.voxel)
            if best is None or (c.fitness, -c.rmse) > (best.fitness, -best.rmse):
                best = c
        assert best is not None
        if rotation_angle_deg(np.linalg.inv(chosen) @ best.transformation) < 2.0 * cfg.max_yaw_correction_deg:
            continue
        best.origin = f"chosen alignment turned {angle:.0f} deg"
        contenders.append(best)
    contenders.sort(key=lambda c: -c.fitness)
    for cand in contenders:
        out.append(cand)
        if hypothesis_score(levels, cand.transformation) < 0.85 * cfg.ambiguity_ratio * c_score:
            continue
        refined = _refine(levels, cand.transformation, cfg)
        r_fit, r_rmse = _evaluate(fine, refined, cfg.fine_inlier_distance)
        out[-1] = Candidate(refined, r_fit, r_rmse, cand.origin)
        verdict = _competes(levels, prior, chosen, out[-1], cfg)
        if verdict:
            return verdict
    return ""


def _check_views(views: F64 | None, cloud: F64, name: str) -> F64 | None:
    """Validate optional view directions: one finite 3-vector per point (zero means unknown)."""
    if views is None:
        return None
    v = np.asarray(views, dtype=np.float64)
    if v.shape != cloud.shape:
        raise ValueError(f"{name} views must have the cloud's shape {cloud.shape}, got {v.shape}")
    if not np.isfinite(v).all():
        raise ValueError(f"{name} views contain NaN or infinite values")
    return v


def _check_cloud(points: F64, name: str) -> F64:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"{name} cloud must have shape (N, 3), got {p.shape}")
    if not np.isfinite(p).all():
        raise ValueError(f"{name} cloud contains NaN or infinite coordinates")
    if p.shape[0] < 10:
        raise ValueError(f"{name} cloud has {p.shape[0]} points; at least 10 are needed")
    return p
