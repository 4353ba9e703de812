"""The mission-end map: merge every UAV's cloud, store the files, score them in simulation.

This is the one call a mission makes (the server at mission end, the demo at its end)::

    from gcs.mapping.mission import build_mission_map
    result = build_mission_map(builder, scenario, mission_id, data_dir)

Directory layout (``<data_dir>/maps/<mission_id>/``), everything in the **world frame**
(ENU metres: the reference UAV's home pose places its odometry frame, registration
places the others):

=================  ==========================================================
``merged.ply``     all registered UAVs' points, coloured by UAV (binary PLY)
``merged.pcd``     the same, PCD
``<uav>.ply``      one UAV's points (placed by the merge, or by its prior when
``<uav>.pcd``      unregistered; see ``merge.json``)
``merge.json``     written last (its presence means the map is complete):
                   mission, scenario name, reference UAV, per-UAV frame pose
                   (4x4 and x, y, z, yaw), registered or not and why, each
                   pair's fitness, inlier RMSE, accepted/reason, correction,
                   timings; point counts; ``accuracy`` (see below) when scored
``scenario.json``  the scenario flown, so ``coopsar map eval`` is self-contained
=================  ==========================================================

``accuracy`` in ``merge.json`` (simulation, where the scenario is the ground truth): the
merge-transform error of each UAV's frame against its home pose, and the merged map's
accuracy and completeness (:mod:`gcs.mapping.accuracy`).

Poses on the link: the brief for the drone link says scans carry SLAM poses in each UAV's
odometry frame (``pose_frame="odometry"``, the default). If the onboard side sends poses
already shifted into the world by its home pose, pass ``pose_frame="world"``: the prior
is then the identity for every UAV.
"""

from __future__ import annotations

import json
import math
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from coopsar.scenario import Scenario, dump_scenario, load_scenario
from gcs.mapping.accuracy import map_accuracy, merge_errors
from gcs.mapping.export import read_cloud, uav_colour, write_cloud
from gcs.mapping.ingest import MapBuilder
from gcs.mapping.merge import F64, MergeConfig
from gcs.mapping.posegraph import FleetMerge, merge_fleet
from gcs.mapping.transforms import apply, pose_to_matrix

_SAFE_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,127}$")


def mission_map_dir(data_dir: str | Path, mission_id: str) -> Path:
    """``<data_dir>/maps/<mission_id>``, refusing ids that are not safe file names."""
    if not _SAFE_ID.match(mission_id) or ".." in mission_id:
        raise ValueError(f"mission id {mission_id!r} is not a safe directory name (letters, digits, _ . -)")
    return Path(data_dir) / "maps" / mission_id


@dataclass
class MissionMap:
    """A stored mission map.

    Attributes:
        directory: where the files are.
        record: the content of ``merge.json``.
        files: name -> path of each cloud file written.
    """

    directory: Path
    record: dict[str, Any]
    files: dict[str, Path] = field(default_factory=dict)

    @property
    def merged_ply(self) -> Path:
        return self.directory / "merged.ply"

    def cloud(self, name: str = "merged") -> F64:
        """Read ``merged`` or a UAV's cloud back (world frame)."""
        return read_cloud(self.directory / f"{name}.ply")


def home_priors(scenario: Scenario, pose_frame: Literal["odometry", "world"] = "odometry") -> dict[str, F64]:
    """Prior pose of each UAV's scan frame in the world: its home pose (or identity for world poses)."""
    if pose_frame == "world":
        return {u.id: np.eye(4) for u in scenario.uavs}
    if pose_frame != "odometry":
        raise ValueError(f"pose_frame must be 'odometry' or 'world', got {pose_frame!r}")
    return {u.id: pose_to_matrix((*u.home.position, u.home.yaw)) for u in scenario.uavs}


