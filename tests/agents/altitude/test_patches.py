"""The five-patch height estimator: robustness to invalid pixels, outliers, edges and tilt."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.altitude.patches import FivePatchEstimator, down_in_camera
from coopsar.geometry import Boxes
from sim.sensors.downward import DownwardCamera, DownwardCameraParams

SHAPE = (60, 106)


def _floor(h: float, seed: int = 0, holes: float = 0.0, spikes: float = 0.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = h + 0.005 * h * h * rng.standard_normal(SHAPE)
    spike = rng.random(SHAPE) < spikes
    img[spike] = rng.uniform(0.4, 6.0, int(spike.sum()))
    img[rng.random(SHAPE) < holes] = np.nan
    return img


@settings(max_examples=25, deadline=None)
@given(st.floats(0.5, 3.0), st.floats(0.0, 0.6), st.floats(0.0, 0.1), st.integers(0, 1000))
def test_height_of_a_noisy_holed_floor(h: float, holes: float, spikes: float, seed: int) -> None:
    est = FivePatchEstimator(SHAPE)
    m = est.measure(_floor(h, seed, holes, spikes))
    assert m.valid_patches == 5
    assert m.height == pytest.approx(h, abs=0.01 * h * h + 0.002)


def test_invalid_pixel_encodings_are_ignored() -> None:
    est = FivePatchEstimator(SHAPE)
    img = np.full(SHAPE, 1.5)
    img[:, ::3] = 0.0  # RealSense's "no depth"
    img[::2, 1::3] = np.inf
    img[1::2, 1::3] = -1.0
    assert est.measure(img).height == 1.5


def test_all_invalid_gives_no_height() -> None:
    m = FivePatchEstimator(SHAPE).measure(np.full(SHAPE, np.nan))
    assert m.valid_patches == 0 and math.isnan(m.height) and np.isnan(m.patch_heights).all()


def test_a_patch_with_too_few_valid_pixels_is_invalid() -> None:
    est = FivePatchEstimator(SHAPE, min_valid_fraction=0.5)
    img = np.full(SHAPE, 2.0)
    img[20:40, 43:63] = np.nan  # blank the centre patch
    m = est.measure(img)
    assert m.valid_patches == 4 and math.isnan(m.patch_heights[0]) and m.height == 2.0


def test_obstacles_under_two_patches_are_rejected_by_the_median() -> None:
    img = np.full(SHAPE, 2.0)
    img[:30, :53] = 1.2  # a box under the top-left quadrant patch
    img[30:, 53:] = 0.9  # and another under the bottom-right one
    m = FivePatchEstimator(SHAPE).measure(img)
    assert m.height == 2.0
    assert sorted(np.round(m.patch_heights, 3)) == [0.9, 1.2, 2.0, 2.0, 2.0]


def test_even_patch_count_takes_the_middle_value_nearest_the_prediction() -> None:
    img = np.full(SHAPE, 1.0)
    img[:, :53] = 2.0  # the two backward quadrants see the lower floor
    img[20:40, 43:63] = np.nan  # centre patch invalid
    est = FivePatchEstimator(SHAPE)
    assert est.measure(img, predicted=1.95).height == 2.0
    assert est.measure(img, predicted=1.05).height == 1.0
    assert est.measure(img).height == 1.0  # no prediction: the nearer surface, never the mean 1.5


def test_straddling_centre_patch_keeps_the_predicted_level_until_most_pixels_leave_it() -> None:
    est = FivePatchEstimator(SHAPE, patch_fraction=0.08, support_fraction=0.4)
    c0 = int(SHAPE[1] / 2 - est.pw / 2 + 0.5)  # the centre patch's first column
    img = np.full(SHAPE, 2.0)
    img[:, c0 + est.pw + 4 :] = 1.0  # forward quadrants on the platform
    cols = np.arange(SHAPE[1])
    centre = (cols >= c0) & (cols < c0 + est.pw)
    assert centre.sum() == est.pw
    for on_new in range(est.pw + 1):
        im = img.copy()
        new_cols = np.flatnonzero(centre)[est.pw - on_new :]
        im[:, new_cols] = 1.0
        frac_old = 1 - on_new / est.pw
        h_old = est.measure(im, predicted=2.0).height
        h_new = est.measure(im, predicted=1.0).height
        if frac_old >= 0.4:
            assert h_old == 2.0
        if frac_old <= 0.6:
            assert h_new == 1.0
        if frac_old < 0.4:
            assert h_old == 1.0


def test_a_side_face_pixel_is_never_the_height() -> None:
    img = np.full(SHAPE, 2.0)
    img[:, 53:] = 1.0
    img[:, 53] = np.linspace(1.1, 1.9, SHAPE[0])  # the platform's side face, seen edge-on
    img[:, 52] = np.linspace(1.1, 1.9, SHAPE[0])
    m = FivePatchEstimator(SHAPE).measure(img, predicted=2.0)
    assert np.all(np.isnan(m.patch_heights) | np.isin(np.round(m.patch_heights, 6), [1.0, 2.0]))
    assert m.height in (1.0, 2.0)


@settings(max_examples=20, deadline=None)
@given(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3), st.floats(0.7, 2.5))
def test_tilt_compensation_and_nadir_layout(roll: float, pitch: float, h: float) -> None:
    cam = DownwardCamera(DownwardCameraParams(width=SHAPE[1], height=SHAPE[0]))
    empty = Boxes(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, dtype=bool))
    img = cam.render(np.array([[0.0, 0.0, h]]), np.zeros(1), empty, None, attitude=np.array([[roll, pitch]]))[0]
    est = FivePatchEstimator(SHAPE)
    assert est.measure(img, None, down_in_camera(roll, pitch)).height == pytest.approx(h, abs=1e-4)


def test_nadir_patch_follows_the_tilt() -> None:
    # Platform edge 5 cm behind the nadir: tilted 10 deg nose-up the image centre looks 0.35 m ahead,
    # but the nadir-centred layout still reads the platform under the vehicle.
    plat = Boxes(np.array([[-5.0, -5.0, 0.0]]), np.array([[0.05, 5.0, 1.0]]), np.array([True]))
    cam = DownwardCamera(DownwardCameraParams(width=SHAPE[1], height=SHAPE[0]))
    att = np.array([[0.0, math.radians(10.0)]])
    img = cam.render(np.array([[0.0, 0.0, 3.0]]), np.zeros(1), plat, None, attitude=att)[0]
    est = FivePatchEstimator(SHAPE)
    down = down_in_camera(0.0, math.radians(10.0))
    assert est.measure(img, None, down).patch_heights[0] == pytest.approx(2.0, abs=1e-3)
    assert est.measure(img, None, None).patch_heights[0] > 2.5  # image centre: the floor ahead


def test_shape_and_parameter_errors() -> None:
    est = FivePatchEstimator(SHAPE)
    with pytest.raises(ValueError, match="shape"):
        est.measure(np.ones((10, 10)))
    with pytest.raises(ValueError, match="patch_fraction"):
        FivePatchEstimator(SHAPE, patch_fraction=0.9)
    with pytest.raises(ValueError, match="2x2"):
        FivePatchEstimator((1, 5))
