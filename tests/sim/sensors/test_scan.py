"""Planar LiDAR: sectors as coopsar.guidance_io defines them, ranges against a known wall."""

from __future__ import annotations

import numpy as np
import pytest

from coopsar.guidance_io import SCAN_SECTORS, sector_bearings, sectorise
from sim.scene import SimScene
from sim.sensors.scan import PlanarScanner, PlanarScanParams


def test_wall_ahead_gives_its_range_in_sector_zero(wall_scene: SimScene) -> None:
    sc = PlanarScanner(wall_scene, PlanarScanParams(rays_per_sector=4))
    s = sc.scan([[0.0, 0.0, 1.0]], [0.0])
    assert s.shape == (1, SCAN_SECTORS)
    assert s[0, 0] == pytest.approx(3.0 / np.cos(np.radians(0.625)), abs=1e-5)
    # sector s at bearing 5 s deg: a plane at x = 3 is at 3 / cos(bearing) for the nearest beam
    # (the wall ends at y = +-5, so beyond ~59 degrees the beams miss it)
    b = np.radians(5.0 * np.arange(1, 12) - 2.5 * (1 - 1 / 4))
    np.testing.assert_allclose(s[0, 1:12], 3.0 / np.cos(b), atol=1e-5)
    assert np.isinf(s[0, 19:54]).all()


def test_sector_order_is_ccw_from_forward(wall_scene: SimScene) -> None:
    sc = PlanarScanner(wall_scene)
    # facing +y (yaw 90 deg), the wall (at +x) is on the right: bearing -90 deg = sector 54
    s = sc.scan([[0.0, 0.0, 1.0]], [np.pi / 2])
    assert int(np.argmin(s[0])) == 54
    assert s[0, 54] == pytest.approx(3.0, abs=1e-3)
    np.testing.assert_allclose(sector_bearings()[54], -np.pi / 2)
    # facing -y, the wall is on the left: sector 18
    s = sc.scan([[0.0, 0.0, 1.0]], [-np.pi / 2])
    assert int(np.argmin(s[0])) == 18


def test_agrees_with_guidance_io_sectorise(sapience) -> None:
    from sim.scene import SimScene as _S

    scene = _S.from_scenario(sapience)
    sc = PlanarScanner(scene, PlanarScanParams(rays_per_sector=3))
    rng = np.random.default_rng(0)
    pos = rng.uniform([0.5, -0.5, 0.5], [10.5, 4.5, 2.0], (20, 3))
    yaw = rng.uniform(-np.pi, np.pi, 20)
    keys = np.arange(20, dtype=np.uint64)
    s = sc.scan(pos, yaw, keys, np.zeros(20, np.uint64))
    want = sectorise(np.broadcast_to(sc.beam_bearings, sc.raw.shape), sc.raw)
    np.testing.assert_array_equal(s, want)


def test_noise_and_range_limits(wall_scene: SimScene) -> None:
    p = PlanarScanParams(rays_per_sector=1, noise_std=0.01, max_range=5.0)
    sc = PlanarScanner(wall_scene, p)
    n = 400
    s = sc.scan(np.tile([[0.0, 0.0, 1.0]], (n, 1)), np.zeros(n), np.arange(n, dtype=np.uint64), np.zeros(n, np.uint64))
    assert np.std(s[:, 0]) == pytest.approx(0.01, rel=0.2)
    assert abs(np.mean(s[:, 0]) - 3.0) < 0.003
    far = PlanarScanner(wall_scene, p).scan([[-3.0, 0.0, 1.0]], [0.0])
    assert np.isinf(far[0, 0])
    with pytest.raises(ValueError, match="rays_per_sector"):
        PlanarScanParams(rays_per_sector=0)
