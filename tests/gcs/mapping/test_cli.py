"""The ``coopsar map`` commands as a user runs them (real processes)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from coopsar.scenario import Scenario
from gcs.mapping.export import read_cloud, write_cloud
from gcs.mapping.transforms import apply, matrix_to_pose, pose_to_matrix, transform_error
from tests.gcs.mapping.conftest import CloudPair, StoredMission

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[3]


def _coopsar(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "coopsar", *args], cwd=ROOT, capture_output=True, text=True, timeout=300
    )


def test_map_merge_on_plain_ply_files(sapience_pair: CloudPair, tmp_path: Path) -> None:
    p = sapience_pair
    a, b, out = tmp_path / "a.ply", tmp_path / "b.pcd", tmp_path / "merged.ply"
    write_cloud(a, p.target)
    write_cloud(b, p.source)
    x, y, z, yaw = matrix_to_pose(p.truth @ pose_to_matrix((0.6, -0.4, 0.0, math.radians(11.0))))
    r = _coopsar(
        "map", "merge", str(a), str(b), "--prior", f"{x},{y},{z},{math.degrees(yaw)}", "-o", str(out), "--json"
    )
    assert r.returncode == 0, r.stderr + r.stdout
    res = json.loads(r.stdout)
    rot, trans = transform_error(np.asarray(res["transformation"]), p.truth)
    assert res["accepted"] and rot < 0.5 and trans < 0.03
    merged = read_cloud(out)
    assert len(merged) == len(p.target) + len(p.source)
    np.testing.assert_allclose(merged[len(p.target) :], apply(np.asarray(res["transformation"]), p.source), atol=1e-4)


def test_map_merge_refusal_exits_1_and_writes_nothing(sapience_pair: CloudPair, tmp_path: Path) -> None:
    a, b, out = tmp_path / "a.ply", tmp_path / "b.ply", tmp_path / "out.ply"
    write_cloud(a, sapience_pair.target)
    write_cloud(b, sapience_pair.source + np.array([300.0, 0.0, 0.0]))
    r = _coopsar("map", "merge", str(a), str(b), "--prior", "0,0,0,0", "-o", str(out))
    assert r.returncode == 1
    assert "REFUSED" in r.stdout and "fitness" in r.stdout
    assert not out.exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("--prior", "1,2,3"), "four"),
        (("--prior", "a,b,c,d"), "four numbers"),
        (("--prior", "0,0,0,0", "--voxel", "-1"), "voxel"),
    ],
)
def test_map_merge_bad_arguments(sapience_pair: CloudPair, tmp_path: Path, args: tuple[str, ...], message: str) -> None:
    a = tmp_path / "a.ply"
    write_cloud(a, sapience_pair.target)
    r = _coopsar("map", "merge", str(a), str(a), *args)
    assert r.returncode == 2 and message in r.stderr
    r = _coopsar("map", "merge", str(tmp_path / "missing.ply"), str(a), "--prior", "0,0,0,0")
    assert r.returncode == 2 and "no such file" in r.stderr


def test_map_eval_prints_the_stored_figures(demo_mission: StoredMission) -> None:
    r = _coopsar("map", "eval", "mapping", "--data-dir", str(demo_mission.data_dir))
    assert r.returncode == 0, r.stderr
    for word in ("uav2", "rot err deg", "complete", "merged", "fitness"):
        assert word in r.stdout
    r = _coopsar("map", "eval", str(demo_mission.result.directory), "--json")
    acc = json.loads(r.stdout)["accuracy"]
    assert acc["map"]["completeness"] > 0.3
    r = _coopsar("map", "eval", "no-such-mission", "--data-dir", str(demo_mission.data_dir))
    assert r.returncode == 1 and "no stored map" in r.stderr


def test_stored_mission_maps_keep_view_directions_as_normals(demo_mission: StoredMission) -> None:
    from gcs.mapping.export import read_normals
    from gcs.mapping.mission import load_mission_map

    mm = load_mission_map("mapping", demo_mission.data_dir)
    for name in ("uav1.ply", "uav2.pcd", "merged.ply"):
        views = read_normals(mm.directory / name)
        assert views is not None and views.shape == read_cloud(mm.directory / name).shape
        norms = np.linalg.norm(views, axis=1)
        assert np.all((np.abs(norms - 1.0) < 1e-6) | (norms == 0.0)) and (norms > 0).mean() > 0.99


def test_map_merge_oriented_uses_the_files_normals(sapience: Scenario, tmp_path: Path) -> None:
    """Simulated sapience flights written with their view directions as normals, merged by the CLI."""
    from gcs.mapping.simulate import simulate_map

    sim = simulate_map(sapience, 1, points_per_uav=30_000)
    truth = sim.true_relative("uav1", "uav2")
    a, b = tmp_path / "uav1.ply", tmp_path / "uav2.ply"
    write_cloud(a, sim.clouds["uav1"], normals=sim.views["uav1"])
    write_cloud(b, sim.clouds["uav2"], normals=sim.views["uav2"])
    x, y, z, yaw = matrix_to_pose(truth)
    r = _coopsar("map", "merge", str(a), str(b), "--prior", f"{x},{y},{z},{math.degrees(yaw)}", "--oriented", "--json")
    assert r.returncode == 0, r.stderr + r.stdout
    res = json.loads(r.stdout)
    rot, trans = transform_error(np.asarray(res["transformation"]), truth)
    assert res["accepted"] and rot < 0.25 and trans < 0.03


def test_map_merge_oriented_needs_normals(sapience_pair: CloudPair, tmp_path: Path) -> None:
    a, b = tmp_path / "a.ply", tmp_path / "b.ply"
    write_cloud(a, sapience_pair.target)
    write_cloud(b, sapience_pair.source)
    r = _coopsar("map", "merge", str(a), str(b), "--prior", "0,0,0,0", "--oriented")
    assert r.returncode == 2 and "store no normals" in r.stderr
