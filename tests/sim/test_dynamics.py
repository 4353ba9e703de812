"""Quadrotor dynamics: overshooting velocity response, limits, landing, take-off, collision."""

from __future__ import annotations

import numpy as np
import pytest

from sim.dynamics import Quadrotor, QuadrotorParams
from sim.scene import SimScene


def _fly(q: Quadrotor, cmd: list[float], seconds: float, dt: float = 0.02) -> list[np.ndarray]:
    out = []
    for _ in range(round(seconds / dt)):
        q.step(np.tile(cmd, (q.n, 1)), dt)
        out.append(q.vel.copy())
    return out


def test_velocity_step_overshoots_and_settles(wall_scene: SimScene) -> None:
    p = QuadrotorParams()
    q = Quadrotor(1, wall_scene, p)
    q.reset([0], [[-8.0, 0.0, 1.5]], [0.0])
    v = np.array([s[0, 0] for s in _fly(q, [1.0, 0.0, 0.0, 0.0], 4.0)])
    peak = v.max()
    assert peak > 1.03, f"no overshoot: peak {peak:.3f}"
    assert peak == pytest.approx(1.0 + p.overshoot(), abs=0.03)
    assert abs(v[-1] - 1.0) < 0.01
    assert np.argmax(v) < np.flatnonzero(np.abs(v - 1.0) < 0.01)[-1]


def test_overshoot_carries_past_a_stop(wall_scene: SimScene) -> None:
    q = Quadrotor(1, wall_scene)
    q.reset([0], [[-8.0, 0.0, 1.5]], [0.0])
    _fly(q, [1.0, 0.0, 0.0, 0.0], 3.0)
    x_stop = q.pos[0, 0]
    v = np.array([s[0, 0] for s in _fly(q, [0.0, 0.0, 0.0, 0.0], 3.0)])
    assert v.min() < -0.03
    assert q.pos[0, 0] - x_stop > 0.3


def test_acceleration_limited(wall_scene: SimScene) -> None:
    p = QuadrotorParams(accel_max_xy=1.0)
    q = Quadrotor(1, wall_scene, p)
    q.reset([0], [[-8.0, 0.0, 1.5]], [0.0])
    v = np.array([s[0, 0] for s in _fly(q, [2.0, 0.0, 0.0, 0.0], 1.0)])
    assert np.max(np.diff(v) / 0.02) <= 1.0 + 1e-9
    assert v[-1] < 1.05


def test_body_frame_and_yaw_rate(wall_scene: SimScene) -> None:
    q = Quadrotor(1, wall_scene)
    q.reset([0], [[-5.0, 0.0, 1.5]], [np.pi / 2])
    _fly(q, [0.5, 0.0, 0.0, 0.0], 3.0)
    assert q.vel[0, 1] == pytest.approx(0.5, abs=0.02)
    assert abs(q.vel[0, 0]) < 0.02
    _fly(q, [0.0, 0.0, 0.0, 1.0], 2.0)
    assert q.yaw_rate[0] == pytest.approx(1.0, abs=0.02)
    np.testing.assert_allclose(q.body_velocity()[0, :2], [0.0, 0.0], atol=0.05)


def test_landing_landed_state_and_takeoff(platform_scene: SimScene) -> None:
    q = Quadrotor(2, platform_scene)
    q.reset([0, 1], [[0.0, 5.0, 1.0], [-4.5, 0.0, 2.0]], [0.0, 0.0])
    _fly(q, [0.0, 0.0, -0.5, 0.0], 5.0)
    assert q.landed.all() and not q.collided.any()
    np.testing.assert_allclose(q.pos[:, 2], [0.0, 1.0])
    assert np.all(q.vel == 0.0)
    before = q.pos.copy()
    _fly(q, [0.8, 0.0, 0.0, 0.5], 1.0)
    np.testing.assert_array_equal(q.pos, before)
    _fly(q, [0.0, 0.0, 0.5, 0.0], 2.0)
    assert not q.landed.any()
    assert np.all(q.pos[:, 2] > before[:, 2] + 0.5)


def test_hard_touchdown_is_a_crash(wall_scene: SimScene) -> None:
    p = QuadrotorParams(speed_max_z=3.0, max_touchdown_speed=1.0)
    q = Quadrotor(1, wall_scene, p)
    q.reset([0], [[-5.0, 0.0, 3.0]], [0.0])
    _fly(q, [0.0, 0.0, -3.0, 0.0], 3.0)
    assert q.collided[0]


