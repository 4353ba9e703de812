"""Each deployment rule of agents.safety, checked against its specification."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.safety import SafetyConfig, SafetyLayer, depth_obstacle_points, floor_footprint
from coopsar.geometry import Boxes
from sim.sensors.downward import DownwardCamera, DownwardCameraParams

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


CFG = SafetyConfig()


def door_scan(x: float, y: float, width: float, yaw: float = 0.0, thickness: float = 0.2) -> np.ndarray:
    """The 72-sector planar scan (4 rays a sector) at ``(x, y)`` before a door in the wall ``x = 0``.

    The door is ``width`` wide, centred on ``y = 0``; the wall is ``thickness`` thick and runs
    10 m to each side (ray-cast with the project's geometry, as the simulator's scanner does).
    """
    from coopsar.geometry import Boxes, raycast

    half, t = width / 2.0, thickness / 2.0
    boxes = Boxes(
        np.array([[-t, -10.0, -5.0], [-t, half, -5.0]]),
        np.array([[t, -half, 5.0], [t, 10.0, 5.0]]),
        np.array([False, False]),
    )
    bearings = (np.arange(72 * 4) + 0.5) / 4 * math.radians(5.0) - math.radians(2.5)
    dirs = np.stack([np.cos(bearings + yaw), np.sin(bearings + yaw), np.zeros_like(bearings)], axis=1)
    r = raycast(np.tile([x, y, 0.0], (len(dirs), 1)), dirs, boxes)
    return r.reshape(72, 4).min(axis=1)


def test_ranges_derive_from_the_radius_and_the_braking_distance() -> None:
    assert CFG.stop_range == pytest.approx(CFG.radius + CFG.stop_margin)
    assert CFG.emergency_range == pytest.approx(CFG.radius + CFG.emergency_margin)
    assert CFG.brake_range == pytest.approx(CFG.stop_range + CFG.braking_distance(CFG.max_speed))
    big = SafetyConfig(radius=0.6)
    assert big.stop_range == pytest.approx(CFG.stop_range + 0.2)
    assert big.brake_range == pytest.approx(CFG.brake_range + 0.2)
    # stopping_speed inverts braking_distance
    for v in (0.0, 0.1, 0.5, 1.0):
        assert float(CFG.stopping_speed(CFG.braking_distance(v))) == pytest.approx(v)
    assert SafetyConfig(braking=False).brake_range == 0.0
    with pytest.raises(ValueError, match="stop_margin"):
        SafetyConfig(stop_margin=0.01, emergency_margin=0.05)


@pytest.mark.parametrize("sector", [0, 9, 18, 30, 50, 71])
def test_emergency_backs_off_along_the_normal_and_keeps_the_rest(sector: int) -> None:
    scan = np.full(72, 3.0)
    scan[sector] = CFG.emergency_range - 0.03
    cmd = SafetyLayer().apply([0.6, 0.5, 0.2], scan, goal_distance_m=5.0)
    assert "emergency" in cmd.overrides
    assert cmd.yaw_rate == 0.0  # the paper's rule: no turning while backing off
    bearing = math.radians(5 * sector)
    u = np.array([math.cos(bearing), math.sin(bearing)])
    v = np.array([cmd.v_forward, cmd.v_left])
    wanted = np.array([0.6, 0.0])
    # No closing at all, plus the 0.2 m/s push-out along the normal ...
    assert v @ u == pytest.approx(min(wanted @ u, 0.0) - 0.2)
    # ... and the tangential part of the command is kept, not replaced.
    tangent = np.array([-u[1], u[0]])
    assert v @ tangent == pytest.approx(wanted @ tangent)


def test_in_a_gap_the_command_is_kept_and_centring_is_not_overridden() -> None:
    """Centred in a 1.05 m door (2 x radius + 0.25): forward and a small centring correction pass untouched."""
    layer = SafetyLayer()
    for x in (-0.6, -0.3, -0.1, 0.0, 0.1, 0.3):
        scan = door_scan(x, 0.0, 1.05)
        v, overrides = layer.avoid([0.6, 0.0, 0.0], scan)
        assert "emergency" not in overrides
        assert abs(v[1]) < 1e-6  # symmetric: no sideways push
        assert v[0] >= 0.2, f"stalled at x={x}: {v}"
    scan = door_scan(0.0, 0.03, 1.05)  # 3 cm left of centre, correcting right
    v, overrides = layer.avoid([0.6, -0.05, 0.0], scan)
    assert v.tolist() == pytest.approx([0.6, -0.05, 0.0])
    assert overrides == []


@settings(max_examples=80, deadline=None)
@given(st.floats(0.95, 1.4), st.floats(-0.9, 0.3), st.floats(-1.0, 1.0), st.floats(-0.3, 0.3))
def test_any_gap_the_graph_accepts_is_flown_forward(width: float, x: float, frac: float, yaw: float) -> None:
    """Anywhere in or before a door, clear of the stop range: forward progress, no back-off, no sideways override."""
    y = frac * (width / 2.0 - CFG.stop_range - 0.01)
    scan = door_scan(x, y, width, yaw=yaw)
    forward = np.array([math.cos(yaw), -math.sin(yaw), 0.0])  # the gap's axis (+x) in the body frame
    v, overrides = SafetyLayer().avoid(0.6 * forward, scan)
    assert "emergency" not in overrides
    assert v @ forward > 0.05  # still moving through the gap
    assert np.linalg.norm(v - (v @ forward) * forward) <= v @ forward  # what is added is a correction, not a turn


def test_too_close_in_a_gap_removes_the_closing_part_and_pushes_toward_the_centre() -> None:
    """The paper's rule made this a sideways 0.2 m/s back-off with no forward motion."""
    layer = SafetyLayer()
    scan = door_scan(0.0, 0.1, 1.05)  # the left jamb 0.425 m away: under the emergency range
    assert np.nanmin(scan) < CFG.emergency_range
    v, overrides = layer.avoid([0.6, 0.1, 0.0], scan)  # forward, drifting further left
    assert "emergency" in overrides
    assert v[0] == pytest.approx(0.6)  # the line through the door is kept
    assert v[1] == pytest.approx(-CFG.emergency_speed)  # the closing 0.1 m/s is gone, pushed right
    cmd = layer.apply([0.6, 0.0, 0.0], scan, goal_distance_m=5.0)
    assert cmd.v_forward == pytest.approx(0.6) and cmd.v_left < 0.0


