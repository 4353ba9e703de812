"""Where inspection gets a mission's map: the stored merged map on disk, else the scan clouds.

A mission's merged map (``<data_dir>/maps/<mission>/``, :mod:`gcs.mapping.mission`) is the
registered result: ``merged.ply`` and one ``<uav>.ply`` per UAV, world frame, with the view
direction of each point stored as its normal. It survives restarts, so inspection reads it
first (``runtime.stored_map``), for missions of this run and of every earlier one.

Without a stored map (not merged yet, or the merge failed) the server's per-mission
:class:`gcs.mapping.ingest.MapBuilder` (``runtime.maps``, rebuilt from the durable scan log,
also after a restart) gives per-UAV voxel clouds, each in that UAV's odometry frame, whose
pose in the world is the UAV's home pose (the prior a registered merge starts from). This
module places each cloud and trajectory in the world with that prior and concatenates them.
Trajectories always come from the scan log (each scan's pose), placed like the clouds.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from coopsar.scenario import Scenario
from web.scene.map_view import MissionMap

FINAL_STATES = ("completed", "aborted")


def odom_to_world(scenario: Scenario, uav_id: str, points: NDArray[np.floating]) -> NDArray[np.float64]:
    """Points in ``uav_id``'s odometry frame, expressed in the world (via its home pose)."""
    from web.maps import odom_to_world as place

    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    try:
        home = scenario.uav(uav_id).home
    except KeyError:
        return pts
    return place(pts, home.position, home.yaw)


def mission_state(runtime: Any, mission_id: str) -> str | None:
    """State of a mission held live or finished by the runtime (``None`` when unknown)."""
    m = runtime.missions.get(mission_id)
    if m is not None:
        return str(m.state.value)
    rec = getattr(runtime, "finished", {}).get(mission_id)
    return str(rec.state.value if hasattr(rec.state, "value") else rec.state) if rec is not None else None


def completed_with_maps(runtime: Any) -> list[str]:
    """Missions that have ended and have a stored map or scan clouds, oldest first.

    Every mission of the store counts (earlier runs included); ``runtime.maps`` holds every
    mission with stored scans (:class:`gcs.clouds.MissionClouds`, a finished one's clouds
    are replayed from disk on first access, so the state and stored map are checked first).
    """
    records = runtime.store.missions() if getattr(runtime, "store", None) is not None else []
    ids = [r.id for r in records] + [m for m in runtime.maps if m not in {r.id for r in records}]
    out = []
    for mid in ids:
        if mission_state(runtime, mid) not in FINAL_STATES and not _state_in_store(records, mid):
            continue
        if runtime.stored_map(mid) is not None or _has_scans(runtime, mid):
            out.append(mid)
    return out


def _has_scans(runtime: Any, mission_id: str) -> bool:
    b = runtime.maps.get(mission_id) if mission_id in runtime.maps else None
    return b is not None and bool(b.uav_ids())


def _state_in_store(records: list[Any], mission_id: str) -> bool:
    return any(r.id == mission_id and str(getattr(r.state, "value", r.state)) in FINAL_STATES for r in records)


def _scenario_of(runtime: Any, mission_id: str) -> Scenario:
    m = runtime.missions.get(mission_id)
    if m is not None:
        return m.scenario
    stored = runtime.stored_map(mission_id)
    if stored is not None and (stored.directory / "scenario.json").is_file():
        from coopsar.scenario import load_scenario

        return load_scenario(stored.directory / "scenario.json")
    return runtime.scenario


def _trajectories(runtime: Any, scenario: Scenario, mission_id: str) -> dict[str, NDArray[np.float64]]:
    builder = runtime.maps.get(mission_id) if mission_id in runtime.maps else None
    out: dict[str, NDArray[np.float64]] = {}
    for uav_id in builder.uav_ids() if builder is not None else []:
        traj = builder.trajectory(uav_id)
        if len(traj):
            out[uav_id] = odom_to_world(scenario, uav_id, traj[:, :3])
    return out


def stored_mission_map(runtime: Any, mission_id: str) -> MissionMap | None:
    """The inspection map from the stored merged map files (None when there is none)."""
    from gcs.mapping.export import read_cloud, read_normals

    stored = runtime.stored_map(mission_id)
    if stored is None or not stored.merged_ply.is_file():
        return None
    scenario = _scenario_of(runtime, mission_id)
    order = [u.id for u in scenario.uavs]
    per_uav: dict[str, NDArray[np.float64]] = {}
    normals: dict[str, NDArray[np.float64]] = {}
    for uav_id in order:
        path = stored.directory / f"{uav_id}.ply"
        if path.is_file():
            per_uav[uav_id] = read_cloud(path)
            n = read_normals(path)
            if n is not None and len(n) == len(per_uav[uav_id]):
                normals[f"uav:{uav_id}"] = n
    merged = read_cloud(stored.merged_ply)
    n = read_normals(stored.merged_ply)
    if n is not None and len(n) == len(merged):
        normals["merged"] = n
    return MissionMap(
        mission_id, merged, per_uav, _trajectories(runtime, scenario, mission_id), order, normals, source="stored"
    )


def mission_map(runtime: Any, mission_id: str) -> MissionMap:
    """The inspection map of a mission: its stored merged map, else its scan clouds.

    Raises:
        LookupError: no stored map and no clouds were recorded for that mission.
    """
    stored = stored_mission_map(runtime, mission_id)
    if stored is not None:
        return stored
    builder = runtime.maps.get(mission_id) if mission_id in runtime.maps else None
    if builder is None or not builder.uav_ids():
        raise LookupError(f"mission {mission_id!r} has no stored map and no recorded scans")
    scenario = _scenario_of(runtime, mission_id)
    per_uav: dict[str, NDArray[np.float64]] = {}
    for uav_id in builder.uav_ids():
        per_uav[uav_id] = odom_to_world(scenario, uav_id, builder.cloud(uav_id))
    merged = np.concatenate(list(per_uav.values())) if per_uav else np.zeros((0, 3))
    trajectories = _trajectories(runtime, scenario, mission_id)
    return MissionMap(mission_id, merged, per_uav, trajectories, [u.id for u in scenario.uavs], source="scans")
