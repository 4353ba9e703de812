"""PLY/PCD files and the float32 re-centred view payload."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gcs.mapping.export import read_cloud, uav_colour, view_payload, write_cloud


@pytest.mark.parametrize("suffix", [".ply", ".pcd"])
def test_cloud_files_round_trip(tmp_path: Path, suffix: str) -> None:
    import open3d as o3d

    rng = np.random.default_rng(0)
    pts = rng.uniform(-50, 50, (1000, 3))
    cols = np.broadcast_to(uav_colour(1), pts.shape).copy()
    path = write_cloud(tmp_path / f"c{suffix}", pts, cols)
    np.testing.assert_allclose(read_cloud(path), pts, atol=1e-5)
    back = o3d.io.read_point_cloud(str(path))
    np.testing.assert_allclose(np.asarray(back.colors)[0] * 255, uav_colour(1), atol=0.6)
    assert not list(tmp_path.glob(".*tmp*"))


def test_bad_files_are_reported(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        read_cloud(tmp_path / "missing.ply")
    junk = tmp_path / "junk.ply"
    junk.write_text("not a ply\n")
    with pytest.raises(ValueError, match="no points"):
        read_cloud(junk)
    with pytest.raises(ValueError, match=r"\.ply or \.pcd"):
        write_cloud(tmp_path / "x.txt", np.zeros((1, 3)))


def test_view_payload_keeps_millimetres_far_from_the_origin() -> None:
    rng = np.random.default_rng(1)
    pts = np.array([1000.0, -2000.0, 5.0]) + rng.uniform(-10, 10, (5000, 3))
    v = view_payload(pts)
    assert v.points.dtype == np.float32
    assert np.abs(v.world() - pts).max() < 1e-5
    # What float16 absolute coordinates would have cost:
    assert np.abs(pts.astype(np.float16).astype(np.float64) - pts).max() > 0.2


def test_view_payload_thins_to_the_cap() -> None:
    pts = np.random.default_rng(2).normal(size=(10_000, 3))
    v = view_payload(pts, max_points=1000)
    assert v.points.shape == (1000, 3) and v.colours.shape == (1000, 3)