def test_a_wall_is_one_constraint_along_its_normal() -> None:
    scan = door_scan(-0.7, 3.0, 1.05, yaw=0.4)  # facing 23 degrees into a plain wall 0.6 m ahead
    normals, ranges = SafetyLayer().obstacles(scan)
    assert len(ranges) == 1
    assert ranges[0] == pytest.approx(0.6, abs=0.01)
    assert math.degrees(math.atan2(normals[0, 1], normals[0, 0])) == pytest.approx(-math.degrees(0.4), abs=2.5)
    jambs, r = SafetyLayer().obstacles(door_scan(-0.2, 0.0, 1.05))
    # The two sides of a doorway stay separate; the nearest constraint of each is its jamb.
    for side in (1.0, -1.0):
        nearest = np.flatnonzero(np.sign(jambs[:, 1]) == side)[0]
        assert r[nearest] == pytest.approx(math.hypot(0.1, 0.525), abs=0.01)


def test_sliding_along_a_wall_is_not_braked() -> None:
    scan = door_scan(-0.55, 3.0, 1.05, yaw=math.pi / 2)  # the wall 0.55 m to the right, flying along it
    v, overrides = SafetyLayer().avoid([1.0, 0.0, 0.0], scan)
    assert overrides == []
    assert v[0] == pytest.approx(1.0)


def test_brake_caps_closing_speed_toward_a_wall_ahead() -> None:
    layer = SafetyLayer()
    speeds = []
    for r in (CFG.brake_range + 0.1, 1.1, 0.9, 0.7, CFG.stop_range + 0.01):
        scan = np.full(72, 5.0)
        scan[0] = r
        cmd = layer.apply([1.0, 0.0, 0.0], scan, goal_distance_m=5.0)
        speeds.append(cmd.v_forward)
        assert cmd.v_forward <= min(1.0, float(CFG.stopping_speed(r - CFG.stop_range))) + 1e-9
        assert ("brake" in cmd.overrides) == (r < CFG.brake_range)
    assert speeds[0] == pytest.approx(1.0)
    assert all(a > b for a, b in itertools.pairwise(speeds))
    # Moving away from the wall is never braked.
    scan = np.full(72, 5.0)
    scan[0] = 0.7
    back = layer.apply([-0.5, 0.0, 0.0], scan, goal_distance_m=5.0)
    assert back.v_forward == pytest.approx(-0.5)
    assert "brake" not in back.overrides


