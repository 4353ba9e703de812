"""Each deployment rule of agents.safety, checked against its specification."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from agents.safety import SafetyConfig, SafetyLayer, depth_obstacle_points

OPEN = np.full(72, np.inf)


def test_scaling_to_physical_units_with_1ms_cap() -> None:
    cmd = SafetyLayer().apply([1.0, -0.5, 0.0], OPEN, goal_distance_m=5.0)
    assert cmd.v_forward == pytest.approx(1.0)
    assert cmd.yaw_rate == pytest.approx(-0.5)
    assert cmd.v_left == 0.0
    assert cmd.overrides == ()
    over = SafetyLayer().apply([7.0, 0.0, 0.0], OPEN, goal_distance_m=5.0)
    assert over.v_forward == pytest.approx(1.0)


@given(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(-1.0, 1.0))
def test_vertical_speed_never_exceeds_03(vx: float, om: float, vz: float) -> None:
    cmd = SafetyLayer().apply([vx, om, vz], OPEN, goal_distance_m=3.0)
    assert abs(cmd.v_z) <= 0.3 + 1e-12
    assert abs(cmd.v_forward) <= 1.0 + 1e-12
    if abs(vz) > 0.3:
        assert "vz_limit" in cmd.overrides


def test_slow_down_near_target_and_hold_inside_20cm() -> None:
    layer = SafetyLayer()
    speeds = [layer.apply([1.0, 0.0, 0.0], OPEN, d).v_forward for d in (2.0, 0.8, 0.5, 0.3, 0.21)]
    assert speeds[0] == pytest.approx(1.0)
    assert all(a > b for a, b in itertools.pairwise(speeds))
    assert speeds[-1] < 0.02
    held = layer.apply([1.0, 0.7, 0.0], OPEN, 0.15)
    assert (held.v_forward, held.yaw_rate) == (0.0, 0.0)
    assert "arrived" in held.overrides


def test_slow_down_stops_a_lagged_vehicle_within_20cm() -> None:
    """A first-order velocity lag (tau 0.3 s) approaching at full speed comes to rest within 20 cm."""
    layer = SafetyLayer()
    x, v, dt, tau, goal = 0.0, 0.0, 0.05, 0.3, 4.0
    for _ in range(400):
        cmd = layer.apply([1.0, 0.0, 0.0], OPEN, abs(goal - x))
        v += (cmd.v_forward - v) * dt / tau
        x += v * dt
    assert abs(goal - x) <= 0.2
    assert abs(v) < 0.01


@pytest.mark.parametrize("sector", [0, 9, 18, 36, 50, 71])
def test_emergency_avoidance_backs_away_from_closest_return(sector: int) -> None:
    scan = np.full(72, 3.0)
    scan[sector] = 0.5
    scan[(sector + 10) % 72] = 0.55
    cmd = SafetyLayer().apply([1.0, 0.5, 0.2], scan, goal_distance_m=5.0)
    assert cmd.v_forward == pytest.approx(-0.2 * math.cos(math.pi * sector / 36))
    assert cmd.v_left == pytest.approx(-0.2 * math.sin(math.pi * sector / 36))
    assert cmd.yaw_rate == 0.0
    assert "emergency" in cmd.overrides
    # The motion is away from the obstacle: its direction is opposite the sector bearing.
    bearing = math.radians(5 * sector)
    assert cmd.v_forward * math.cos(bearing) + cmd.v_left * math.sin(bearing) == pytest.approx(-0.2)


def test_no_emergency_at_or_above_06m() -> None:
    scan = np.full(72, 0.6)
    paper_only = SafetyLayer(SafetyConfig(brake_range=0.0))
    cmd = paper_only.apply([0.5, 0.0, 0.0], scan, goal_distance_m=5.0)
    assert "emergency" not in cmd.overrides
    assert cmd.v_forward == pytest.approx(0.5)


def test_brake_caps_closing_speed_toward_a_wall_ahead() -> None:
    layer = SafetyLayer()
    speeds = []
    for r in (1.5, 1.1, 0.9, 0.7, 0.61):
        scan = np.full(72, 5.0)
        scan[0] = r
        cmd = layer.apply([1.0, 0.0, 0.0], scan, goal_distance_m=5.0)
        speeds.append(cmd.v_forward)
        cap = max(0.0, (r - 0.6) / (1.2 - 0.6))
        assert cmd.v_forward <= min(1.0, cap) + 1e-9
        assert ("brake" in cmd.overrides) == (r < 1.2)
    assert speeds[0] == pytest.approx(1.0)
    assert all(a > b for a, b in itertools.pairwise(speeds))
    # Moving away from the wall is never braked.
    scan = np.full(72, 5.0)
    scan[0] = 0.7
    back = layer.apply([-0.5, 0.0, 0.0], scan, goal_distance_m=5.0)
    assert back.v_forward == pytest.approx(-0.5)
    assert "brake" not in back.overrides


def test_brake_slides_along_a_wall_instead_of_stopping() -> None:
    scan = np.full(72, 5.0)
    scan[9] = 0.7  # 45 degrees to the left
    cmd = SafetyLayer().apply([1.0, 0.0, 0.0], scan, goal_distance_m=5.0)
    u = np.array([math.cos(math.pi / 4), math.sin(math.pi / 4)])
    closing = cmd.v_forward * u[0] + cmd.v_left * u[1]
    assert closing == pytest.approx((0.7 - 0.6) / 0.6)
    assert cmd.v_forward > 0.5
    assert cmd.v_left < 0.0  # pushed right, away from the wall


@given(
    st.lists(st.floats(0.61, 8.0), min_size=72, max_size=72),
    st.floats(-1.0, 1.0),
)
def test_brake_never_closes_faster_than_the_cap(ranges: list[float], vx: float) -> None:
    scan = np.array(ranges)
    cmd = SafetyLayer().apply([vx, 0.0, 0.0], scan, goal_distance_m=5.0)
    bearings = np.arange(72) * math.pi / 36.0
    closing = cmd.v_forward * np.cos(bearings) + cmd.v_left * np.sin(bearings)
    caps = np.where(scan < 1.2, np.maximum(0.0, scan - 0.6) / 0.6, np.inf)
    assert np.all(closing <= caps + 1e-6)
    assert math.hypot(cmd.v_forward, cmd.v_left) <= abs(vx) + 1e-9


def test_brake_stops_a_lagged_vehicle_clear_of_the_collision_radius() -> None:
    """Flying at a wall at full speed through a 0.3 s velocity lag stops outside the 0.4 m radius."""
    layer = SafetyLayer()
    x, v, dt, tau, wall = 0.0, 0.0, 0.05, 0.3, 4.0
    closest = wall
    for _ in range(400):
        scan = np.full(72, np.inf)
        scan[0] = wall - x
        cmd = layer.apply([1.0, 0.0, 0.0], scan, goal_distance_m=10.0)
        v += (cmd.v_forward - v) * dt / tau
        x += v * dt
        closest = min(closest, wall - x)
    assert closest > 0.5


def test_ledge_blocks_descent_until_cleared_completely() -> None:
    layer = SafetyLayer()
    straddling = [1.0, 1.0, 2.0, 2.0, 1.5]  # part of the footprint still over the 1 m ledge
    cmd = layer.apply([0.5, 0.0, -1.0], OPEN, 3.0, floor_ranges_m=straddling)
    assert cmd.v_z == 0.0
    assert "ledge" in cmd.overrides
    cleared = [2.0, 2.02, 1.98, 2.0, 2.01]
    cmd = layer.apply([0.5, 0.0, -1.0], OPEN, 3.0, floor_ranges_m=cleared)
    assert cmd.v_z == pytest.approx(-0.3)
    climbing = layer.apply([0.5, 0.0, 1.0], OPEN, 3.0, floor_ranges_m=straddling)
    assert climbing.v_z == pytest.approx(0.3)


def test_ledge_blocks_descent_onto_a_close_floor_or_blind_camera() -> None:
    layer = SafetyLayer()
    assert layer.apply([0.0, 0.0, -1.0], OPEN, 3.0, floor_ranges_m=[0.2] * 5).v_z == 0.0
    assert layer.apply([0.0, 0.0, -1.0], OPEN, 3.0, floor_ranges_m=[np.nan] * 5).v_z == 0.0


def test_bad_input_is_refused_with_a_clear_message() -> None:
    layer = SafetyLayer()
    with pytest.raises(ValueError, match="action_norm"):
        layer.apply([1.0, 0.0], OPEN, 1.0)
    with pytest.raises(ValueError, match="scan_m"):
        layer.apply([1.0, 0.0, 0.0], np.ones(10), 1.0)
    with pytest.raises(ValueError, match="goal_distance_m"):
        layer.apply([1.0, 0.0, 0.0], OPEN, -1.0)
    with pytest.raises(ValueError, match="arrive_radius"):
        SafetyConfig(arrive_radius=2.0, slow_radius=1.0)


def test_depth_points_of_a_wall_ahead_lie_on_the_wall_inside_the_view() -> None:
    depth = np.full((24, 32), 1.5)
    depth[0, 0] = np.nan  # a stereo hole is skipped, not read as a return
    pts = depth_obstacle_points(depth)
    assert pts.shape == (48, 3)
    assert np.allclose(pts[:, 0], 1.5)
    assert np.all(np.abs(pts[:, 1]) <= 1.5 * math.tan(math.radians(43.5)) + 1e-9)
    assert np.all(np.abs(pts[:, 2]) <= 1.5 * math.tan(math.radians(29.0)) + 1e-9)
    far = depth_obstacle_points(np.full((24, 32), np.inf))
    assert far.shape == (0, 3)
    assert depth_obstacle_points(depth, max_range=1.2).shape == (0, 3)  # all 1.5 m away
    assert np.array_equal(depth_obstacle_points(depth, max_range=2.0), pts)


def test_brake_sees_a_low_box_under_the_scan_plane_and_lifts_over_it() -> None:
    """The planar scan is clear; a depth point 0.5 m ahead and 0.3 m below stops the dive into it."""
    box = np.array([[0.5, 0.0, -0.3]])
    cmd = SafetyLayer().apply([1.0, 0.0, 0.0], OPEN, goal_distance_m=5.0, obstacle_points=box)
    u = box[0] / np.linalg.norm(box[0])
    assert "brake" in cmd.overrides
    assert cmd.v_forward * u[0] + cmd.v_z * u[2] <= 1e-6  # 0.58 m < 0.6 m: no closing at all
    assert cmd.v_z > 0.0 and cmd.v_z <= 0.3 + 1e-12
    assert cmd.v_forward > 0.0
    scan_only = SafetyLayer().apply([1.0, 0.0, 0.0], OPEN, goal_distance_m=5.0)
    assert scan_only.v_forward == pytest.approx(1.0)
