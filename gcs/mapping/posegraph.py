"""Many UAVs into one frame: pairwise registrations joined by a pose graph.

Every pair of UAV clouds whose prior footprints overlap is registered
(:func:`gcs.mapping.merge.register`, prior from the two frames' prior poses). Accepted
pairs are edges of a graph over the UAV frames. Frames connected to the reference UAV are
placed by composing edges along a spanning tree; when the accepted edges form loops
(three or more UAVs seeing each other), open3d's pose-graph optimisation spreads the loop
error, with each edge weighted by its information matrix. Refused pairs never enter the
graph; a UAV left unconnected keeps its prior pose and is reported as unregistered.
"""

from __future__ import annotations

import itertools
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gcs.mapping.merge import F64, MergeConfig, MergeResult, register, to_pcd
from gcs.mapping.transforms import apply, matrix_to_pose, pose_to_matrix


@dataclass
class FrameResult:
    """Where one UAV's odometry frame ended up."""

    uav_id: str
    pose: F64
    registered: bool
    reason: str = ""
    via: list[str] = field(default_factory=list)


@dataclass
class FleetMerge:
    """The outcome of merging every UAV's cloud.

    Attributes:
        reference: the UAV whose frame anchors the map (its prior pose is kept).
        frames: uav id -> :class:`FrameResult` (pose of its odometry frame in the common frame).
        pairs: (target, source) -> :class:`MergeResult` for each pair tried.
        optimised: whether a pose-graph optimisation ran (loops among accepted pairs).
    """

    reference: str
    frames: dict[str, FrameResult]
    pairs: dict[tuple[str, str], MergeResult]
    optimised: bool = False

    def to_json(self) -> dict[str, Any]:
        return {
            "reference": self.reference,
            "optimised": self.optimised,
            "frames": {
                u: {
                    "pose_matrix": f.pose.tolist(),
                    "pose": dict(zip(("x", "y", "z", "yaw_rad"), matrix_to_pose(f.pose), strict=True)),
                    "registered": f.registered,
                    "reason": f.reason,
                    "via": f.via,
                }
                for u, f in self.frames.items()
            },
            "pairs": [{"target": t, "source": s, **r.to_json()} for (t, s), r in self.pairs.items()],
        }


def _footprints_overlap(a: F64, b: F64, margin: float) -> bool:
    lo = np.maximum(a.min(axis=0), b.min(axis=0)) - margin
    hi = np.minimum(a.max(axis=0), b.max(axis=0)) + margin
    return bool(np.all(hi >= lo))


def merge_fleet(
    clouds: dict[str, F64],
    priors: dict[str, F64],
    reference: str | None = None,
    config: MergeConfig | None = None,
    overlap_margin: float = 1.0,
    views: dict[str, F64] | None = None,
) -> FleetMerge:
    """Place every UAV's cloud in one frame.

    Args:
        clouds: uav id -> ``(N, 3)`` cloud in that UAV's odometry frame.
        priors: uav id -> 4x4 prior pose of its odometry frame in the common frame (the
            world, from the scenario's home poses).
        reference: the anchoring UAV (default: the first with a non-empty cloud).
        config: registration settings.
        overlap_margin: pairs whose prior-placed bounding boxes are farther apart than this
            (metres) are not tried.
        views: uav id -> ``(N, 3)`` directions from each point back to its sensor
            (:meth:`gcs.mapping.ingest.MapBuilder.views`); a pair with both orients its normals.

    Raises:
        ValueError: a cloud without a prior, or an unknown reference.
    """
    cfg = config or MergeConfig()
    ids = [u for u, c in clouds.items() if len(c) >= 10]
    missing = [u for u in clouds if u not in priors]
    if missing:
        raise ValueError(f"no prior pose for UAV(s) {missing}")
    if reference is None:
        if not ids:
            raise ValueError("no UAV has a cloud of at least 10 points to anchor the map")
        reference = ids[0]
    if reference not in ids:
        raise ValueError(f"reference UAV {reference!r} has no usable cloud (known: {sorted(clouds)})")
    placed = {u: apply(priors[u], clouds[u]) for u in ids}
    pairs: dict[tuple[str, str], MergeResult] = {}
    for a, b in itertools.combinations(ids, 2):
        if not _footprints_overlap(placed[a], placed[b], overlap_margin):
            continue
        prior = np.linalg.inv(priors[a]) @ priors[b]
        vw = views or {}
        pairs[(a, b)] = register(clouds[b], clouds[a], prior, cfg, vw.get(b), vw.get(a))
    edges = {k: r for k, r in pairs.items() if r.accepted}
    frames, tree_edges = _spanning_tree(reference, ids, priors, edges)
    optimised = False
    if len(edges) > len(tree_edges):
        _optimise(frames, edges, tree_edges, clouds, cfg, reference)
        optimised = True
    for u in clouds:
        if u not in frames:
            why = "cloud has fewer than 10 points" if u not in ids else _why_unregistered(u, pairs)
            frames[u] = FrameResult(u, np.asarray(priors[u], float), False, why)
    return FleetMerge(reference, frames, pairs, optimised)


