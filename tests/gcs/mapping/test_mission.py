"""build_mission_map(): the demo mission's stored, scored map, and reading it back."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from gcs.mapping.ingest import MapBuilder
from gcs.mapping.mission import build_mission_map, evaluate_stored, load_mission_map, mission_map_dir
from tests.gcs.mapping.conftest import StoredMission


def test_demo_map_is_stored_with_every_file(demo_mission: StoredMission) -> None:
    d = mission_map_dir(demo_mission.data_dir, "mapping")
    assert demo_mission.result.directory == d
    for name in ("merged.ply", "merged.pcd", "uav1.ply", "uav2.pcd", "merge.json", "scenario.json"):
        assert (d / name).is_file(), name
    rec = json.loads((d / "merge.json").read_text())
    assert rec["mission_id"] == "mapping" and rec["reference"] == "uav1"
    pair = rec["pairs"][0]
    assert {"fitness", "inlier_rmse", "accepted", "reason", "transformation"} <= set(pair)
    assert rec["frames"]["uav2"]["registered"], rec["frames"]["uav2"]["reason"]


def test_demo_map_is_accurate_and_complete(demo_mission: StoredMission) -> None:
    acc = demo_mission.result.record["accuracy"]
    err = acc["merge_error"]["uav2"]
    assert err["rotation_deg"] < 0.5 and err["translation_m"] < 0.05
    m = acc["map"]
    assert m["median"] < 0.03 and m["within_tolerance"] > 0.9
    assert m["completeness_vertical"] > 0.3
    # Two UAVs see more than either alone.
    assert m["completeness"] > max(p["completeness"] for p in acc["per_uav"].values())


def test_stored_map_reads_back_and_rescoring_agrees(demo_mission: StoredMission) -> None:
    mm = load_mission_map("mapping", demo_mission.data_dir)
    merged = mm.cloud("merged")
    assert merged.shape[0] == mm.record["points"]["merged"]
    again = evaluate_stored(mm)
    assert again["map"]["completeness"] == pytest.approx(mm.record["accuracy"]["map"]["completeness"], abs=1e-3)
    assert load_mission_map(mm.directory).record["mission_id"] == "mapping"


def test_world_frame_poses_give_identity_priors(demo_mission: StoredMission, tmp_path: Path) -> None:
    """Clouds already in the world frame merge with identity priors to the same map."""
    from gcs.mapping.transforms import apply, pose_to_matrix

    b = MapBuilder(voxel_size=0.05)
    for i, u in enumerate(demo_mission.scenario.uavs):
        pts = apply(pose_to_matrix((*u.home.position, u.home.yaw)), demo_mission.builder.cloud(u.id))
        b.add_scan(u.id, 0, (0.0, 0.0, 0.0, 0.0), pts.astype(np.float32))
        assert i < 2
    mm = build_mission_map(b, demo_mission.scenario, "world-poses", tmp_path, pose_frame="world")
    assert mm.record["frames"]["uav2"]["registered"]
    assert mm.record["accuracy"]["merge_error"]["uav2"]["translation_m"] < 0.05


def test_bad_requests(demo_mission: StoredMission, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="safe directory name"):
        mission_map_dir(tmp_path, "../escape")
    with pytest.raises(ValueError, match="no UAV"):
        build_mission_map(MapBuilder(), demo_mission.scenario, "empty", tmp_path)
    with pytest.raises(FileNotFoundError):
        load_mission_map("nothing-here", tmp_path)