@given(
    st.lists(st.floats(CFG.emergency_range, 8.0), min_size=72, max_size=72),
    st.floats(-1.0, 1.0),
    st.floats(-1.0, 1.0),
)
def test_brake_never_closes_faster_than_the_cap(ranges: list[float], vx: float, vy: float) -> None:
    layer = SafetyLayer()
    scan = np.array(ranges)
    v, _ = layer.avoid([vx, vy, 0.0], scan)
    normals, r = layer.obstacles(scan)
    caps = CFG.stopping_speed(r - CFG.stop_range)
    assert np.all(normals @ v <= caps + 1e-6)
    assert math.hypot(v[0], v[1]) <= math.hypot(vx, vy) + 1e-9
    # the nearest return of all is always a constraint
    assert r[0] == pytest.approx(scan.min()) if scan.min() < CFG.brake_range else r.size == 0


def test_brake_stops_a_lagged_vehicle_before_the_emergency_range() -> None:
    """Flying at a wall at full speed through a 0.3 s velocity lag stops before the back-off fires."""
    layer = SafetyLayer()
    x, v, dt, tau, wall = 0.0, 0.0, 0.05, 0.3, 4.0
    closest = wall
    for _ in range(400):
        scan = np.full(72, np.inf)
        scan[0] = wall - x
        cmd = layer.apply([1.0, 0.0, 0.0], scan, goal_distance_m=10.0)
        assert "emergency" not in cmd.overrides
        v += (cmd.v_forward - v) * dt / tau
        x += v * dt
        closest = min(closest, wall - x)
    assert CFG.emergency_range < closest < CFG.stop_range + 0.05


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


def _down_frames(boxes: Boxes, position: tuple[float, float, float], roll: float, pitch: float, n: int) -> list:
    """``n`` noisy downward depth frames (the simulator's D455 model) at ``position``."""
    cam = DownwardCamera(DownwardCameraParams())
    rng = np.random.default_rng(7)
    return [cam.render([position], [0.0], boxes, rng, [[roll, pitch]])[0] for _ in range(n)]


NO_BOXES = Boxes(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, dtype=bool))
TILTS = [(0.0, 0.0), (0.0, 0.35), (0.0, -0.35), (0.35, 0.0), (-0.26, 0.17)]
"""(roll, pitch), rad: level, 20 degrees nose up / down, 20 degrees right wing down, a mix."""


@pytest.mark.parametrize("height", [0.6, 1.0, 1.3, 2.0])
@pytest.mark.parametrize(("roll", "pitch"), TILTS)
def test_ledge_rule_lets_a_uav_descend_over_a_flat_floor_with_depth_noise(
    height: float, roll: float, pitch: float
) -> None:
    """Noise, holes, flying pixels and tilt must not read as a ledge; only a frame with no
    valid floor at all (a dropped frame) may hold the UAV's height."""
    layer = SafetyLayer()
    free = 0
    for d in _down_frames(NO_BOXES, (0.0, 0.0, height), roll, pitch, 20):
        fp = floor_footprint(d, attitude=(roll, pitch))
        if layer.descent_blocked(fp):
            assert fp.size == 0, (fp.min(), fp.max())
        else:
            free += 1
            assert fp.size >= 6 and abs(float(np.median(fp)) - height) < 0.05
    assert free >= 17


