"""build_mission_map(): the demo mission's stored, scored map, and reading it back."""

from __future__ import annotations

import json
from pathlib import Path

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
    """Scans with world-frame poses merge with identity priors to the same map.

    The same scans as the odometry-frame mission, each with its pose composed with its UAV's
    home pose: the points stay in the body frame, so the view directions (and the free space
    the merge checks) are the real ones.
    """
    from gcs.mapping.transforms import matrix_to_pose, pose_to_matrix

    homes = {u.id: pose_to_matrix((*u.home.position, u.home.yaw)) for u in demo_mission.scenario.uavs}
    assert len(homes) == 2
    b = MapBuilder(voxel_size=0.05)
    for s in demo_mission.scans:
        assert b.add_scan(s.uav_id, s.seq, matrix_to_pose(homes[s.uav_id] @ pose_to_matrix(s.pose)), s.points)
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
