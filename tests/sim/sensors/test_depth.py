"""Forward depth camera against analytic geometry: a wall at a known distance."""

from __future__ import annotations

import numpy as np
import pytest

from coopsar.guidance_io import normalise_depth
from sim.scene import SimScene
from sim.sensors.depth import DepthCamera, DepthCameraParams


def test_wall_gives_its_distance_as_z_depth(wall_scene: SimScene) -> None:
    cam = DepthCamera(wall_scene, DepthCameraParams(width=32, height=24))
    pos = np.array([[0.0, 0.0, 1.25], [1.0, 0.0, 1.25]])
    d = cam.render(pos, [0.0, 0.0])
    assert d.shape == (2, 24, 32) and d.dtype == np.float32
    # rows above the horizon see only the wall (a plane x = 3): z-depth is constant
    top = d[:, :6, :]
    np.testing.assert_allclose(top[0], 3.0, atol=1e-5)
    np.testing.assert_allclose(top[1], 2.0, atol=1e-5)
    # the bottom row sees the ground: z-depth = height / tan(elevation) < wall distance
    assert np.all(d[0, -1, :] < 3.0)


def test_yaw_turns_the_view(wall_scene: SimScene) -> None:
    cam = DepthCamera(wall_scene)
    d = cam.render([[0.0, 0.0, 1.25]], [np.pi])
    assert np.isinf(d[0, :6]).all()


def test_range_limits(wall_scene: SimScene) -> None:
    cam = DepthCamera(wall_scene, DepthCameraParams(max_range=6.0, min_range=0.4))
    far = cam.render([[-4.0, 0.0, 1.25]], [0.0])
    assert np.isinf(far[0, :6]).all()
    near = cam.render([[2.7, 0.0, 1.25]], [0.0])
    assert np.isnan(near[0, :6]).all()
    assert (normalise_depth(near)[0, :6] == 0.0).all()


def test_noise_grows_with_distance_and_matches_datasheet(wall_scene: SimScene) -> None:
    p = DepthCameraParams(width=64, height=48, dropout=0.0, shadow_prob=0.0)
    cam = DepthCamera(wall_scene, p)
    stds = {}
    for dist in (1.0, 4.0):
        pos = np.array([[3.0 - dist, 0.0, 1.25]] * 8)
        d = cam.render(pos, np.zeros(8), keys=np.arange(8, dtype=np.uint64), counters=np.zeros(8, np.uint64))
        wall = d[:, :10, :]
        stds[dist] = float(np.std(wall - dist))
        assert abs(float(np.mean(wall)) - dist) < 3.0 * stds[dist] / np.sqrt(wall.size) + 1e-3
    assert stds[4.0] == pytest.approx(p.noise_coeff * 16.0, rel=0.1)
    assert stds[1.0] == pytest.approx(p.noise_coeff, rel=0.1)


def test_holes_at_occlusion_edges_and_speckle(wall_scene: SimScene) -> None:
    cam = DepthCamera(wall_scene, DepthCameraParams(width=64, height=48, dropout=0.02, shadow_prob=1.0))
    # looking along the wall's end: the wall ends at y = -5, beyond it the ground far away
    pos = np.array([[0.0, -5.0, 1.25]])
    d = cam.render(pos, [0.3], keys=np.array([7], np.uint64), counters=np.array([0], np.uint64))
    holes = np.isnan(d[0])
    assert 0.005 < holes.mean() < 0.2
    same = cam.render(pos, [0.3], keys=np.array([7], np.uint64), counters=np.array([0], np.uint64))
    np.testing.assert_array_equal(np.isnan(same), np.isnan(d))
    other = cam.render(pos, [0.3], keys=np.array([7], np.uint64), counters=np.array([1], np.uint64))
    assert not np.array_equal(np.isnan(other), np.isnan(d))


def test_field_of_view_edges() -> None:
    p = DepthCameraParams(width=87, height=58)
    d, fwd = p.ray_directions()
    yaw = np.degrees(np.arctan2(d[:, 1], d[:, 0]))
    pitch = np.degrees(np.arctan2(d[:, 2], np.hypot(d[:, 0], d[:, 1])))
    assert yaw.max() == pytest.approx(43.5, abs=1.0)
    assert yaw.min() == pytest.approx(-43.5, abs=1.0)
    centre_col = d.reshape(58, 87, 3)[:, 43]
    assert np.degrees(np.arctan2(centre_col[0, 2], centre_col[0, 0])) == pytest.approx(29.0, abs=1.0)
    assert pitch.max() <= 29.0 + 1e-9
    np.testing.assert_allclose(fwd, d[:, 0])


def test_bad_params() -> None:
    with pytest.raises(ValueError, match="resolution"):
        DepthCameraParams(width=0)
    with pytest.raises(ValueError, match="range"):
        DepthCameraParams(min_range=7.0, max_range=6.0)


def test_normalised_output_is_exactly_guidance_io(sapience) -> None:
    scene = SimScene.from_scenario(sapience)
    cam = DepthCamera(scene, DepthCameraParams(width=40, height=30))
    rng = np.random.default_rng(4)
    pos = rng.uniform([0.5, -0.5, 0.3], [10.5, 4.5, 2.2], (16, 3))
    yaw = rng.uniform(-np.pi, np.pi, 16)
    keys, ctr = np.arange(16, dtype=np.uint64), np.full(16, 5, np.uint64)
    metres = cam.render(pos, yaw, keys, ctr).copy()
    norm = cam.render(pos, yaw, keys, ctr, normalised=True)
    np.testing.assert_array_equal(norm, normalise_depth(metres))
    assert np.isnan(metres).any() and np.isinf(metres).any()
