"""IMU vertical-velocity and attitude error model, and the attitude rotation convention."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.sensors.imu import Imu, ImuParams, body_to_world

angles = st.floats(-math.pi, math.pi, allow_nan=False)


def test_rotation_convention() -> None:
    assert np.allclose(body_to_world([0.0, 0.0, 0.0])[0], np.eye(3))
    r = body_to_world([0.0, 0.0, math.pi / 2])[0]
    assert np.allclose(r @ [1, 0, 0], [0, 1, 0])  # yaw CCW: forward turns to +y
    nose_up = body_to_world([0.0, 0.2, 0.0])[0] @ [1, 0, 0]
    assert nose_up[2] > 0.0  # pitch positive nose up
    right_down = body_to_world([0.2, 0.0, 0.0])[0] @ [0, -1, 0]
    assert right_down[2] < 0.0  # roll positive right wing down


@settings(max_examples=50, deadline=None)
@given(angles, angles, angles)
def test_rotation_is_proper_orthonormal(roll: float, pitch: float, yaw: float) -> None:
    r = body_to_world([roll, pitch, yaw])[0]
    assert np.allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)


def test_rotation_rejects_bad_shape() -> None:
    with pytest.raises(ValueError, match="attitude"):
        body_to_world(np.zeros((4, 2)))


def test_noise_bias_and_walk_statistics() -> None:
    n = 4000
    p = ImuParams()
    imu = Imu(p, np.random.default_rng(1), n)
    b0 = imu.bias.copy()
    assert np.std(b0) == pytest.approx(p.vz_bias_init_std, rel=0.1)
    vel = np.zeros((n, 3))
    vel[:, 2] = 0.7
    att = np.zeros((n, 3))
    dt, steps = 0.1, 300
    for _ in range(steps):
        r = imu.step(vel, att, dt)
    noise = r.vz - 0.7 - imu.bias
    assert np.std(noise) == pytest.approx(p.vz_noise_std, rel=0.1)
    walk = imu.bias - b0
    assert np.std(walk) == pytest.approx(p.vz_bias_walk * math.sqrt(dt * steps), rel=0.15)
    err = r.attitude - att
    assert np.std(err[:, 0]) == pytest.approx(p.attitude_std, rel=0.1)
    assert np.std(err[:, 2]) == pytest.approx(p.yaw_std, rel=0.1)


def test_attitude_error_is_correlated_not_white() -> None:
    imu = Imu(ImuParams(), np.random.default_rng(2), 2000)
    att = np.zeros((2000, 3))
    a = imu.step(np.zeros((2000, 3)), att, 0.033).attitude[:, 0]
    b = imu.step(np.zeros((2000, 3)), att, 0.033).attitude[:, 0]
    assert np.corrcoef(a, b)[0, 1] > 0.95


def test_seeded_reproducible_and_validated() -> None:
    runs = []
    for _ in range(2):
        imu = Imu(None, np.random.default_rng(7), 3)
        runs.append(imu.step(np.ones((3, 3)), np.zeros((3, 3)), 0.05).vz)
    assert np.array_equal(runs[0], runs[1])
    imu = Imu(None, np.random.default_rng(7), 3)
    with pytest.raises(ValueError, match="true_vel"):
        imu.step(np.ones((2, 3)), np.zeros((3, 3)), 0.05)
    with pytest.raises(ValueError, match="dt"):
        imu.step(np.ones((3, 3)), np.zeros((3, 3)), 0.0)
    with pytest.raises(ValueError, match="vz_noise_std"):
        ImuParams(vz_noise_std=-1.0)
