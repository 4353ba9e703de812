"""VLP-16-like 3-D LiDAR: line geometry and a body-frame cloud of a known wall and floor."""

from __future__ import annotations

import numpy as np
import pytest

from sim.scene import SimScene
from sim.sensors.lidar3d import Lidar3D, Lidar3DParams


def test_lines_and_columns() -> None:
    p = Lidar3DParams(h_resolution_deg=0.4)
    d = p.ray_directions()
    assert d.shape == (16 * 900, 3)
    el = np.degrees(np.arcsin(d[:, 2])).reshape(16, 900)[:, 0]
    np.testing.assert_allclose(el, np.arange(-15, 16, 2), atol=1e-9)
    assert Lidar3DParams(h_resolution_deg=0.2).columns == 1800


def test_wall_and_ground_in_body_frame(wall_scene: SimScene) -> None:
    p = Lidar3DParams(h_resolution_deg=1.0, noise_std=0.0, up_offset=0.0)
    lid = Lidar3D(wall_scene, p)
    yaw = np.pi / 2
    # the vehicle faces +y; the wall (world x = 3) is 3 m to its right: body y = -3
    pc = lid.point_cloud([0.0, 0.0, 1.0], yaw)
    assert pc.dtype == np.float32 and pc.shape[1] == 3
    on_wall = np.abs(pc[:, 1] + 3.0) < 1e-4
    assert on_wall.sum() > 100
    ground = np.abs(pc[:, 2] + 1.0) < 1e-4
    assert ground.sum() > 100
    assert np.all(on_wall | ground)
    r = lid.ranges([[0.0, 0.0, 1.0]], [yaw])
    assert r.shape == (1, 16, 360)
    right = r[0, 7:9, 270]  # azimuth 270 deg = bearing -90 (right), the two lines nearest level
    np.testing.assert_allclose(right, 3.0 / np.cos(np.radians([1.0, 1.0])), rtol=1e-6)


def test_noise_is_centimetre_level(wall_scene: SimScene) -> None:
    lid = Lidar3D(wall_scene, Lidar3DParams(h_resolution_deg=2.0, up_offset=0.0))
    clean = Lidar3D(wall_scene, Lidar3DParams(h_resolution_deg=2.0, up_offset=0.0, noise_std=0.0))
    a = lid.ranges([[0.0, 0.0, 1.0]], [0.0], keys=[3], counters=[0])
    b = clean.ranges([[0.0, 0.0, 1.0]], [0.0])
    ok = np.isfinite(a) & np.isfinite(b)
    assert np.std(a[ok] - b[ok]) == pytest.approx(0.015, rel=0.25)