@pytest.mark.parametrize(("roll", "pitch"), [(0.0, 0.0), (0.0, 0.26)])
def test_ledge_rule_still_holds_a_uav_straddling_a_platform_edge(roll: float, pitch: float) -> None:
    platform = Boxes(np.array([[0.2, -2.0, 0.0]]), np.array([[3.0, 2.0, 0.6]]), np.array([True]))
    layer = SafetyLayer()
    frames = _down_frames(platform, (0.1, 0.0, 1.3), roll, pitch, 10)  # the edge 0.1 m off the nadir
    assert all(layer.descent_blocked(floor_footprint(d, attitude=(roll, pitch))) for d in frames)
    for x in (-1.5, 1.6):  # open floor beside it, the middle of its top
        frames = _down_frames(platform, (x, 0.0, 1.3), roll, pitch, 10)
        assert sum(layer.descent_blocked(floor_footprint(d, attitude=(roll, pitch))) for d in frames) <= 1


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
    """The planar scan is clear; a depth point 0.5 m ahead and 0.3 m below slows the dive into it."""
    box = np.array([[0.5, 0.0, -0.3]])
    cmd = SafetyLayer().apply([1.0, 0.0, 0.0], OPEN, goal_distance_m=5.0, obstacle_points=box)
    r = float(np.linalg.norm(box[0]))
    u = box[0] / r
    assert "brake" in cmd.overrides
    assert cmd.v_forward * u[0] + cmd.v_z * u[2] <= float(CFG.stopping_speed(r - CFG.stop_range)) + 1e-6
    assert cmd.v_z > 0.0 and cmd.v_z <= 0.3 + 1e-12
    assert cmd.v_forward > 0.0
    scan_only = SafetyLayer().apply([1.0, 0.0, 0.0], OPEN, goal_distance_m=5.0)
    assert scan_only.v_forward == pytest.approx(1.0)
    # A wall the scan already sees adds no oblique constraints from the depth image.
    scan = np.full(72, np.inf)
    scan[0] = 0.9
    wall = np.array([[0.9, y, z] for y in (-0.3, -0.15, 0.0, 0.15, 0.3) for z in (-0.15, 0.0, 0.15)])
    normals, _ = SafetyLayer().obstacles(scan, wall)
    assert normals.tolist() == [[1.0, 0.0, 0.0]]


def test_a_control_lag_brakes_earlier_and_zero_restores_the_base_limits() -> None:
    layer = SafetyLayer(SafetyConfig())
    scan = np.full(72, np.inf)
    scan[0] = 1.2  # a wall 1.2 m ahead
    on_time = layer.apply([1.0, 0.0, 0.0], scan, 5.0)
    reach = layer.config.brake_range
    layer.set_lag(0.4)
    late = layer.apply([1.0, 0.0, 0.0], scan, 5.0)
    assert late.v_forward < on_time.v_forward - 0.05 and "brake" in late.overrides
    assert layer.config.response_s == pytest.approx(layer.base_config.response_s + 0.4)
    assert layer.config.brake_range == pytest.approx(reach + 0.4 * layer.config.max_speed)
    # the slower command, flown 0.4 s longer, still stops where the on-time one would
    late_stop = layer.config.braking_distance(late.v_forward)
    assert late_stop <= 1.2 - layer.config.stop_range + 1e-9
    layer.set_lag(0.0)
    assert layer.config is layer.base_config
    assert layer.apply([1.0, 0.0, 0.0], scan, 5.0).v_forward == pytest.approx(on_time.v_forward)
    with pytest.raises(ValueError, match="lag_s"):
        layer.set_lag(-0.1)


def test_a_climb_cap_cuts_the_climb_and_the_brake_keeps_to_it_over_a_low_box() -> None:
    """A ceiling no sensor sees (the loop's edge height) caps the climb: in the open it cuts
    the command, and where the brake lifts the velocity off a low box ahead it slows instead."""
    layer = SafetyLayer()
    v, overrides = layer.avoid([0.5, 0.0, 0.3], OPEN, climb_cap=0.1)
    assert v[2] == pytest.approx(0.1) and overrides == ["edge_climb"]
    box_top = np.array([[0.9, 0.0, -0.45]])  # a depth point ahead, below the nose
    lifted, _ = layer.avoid([1.0, 0.0, 0.0], OPEN, box_top)
    assert lifted[2] > 0.05  # the brake alone climbs over the box
    capped, overrides = layer.avoid([1.0, 0.0, 0.0], OPEN, box_top, climb_cap=0.0)
    assert capped[2] <= 1e-9 and "brake" in overrides
    unit = box_top[0] / np.linalg.norm(box_top[0])
    assert capped[0] < lifted[0]  # slower instead
    assert float(capped @ unit) <= float(layer.config.stopping_speed(np.linalg.norm(box_top) - CFG.stop_range)) + 1e-6