def build_mission_map(
    builder: MapBuilder,
    scenario: Scenario,
    mission_id: str,
    data_dir: str | Path,
    *,
    pose_frame: Literal["odometry", "world"] = "odometry",
    reference: str | None = None,
    config: MergeConfig | None = None,
    evaluate: bool = True,
    truth: dict[str, F64] | None = None,
) -> MissionMap:
    """Merge the mission's per-UAV clouds and store the map under ``<data_dir>/maps/<mission_id>/``.

    Args:
        builder: the mission's scan accumulator.
        scenario: the scenario flown (home poses give the priors; in simulation it is
            also the ground truth for ``evaluate``).
        mission_id: names the directory (letters, digits, ``_ . -``).
        data_dir: the server's data directory.
        pose_frame: the frame scan poses were sent in; see the module docstring.
        reference: the UAV anchoring the map (default: the scenario's first UAV that scanned).
        config: registration settings.
        evaluate: score the map against the scenario (simulation); stored as ``accuracy``.
        truth: uav id -> true 4x4 pose of its scan frame in the world, for the merge error
            (default: the home poses, which in simulation are the true take-off poses).

    Returns:
        The stored :class:`MissionMap`. A refused registration is not an error: the UAV
        is stored at its prior pose, marked unregistered with the reason, and left out of
        ``merged.ply``.

    Raises:
        ValueError: a bad mission id, or no UAV has scanned anything.
    """
    t0 = time.perf_counter()
    out = mission_map_dir(data_dir, mission_id)
    known = [u.id for u in scenario.uavs]
    scanned = [u for u in known if builder.point_count(u) > 0]
    strangers = [u for u in builder.uav_ids() if u not in known]
    if not scanned:
        raise ValueError(f"mission {mission_id!r}: no UAV of scenario {scenario.name!r} has sent a scan")
    both = {u: builder.cloud_and_views(u) for u in scanned}
    clouds = {u: c for u, (c, _) in both.items()}
    views = {u: v for u, (_, v) in both.items()}
    priors = home_priors(scenario, pose_frame)
    ref = reference if reference is not None else (scanned[0] if known[0] not in scanned else known[0])
    fleet = merge_fleet(clouds, {u: priors[u] for u in scanned}, ref, config, views=views)
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, Path] = {}
    merged_parts, merged_cols, merged_nrm = [], [], []
    world: dict[str, F64] = {}
    for i, u in enumerate(known):
        if u not in clouds:
            continue
        pts = apply(fleet.frames[u].pose, clouds[u])
        world[u] = pts
        col = np.broadcast_to(uav_colour(i), pts.shape).copy()
        # The view directions, turned into the world frame, are stored as the normals.
        nrm = views[u] @ fleet.frames[u].pose[:3, :3].T
        for ext in ("ply", "pcd"):
            files[f"{u}.{ext}"] = write_cloud(out / f"{u}.{ext}", pts, col, nrm)
        if fleet.frames[u].registered:
            merged_parts.append(pts)
            merged_cols.append(col)
            merged_nrm.append(nrm)
    merged = np.concatenate(merged_parts)
    colours = np.concatenate(merged_cols)
    for ext in ("ply", "pcd"):
        files[f"merged.{ext}"] = write_cloud(out / f"merged.{ext}", merged, colours, np.concatenate(merged_nrm))
    dump_scenario(scenario, out / "scenario.json")
    record: dict[str, Any] = {
        "format": 1,
        "mission_id": mission_id,
        "scenario": scenario.name,
        "pose_frame": pose_frame,
        "frame": "world (ENU, metres)",
        "normals": "view direction of each point (unit vector towards the sensor that saw it; 0: seen from both sides)",
        "created_unix": time.time(),
        "voxel_size": builder.voxel_size,
        "points": {"merged": int(merged.shape[0]), **{u: len(c) for u, c in clouds.items()}},
        "ignored_uavs": strangers,
        "files": sorted(files),
        **fleet.to_json(),
    }
    record["merge_seconds"] = time.perf_counter() - t0
    if evaluate:
        record["accuracy"] = score(fleet, merged, scenario, truth or home_priors(scenario, pose_frame), world)
    mm = MissionMap(out, record, files)
    _write_json(out / "merge.json", record)
    return mm


def score(
    fleet: FleetMerge | dict[str, F64], merged: F64, scenario: Scenario, truth: dict[str, F64], per_uav: dict[str, F64]
) -> dict[str, Any]:
    """The ``accuracy`` block of ``merge.json``: merge errors, map accuracy and completeness."""
    poses = {u: f.pose for u, f in fleet.frames.items()} if isinstance(fleet, FleetMerge) else fleet
    acc = map_accuracy(merged, scenario).to_json()
    return {
        "ground_truth": "scenario geometry; UAV frames at their home poses",
        "merge_error": merge_errors(poses, truth),
        "map": acc,
        "per_uav": {u: map_accuracy(p, scenario).to_json() for u, p in per_uav.items()},
    }


def _write_json(path: Path, data: dict[str, Any]) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(_jsonable(data), indent=2) + "\n")
    tmp.replace(path)


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def load_mission_map(target: str | Path, data_dir: str | Path | None = None) -> MissionMap:
    """Open a stored map by directory path, or by mission id under ``data_dir``.

    Raises:
        FileNotFoundError: no such map, or its ``merge.json`` is missing (not complete).
        ValueError: ``merge.json`` is not valid JSON.
    """
    p = Path(target)
    if not (p / "merge.json").is_file() and data_dir is not None:
        p = mission_map_dir(data_dir, str(target))
    meta = p / "merge.json"
    if not meta.is_file():
        where = (
            f" (looked in {p})" if data_dir is not None else " (give a map directory, or a mission id and --data-dir)"
        )
        raise FileNotFoundError(f"no stored map {str(target)!r}{where}")
    try:
        record = json.loads(meta.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{meta}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    files = {f: p / f for f in record.get("files", []) if (p / f).exists()}
    return MissionMap(p, record, files)


def evaluate_stored(mm: MissionMap) -> dict[str, Any]:
    """Recompute the accuracy figures of a stored map from its files and its scenario copy."""
    scenario = load_scenario(mm.directory / "scenario.json")
    merged = mm.cloud("merged")
    frames = {u: np.asarray(f["pose_matrix"]) for u, f in mm.record.get("frames", {}).items()}
    per_uav = {u: mm.cloud(u) for u in frames if (mm.directory / f"{u}.ply").exists()}
    return score(frames, merged, scenario, home_priors(scenario, mm.record.get("pose_frame", "odometry")), per_uav)