def _why_unregistered(u: str, pairs: dict[tuple[str, str], MergeResult]) -> str:
    mine = [(k, r) for k, r in pairs.items() if u in k]
    if not mine:
        return "no other UAV's cloud overlaps it under the prior; left at its prior pose"
    reasons = "; ".join(f"with {k[0] if k[1] == u else k[1]}: {r.reason or 'accepted'}" for k, r in mine)
    return f"not connected to the reference by an accepted registration ({reasons}); left at its prior pose"


def _spanning_tree(
    reference: str, ids: list[str], priors: dict[str, F64], edges: dict[tuple[str, str], MergeResult]
) -> tuple[dict[str, FrameResult], set[tuple[str, str]]]:
    """Breadth-first placement from the reference, preferring the best-fitting edges."""
    frames = {reference: FrameResult(reference, np.asarray(priors[reference], float), True, "", [reference])}
    used: set[tuple[str, str]] = set()
    queue = deque([reference])
    while queue:
        here = queue.popleft()
        nbrs = sorted(((k, r) for k, r in edges.items() if here in k), key=lambda kr: -kr[1].fitness)
        for (t, s), r in nbrs:
            other = s if t == here else t
            if other in frames:
                continue
            # r.transformation maps s's frame into t's frame.
            rel = r.transformation if t == here else np.linalg.inv(r.transformation)
            pose = frames[here].pose @ rel
            frames[other] = FrameResult(other, pose, True, "", [*frames[here].via, other])
            used.add((t, s))
            queue.append(other)
    return frames, used


def _optimise(
    frames: dict[str, FrameResult],
    edges: dict[tuple[str, str], MergeResult],
    tree_edges: set[tuple[str, str]],
    clouds: dict[str, F64],
    cfg: MergeConfig,
    reference: str,
) -> None:
    import open3d as o3d

    reg = o3d.pipelines.registration
    order = list(frames)
    index = {u: i for i, u in enumerate(order)}
    graph = reg.PoseGraph()
    for u in order:
        graph.nodes.append(reg.PoseGraphNode(frames[u].pose))
    fine = cfg.voxel_sizes[-1]
    down = {u: to_pcd(clouds[u]).voxel_down_sample(fine) for u in order}
    for (t, s), r in edges.items():
        if t not in index or s not in index:
            continue
        info = reg.get_information_matrix_from_point_clouds(down[s], down[t], 2.0 * fine, r.transformation)
        graph.edges.append(
            reg.PoseGraphEdge(index[s], index[t], r.transformation, info, uncertain=(t, s) not in tree_edges)
        )
    option = reg.GlobalOptimizationOption(
        max_correspondence_distance=2.0 * fine, edge_prune_threshold=0.25, reference_node=index[reference]
    )
    reg.global_optimization(
        graph, reg.GlobalOptimizationLevenbergMarquardt(), reg.GlobalOptimizationConvergenceCriteria(), option
    )
    for u in order:
        pose = np.asarray(graph.nodes[index[u]].pose)
        if cfg.dof == 4:
            pose = pose_to_matrix(matrix_to_pose(pose))
        frames[u].pose = pose
