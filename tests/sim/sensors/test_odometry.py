"""LiDAR-SLAM odometry error model and the geometric feature-poorness signal."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coopsar.geometry import Boxes
from coopsar.scenario import Scenario
from sim.sensors.odometry import (
    SlamOdometry,
    SlamOdometryParams,
    feature_poorness,
    feature_poorness_from_scan,
    ring_directions,
)


@pytest.fixture(scope="module")
def boxes(sapience: Scenario) -> Boxes:
    return Boxes.from_scenario(sapience)


def test_corridor_is_feature_poor_rooms_are_not(boxes: Boxes) -> None:
    corridor = np.array([[2.6, 0.15, 1.0], [5.6, 0.15, 1.0], [8.6, 0.15, 1.0]])
    rooms = np.array([[1.2, 2.25, 1.0], [5.15, 4.15, 1.0], [10.5, 3.2, 2.0]])
    assert np.all(feature_poorness(corridor, boxes) > 0.7)
    assert np.all(feature_poorness(rooms, boxes) < 0.45)


def test_poorness_of_synthetic_scans() -> None:
    k = 72
    b = np.arange(k) * (2 * math.pi / k)
    c, s = np.abs(np.cos(b)), np.abs(np.sin(b))
    with np.errstate(divide="ignore"):
        square = np.minimum(2.0 / np.where(c > 0, c, 1e-12), 2.0 / np.where(s > 0, s, 1e-12))
        corridor = np.where(s > 1e-9, 1.0 / np.where(s > 0, s, 1e-12), np.inf)
    corridor = np.where(corridor > 100.0, np.inf, corridor)
    assert feature_poorness_from_scan(square, b)[0] < 0.15
    assert feature_poorness_from_scan(corridor, b)[0] > 0.85
    assert feature_poorness_from_scan(np.full(k, np.inf), b)[0] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="bearings"):
        feature_poorness_from_scan(square, b[:10])
    assert ring_directions(8).shape == (8, 3)


def test_xy_and_yaw_accuracy() -> None:
    n = 3000
    p = SlamOdometryParams()
    slam = SlamOdometry(p, np.random.default_rng(0), n)
    pos = np.tile([1.0, 2.0, 1.0], (n, 1))
    for _ in range(50):
        est = slam.step(pos, np.zeros(n), 0.1, 1.0)
    assert np.std(est.pos[:, 0] - 1.0) == pytest.approx(p.xy_std, rel=0.1)
    assert np.std(est.yaw) == pytest.approx(p.yaw_std, rel=0.1)


def test_z_drifts_in_corridors_much_more_than_in_rooms() -> None:
    n = 500
    p = SlamOdometryParams()
    pos = np.zeros((n, 3))
    rooms = SlamOdometry(p, np.random.default_rng(1), n)
    corr = SlamOdometry(p, np.random.default_rng(1), n)
    for _ in range(300):
        rooms.step(pos, np.zeros(n), 0.1, 0.2)
        corr.step(pos, np.zeros(n), 0.1, 0.95)
    room_drift = np.abs(rooms.z_drift)
    corr_drift = np.abs(corr.z_drift)
    assert np.std(rooms.z_drift) == pytest.approx(p.z_walk * math.sqrt(30.0), rel=0.15)
    assert np.median(corr_drift) > 10 * np.median(room_drift)
    excess = (0.95 - p.poor_threshold) / (1 - p.poor_threshold)
    assert np.mean(corr_drift > 0.5 * p.z_slide_min * excess * 30.0) > 0.9


def test_jumps_are_discrete_and_only_when_feature_poor() -> None:
    p = SlamOdometryParams(z_walk=0.0, z_walk_poor=0.0, z_slide_min=0.0, z_slide_max=0.0, jump_rate=5.0)
    slam = SlamOdometry(p, np.random.default_rng(3), 200)
    pos = np.zeros((200, 3))
    slam.step(pos, np.zeros(200), 0.1, 0.0)
    assert np.all(slam.z_drift == 0.0)
    before = slam.z_drift.copy()
    slam.step(pos, np.zeros(200), 0.1, 1.0)
    moved = slam.z_drift != before
    assert 0.2 < moved.mean() < 0.8


def test_seeded_and_validated() -> None:
    outs = [
        SlamOdometry(None, np.random.default_rng(5), 2).step(np.ones((2, 3)), np.zeros(2), 0.1, 0.9).pos
        for _ in range(2)
    ]
    assert np.array_equal(outs[0], outs[1])
    slam = SlamOdometry(None, np.random.default_rng(5), 2)
    with pytest.raises(ValueError, match="true_pos"):
        slam.step(np.ones((3, 3)), np.zeros(2), 0.1, 0.5)
    with pytest.raises(ValueError, match="feature_poorness"):
        slam.step(np.ones((2, 3)), np.zeros(2), 0.1, 1.5)
    with pytest.raises(ValueError, match="z_slide_max"):
        SlamOdometryParams(z_slide_min=0.1, z_slide_max=0.05)