def test_collision_with_wall_at_radius(wall_scene: SimScene) -> None:
    p = QuadrotorParams(radius=0.4)
    q = Quadrotor(1, wall_scene, p)
    q.reset([0], [[0.0, 0.0, 1.0]], [0.0])
    for _ in range(400):
        q.step([[0.5, 0.0, 0.0, 0.0]], 0.02)
        if q.collided[0]:
            break
    assert q.collided[0]
    assert q.pos[0, 0] == pytest.approx(3.0 - 0.4, abs=0.02)
    frozen = q.pos.copy()
    q.step([[0.5, 0.0, 0.0, 0.0]], 0.1)
    np.testing.assert_array_equal(q.pos, frozen)


def test_platform_side_collides_top_does_not(platform_scene: SimScene) -> None:
    q = Quadrotor(2, platform_scene)
    q.reset([0, 1], [[-1.5, 0.0, 0.5], [-4.5, 0.0, 1.2]], [np.pi, 0.0])
    _fly(q, [0.5, 0.0, 0.0, 0.0], 4.0)
    assert q.collided[0]
    assert q.pos[0, 0] == pytest.approx(-3.0 + 0.4, abs=0.02)
    assert not q.collided[1]


def test_out_of_bounds_and_reset_into_wall(wall_scene: SimScene) -> None:
    q = Quadrotor(2, wall_scene)
    q.reset([0, 1], [[-9.8, 0.0, 1.0], [3.1, 0.0, 1.0]], [np.pi, 0.0])
    assert not q.collided[0] and q.collided[1]
    _fly(q, [1.0, 0.0, 0.0, 0.0], 1.0)
    assert q.collided[0]


def test_attitude_follows_acceleration(wall_scene: SimScene) -> None:
    q = Quadrotor(1, wall_scene)
    q.reset([0], [[-8.0, 0.0, 1.5]], [0.3])
    q.step([[1.0, 0.0, 0.0, 0.0]], 0.2)
    roll, pitch = q.attitude()
    assert pitch[0] < -0.05 and abs(roll[0]) < 1e-6


def test_bad_inputs(wall_scene: SimScene) -> None:
    with pytest.raises(ValueError, match="vel_damping"):
        QuadrotorParams(vel_damping=0.0)
    q = Quadrotor(1, wall_scene)
    with pytest.raises(ValueError, match="finite"):
        q.step([[np.nan, 0, 0, 0]], 0.1)
    with pytest.raises(ValueError, match="dt"):
        q.step([[0, 0, 0, 0]], 0.0)


def test_a_vehicle_flies_under_a_mezzanine_and_lands_on_top_of_it() -> None:
    """Under the slab the floor is the ground (no teleport onto the slab); from above the top is the floor."""
    from tests.coopsar.mezzanine import SLAB_BOTTOM, SLAB_TOP, mezzanine_scenario

    scene = SimScene.from_scenario(mezzanine_scenario())
    q = Quadrotor(2, scene)
    q.reset([0, 1], [[2.0, 3.0, 1.0], [2.0, 3.0, 3.2]], [0.0, 0.0])
    assert q.floor_z().tolist() == [0.0, 0.0]
    _fly(q, [0.8, 0.0, 0.0, 0.0], 6.0)  # both cross x = 4 into the slab's footprint
    assert np.all(q.pos[:, 0] > 5.0)
    assert not q.collided.any() and not q.landed.any()
    assert q.pos[0, 2] == pytest.approx(1.0, abs=0.05)  # still under the slab
    assert q.floor_z().tolist() == [0.0, SLAB_TOP]
    _fly(q, [0.0, 0.0, -0.5, 0.0], 4.0)
    assert q.landed.all() and not q.collided.any()
    assert q.pos[:, 2].tolist() == [0.0, SLAB_TOP]
    q.reset([0], [[6.0, 3.0, 1.0]], [0.0])
    _fly(q, [0.0, 0.0, 0.8, 0.0], 3.0)  # climbing into the slab from below is a crash
    assert q.collided[0] and q.pos[0, 2] < SLAB_BOTTOM
