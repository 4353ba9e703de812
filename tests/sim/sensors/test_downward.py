"""Downward depth camera: geometry against analytic floors and the reference ray caster, and its errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.altitude.patches import down_in_camera
from coopsar.geometry import Boxes, raycast
from coopsar.scenario import Scenario
from sim.sensors.downward import DownwardCamera, DownwardCameraParams
from sim.sensors.imu import body_to_world

SMALL = DownwardCameraParams(width=48, height=28)


@pytest.fixture(scope="module")
def boxes(sapience: Scenario) -> Boxes:
    return Boxes.from_scenario(sapience)


@pytest.fixture(scope="module")
def cam() -> DownwardCamera:
    return DownwardCamera(SMALL)


def test_level_camera_sees_flat_floor_and_platform_at_exact_depth(cam: DownwardCamera, boxes: Boxes) -> None:
    pos = np.array([[2.6, 0.15, 1.0], [9.0, 3.2, 2.0]])
    d = cam.render(pos, np.zeros(2), boxes, None)
    assert d.shape == (2, SMALL.height, SMALL.width) and d.dtype == np.float32
    assert np.allclose(d[0], 1.0, atol=1e-5)
    assert np.allclose(d[1], 1.0, atol=1e-5)


def test_matches_reference_raycast_near_walls(cam: DownwardCamera, boxes: Boxes) -> None:
    pos = np.array([[10.5, 3.2, 2.0]])
    yaw, att = 0.4, np.array([[0.1, -0.15]])
    d = cam.render(pos, np.array([yaw]), boxes, None, attitude=att)[0].reshape(-1)
    r = body_to_world([[0.1, -0.15, yaw]])[0]
    dirs = cam.dirs_body @ r.T
    ref = raycast(np.broadcast_to(pos, dirs.shape), dirs, boxes) * cam.depth_per_range
    ok = np.isfinite(ref)
    assert ok.mean() > 0.99
    assert np.allclose(d[ok], ref[ok], atol=1e-5)


@settings(max_examples=30, deadline=None)
@given(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3), st.floats(0.8, 2.0), st.floats(-math.pi, math.pi))
def test_tilted_depth_converts_to_vertical_drop(roll: float, pitch: float, h: float, yaw: float) -> None:
    cam = DownwardCamera(SMALL)
    empty = Boxes(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, dtype=bool))
    d = cam.render(np.array([[0.0, 0.0, h]]), np.array([yaw]), empty, None, attitude=np.array([[roll, pitch]]))[0]
    x, y = SMALL.normalised_coords()
    dx, dy, dz = down_in_camera(roll, pitch)
    drop = d * (dx * x[None, :] + dy * y[:, None] + dz)
    ok = np.isfinite(d)
    assert ok.mean() > 0.9
    assert np.allclose(drop[ok], h, atol=1e-4)


def test_image_axes_columns_forward_rows_right(boxes: Boxes) -> None:
    cam = DownwardCamera(SMALL)
    # Over the platform edge (x = 6.2) facing +x: the forward half (high columns) sees the platform.
    d = cam.render(np.array([[6.2, 3.6, 2.0]]), np.zeros(1), boxes, None)[0]
    assert np.nanmedian(d[:, -5:]) == pytest.approx(1.0, abs=1e-4)
    assert np.nanmedian(d[:, :5]) == pytest.approx(2.0, abs=1e-4)
    # Facing +y over the same edge: rows increase to the right (+x), the platform side.
    d = cam.render(np.array([[6.2, 3.6, 2.0]]), np.array([math.pi / 2]), boxes, None)[0]
    assert np.nanmedian(d[-3:, :]) == pytest.approx(1.0, abs=1e-4)
    assert np.nanmedian(d[:3, :]) == pytest.approx(2.0, abs=1e-4)


def test_below_minimum_depth_is_invalid(cam: DownwardCamera, boxes: Boxes) -> None:
    d = cam.render(np.array([[2.6, 0.15, 0.3]]), np.zeros(1), boxes, None)
    assert np.isnan(d).all()


def test_noise_grows_with_square_of_distance(boxes: Boxes) -> None:
    p = DownwardCameraParams(width=64, height=36, spike_prob=0.0, dropout=0.0, blob_prob=0.0, frame_drop_prob=0.0)
    cam = DownwardCamera(p)
    rng = np.random.default_rng(0)
    pos = np.array([[2.6, 0.15, 1.0], [2.6, 0.15, 2.0]])
    d = cam.render(np.repeat(pos, 20, axis=0), np.zeros(40), boxes, rng)
    s1 = np.nanstd(d[:20] - 1.0)
    s2 = np.nanstd(d[20:] - 2.0)
    assert s1 == pytest.approx(p.noise_coeff * 1.0, rel=0.1)
    assert s2 / s1 == pytest.approx(4.0, rel=0.1)


def test_holes_outliers_and_frame_drops(boxes: Boxes) -> None:
    pos = np.tile([2.6, 0.15, 1.0], (50, 1))
    rng = np.random.default_rng(1)
    p = DownwardCameraParams(width=64, height=36, dropout=0.05, spike_prob=0.02, blob_prob=0.0, frame_drop_prob=0.0)
    d = DownwardCamera(p).render(pos, np.zeros(50), boxes, rng)
    assert np.isnan(d).mean() == pytest.approx(0.05, abs=0.01)
    far = np.abs(d - 1.0) > 0.1
    assert far.mean() == pytest.approx(0.02 * 0.95, abs=0.006)
    p = DownwardCameraParams(width=64, height=36, blob_prob=1.0, frame_drop_prob=1.0)
    d = DownwardCamera(p).render(pos, np.zeros(50), boxes, rng)
    assert np.isnan(d).all()


def test_occlusion_shadow_at_the_platform_edge(boxes: Boxes) -> None:
    p = DownwardCameraParams(width=64, height=36, dropout=0.0, spike_prob=0.0, blob_prob=0.0, shadow_prob=1.0)
    d = DownwardCamera(p).render(np.array([[6.2, 3.6, 2.0]]), np.zeros(1), boxes, np.random.default_rng(2))[0]
    holes = np.isnan(d)
    assert holes.any(axis=1).mean() > 0.9  # one shadow column along the edge
    assert holes.mean() < 0.05


def test_seeded_and_validated(cam: DownwardCamera, boxes: Boxes) -> None:
    pos = np.array([[2.6, 0.15, 1.0]])
    a = cam.render(pos, np.zeros(1), boxes, np.random.default_rng(4))
    b = cam.render(pos, np.zeros(1), boxes, np.random.default_rng(4))
    assert np.array_equal(a, b, equal_nan=True)
    with pytest.raises(ValueError, match="positions"):
        cam.render(np.zeros(3), np.zeros(1), boxes, None)
    with pytest.raises(ValueError, match="attitude"):
        cam.render(pos, np.zeros(1), boxes, None, attitude=np.zeros((2, 2)))
    with pytest.raises(ValueError, match="dropout"):
        DownwardCameraParams(dropout=2.0)
