"""Where inspection gets a mission's map: the server's per-mission scan clouds.

The server keeps one :class:`gcs.mapping.ingest.MapBuilder` per mission (``runtime.maps``,
rebuilt from the durable scan log after a restart):
per-UAV voxel clouds, each in that UAV's odometry frame, whose pose in the world is the
UAV's home pose (the prior a registered merge starts from). This module places each cloud
and trajectory in the world with that prior and concatenates them into the merged map.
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
    """Missions that have ended and have scan clouds, oldest first.

    ``runtime.maps`` holds every mission with stored scans (:class:`gcs.clouds.MissionClouds`);
    a finished one's clouds are replayed from disk on first access, so the state is checked first.
    """
    ended = [mid for mid in runtime.maps if mission_state(runtime, mid) in FINAL_STATES]
    return [mid for mid in ended if (b := runtime.maps.get(mid)) is not None and b.uav_ids()]


def mission_map(runtime: Any, mission_id: str) -> MissionMap:
    """Build the inspection map of a mission from the runtime's scan clouds.

    Raises:
        LookupError: no clouds were recorded for that mission.
    """
    builder = runtime.maps.get(mission_id)
    if builder is None or not builder.uav_ids():
        raise LookupError(f"mission {mission_id!r} has no recorded scans")
    m = runtime.missions.get(mission_id)
    scenario: Scenario = m.scenario if m is not None else runtime.scenario
    per_uav: dict[str, NDArray[np.float64]] = {}
    trajectories: dict[str, NDArray[np.float64]] = {}
    for uav_id in builder.uav_ids():
        per_uav[uav_id] = odom_to_world(scenario, uav_id, builder.cloud(uav_id))
        traj = builder.trajectory(uav_id)
        if len(traj):
            trajectories[uav_id] = odom_to_world(scenario, uav_id, traj[:, :3])
    merged = np.concatenate(list(per_uav.values())) if per_uav else np.zeros((0, 3))
    return MissionMap(mission_id, merged, per_uav, trajectories, [u.id for u in scenario.uavs])
