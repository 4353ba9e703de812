"""The BC teachers: the paper's a* and the proximity blend."""

from __future__ import annotations

import numpy as np
import pytest

from agents.guidance.training.teacher import apf_teacher, blend_teacher
from coopsar.apf import reference_action


def _obs(scan_m: np.ndarray, theta: float = 0.3, rng: float = 5.0, dz: float = 0.2) -> dict:
    state = np.array([[rng / 10.0, np.sin(theta), np.cos(theta), dz / 2.0, 0.33, 0, 0, 0]], np.float32)
    return {
        "depth": np.ones((1, 1, 24, 32), np.float32),
        "scan": (scan_m / 6.0)[None].astype(np.float32),
        "state": state,
    }


def test_apf_teacher_is_the_paper_reference() -> None:
    scan = np.full(72, 3.0)
    scan[5] = 0.8
    a = apf_teacher(_obs(scan))[0]
    assert np.allclose(a, reference_action(0.3, 0.0, 0.2, scan), atol=1e-5)


def test_blend_is_attractive_in_the_open_and_repulsive_when_close() -> None:
    open_scan = np.full(72, 3.0)
    assert np.allclose(blend_teacher(_obs(open_scan))[0], reference_action(0.3, 0.0, 0.2, open_scan), atol=1e-5)
    close = np.full(72, 3.0)
    close[2] = 0.4
    assert np.allclose(blend_teacher(_obs(close))[0], reference_action(0.3, 0.0, 0.2, close), atol=1e-5)


def test_blend_keeps_going_in_a_corridor_where_the_paper_apf_stops() -> None:
    corridor = np.full(72, 5.0)
    corridor[18] = corridor[54] = 0.75  # walls 0.75 m to the left and right
    paper = apf_teacher(_obs(corridor, theta=0.0))[0]
    blend = blend_teacher(_obs(corridor, theta=0.0))[0]
    assert abs(paper[0]) < 1e-6  # the paper's repulsive mode hovers
    assert blend[0] > 0.3


def test_blend_slows_down_near_the_goal() -> None:
    open_scan = np.full(72, 3.0)
    assert blend_teacher(_obs(open_scan, theta=0.0, rng=0.4))[0][0] <= 0.4 + 1e-6


def _strip(half_gap: float) -> np.ndarray:
    """A straight strip: walls ``half_gap`` m to either side, parallel to the heading."""
    from coopsar.guidance_io import sector_bearings

    b = sector_bearings()
    with np.errstate(divide="ignore"):
        side = np.abs(half_gap / np.sin(b))
    return np.minimum(np.where(np.isfinite(side), side, 6.0), 6.0)


def test_swept_path_keeps_returns_ahead_and_within_the_half_width() -> None:
    from agents.guidance.training.teacher import swept_path

    scan = np.full(72, 5.0)
    scan[0] = 2.0  # dead ahead
    scan[17] = 0.6  # 85 deg left, lateral 0.598
    scan[6] = 1.0  # 30 deg left, lateral 0.5
    scan[36] = 0.3  # behind
    inside = swept_path(scan, 0.55)
    assert inside[0] and inside[6] and not inside[17] and not inside[36]
    assert not swept_path(scan, 0.45)[6]


def test_swept_blend_flies_a_164_strip_at_full_speed_where_the_half_plane_blend_creeps() -> None:
    from agents.guidance.training.teacher import SWEPT_HALF_WIDTH

    strip = _strip(0.82)  # the 1.64 m strip of aisles:23
    old = blend_teacher(_obs(strip, theta=0.0))[0]
    new = blend_teacher(_obs(strip, theta=0.0), half_width=SWEPT_HALF_WIDTH)[0]
    assert old[0] < 0.7  # the side walls at +-85 deg count as obstacles ahead
    assert new[0] == pytest.approx(1.0) and abs(new[1]) < 1e-9


def test_swept_blend_passes_a_lined_up_doorway_but_brakes_for_a_jamb_in_its_path() -> None:
    from agents.guidance.training.teacher import SWEPT_HALF_WIDTH

    door = _strip(0.5)  # 1.0 m doorway, centred: the jambs 0.5 m either side
    assert blend_teacher(_obs(door, theta=0.0), half_width=SWEPT_HALF_WIDTH)[0][0] == pytest.approx(1.0)
    # the same jambs are nearer than d_safe - 0.1 on neither side, yet the half-plane blend slows
    assert blend_teacher(_obs(door, theta=0.0))[0][0] < 0.2
    off = door.copy()
    off[3] = 0.6  # a jamb 15 deg left of ahead, lateral 0.16 m: in the path
    swept = blend_teacher(_obs(off, theta=0.0), half_width=SWEPT_HALF_WIDTH)[0]
    assert swept[0] < 0.1 and swept[1] < 0.0  # slows and turns right, away from it


def test_swept_blend_off_is_the_half_plane_blend() -> None:
    scan = _strip(0.7)
    scan[5] = 0.9
    assert np.array_equal(blend_teacher(_obs(scan), half_width=0.0), blend_teacher(_obs(scan)))


def test_swept_blend_backs_off_only_as_far_as_the_path_behind_allows() -> None:
    from agents.guidance.training.teacher import SWEPT_HALF_WIDTH

    ahead = np.full(72, 5.0)
    ahead[0] = 0.5  # a wall dead ahead, inside d_safe: the repulsion backs off
    free = blend_teacher(_obs(ahead, theta=0.0), half_width=SWEPT_HALF_WIDTH)[0]
    assert free[0] == pytest.approx(-0.5)
    boxed = ahead.copy()
    boxed[34] = 0.5  # and one 10 deg off the tail, 0.5 m away: in the strip the back-off flies into
    assert blend_teacher(_obs(boxed, theta=0.0), half_width=SWEPT_HALF_WIDTH)[0][0] == pytest.approx(0.0)
    near = ahead.copy()
    near[36] = 0.775  # half-way between d_safe and the influence range, dead astern
    assert blend_teacher(_obs(near, theta=0.0), half_width=SWEPT_HALF_WIDTH)[0][0] == pytest.approx(-0.5)
    near[36] = 0.6
    assert blend_teacher(_obs(near, theta=0.0), half_width=SWEPT_HALF_WIDTH)[0][0] == pytest.approx(-0.05 / 0.45)


def _teacher_flight(
    name: str,
    top: tuple[float, float, float],
    boxes: list[dict],
    nodes: tuple[tuple[float, float], tuple[float, float]],
    leg: tuple[tuple[float, float, float], tuple[float, float, float]],
    seed: int,
    steps: int,
    **teacher: object,
) -> dict:
    """Fly the swept blend along ``leg`` (start facing east) in a box hall of ``boxes``, with the
    simulator's own sensors and contact; ``nodes``: the scenario's graph edge (a valid one).

    Returns the first observation and whether the goal was reached or a box touched."""
    from agents.guidance.training.teacher import SWEPT_HALF_WIDTH
    from coopsar.scenario import parse_scenario
    from sim.envs import BatchedGuidanceEnv, GoalSequence, GuidanceEnvConfig

    (ax, ay), (bx, by) = nodes
    scenario = parse_scenario(
        {
            "name": name,
            "arena": {"min": [0, 0, 0], "max": list(top), "boxes": boxes},
            "uavs": [{"id": "u1", "home": {"position": [ax, ay, 0.0]}, "radius": 0.4}],
            "graph": {
                "nodes": [
                    {"id": "A", "position": [ax, ay, 1.0], "kind": "home"},
                    {"id": "B", "position": [bx, by, 1.0], "kind": "task"},
                ],
                "edges": [["A", "B"]],
            },
        },
        f"{name} test",
    )
    goals = GoalSequence(start=leg[0], goals=(leg[1],), start_yaw=0.0)
    env = BatchedGuidanceEnv(1, GuidanceEnvConfig(scenario=scenario, goals=goals, horizon=steps))
    obs, _ = env.reset(seed=seed)
    first = obs
    try:
        for _ in range(steps):
            act = blend_teacher(obs, half_width=SWEPT_HALF_WIDTH, **teacher)
            obs, _r, term, trunc, info = env.step(act)
            if term[0] or trunc[0]:
                return {"first": first, "reached": bool(info["reached"][0]), "collided": bool(info["collided"][0])}
    finally:
        env.close()
    raise AssertionError(f"the episode did not end in {steps} steps")


def _crate_flight(depth_band: float) -> dict:
    """8 m along y = 3 m at 1 m past a 0.8 m crate 0.2 m off the line: under the scan plane,
    inside the 0.4 m sphere."""
    crate = {"id": "crate", "min": [4.0, 3.2, 0.0], "max": [4.8, 4.0, 0.8]}
    leg = ((1.0, 3.0, 1.0), (9.0, 3.0, 1.0))
    return _teacher_flight("crate", (12, 6, 3), [crate], ((1, 1), (9, 1)), leg, 1, 300, depth_band=depth_band)


def test_the_depth_band_sees_a_crate_under_the_scan_plane_and_the_teacher_flies_past_it() -> None:
    from agents.guidance.training.teacher import DEPTH_BAND, depth_band_scan

    with_band = _crate_flight(DEPTH_BAND)
    first = with_band["first"]
    assert np.all(first["scan"][0] * 6.0 > 5.0)  # the planar scan sees nothing ahead
    band = depth_band_scan(first["depth"], first["state"], DEPTH_BAND)[0]
    # the crate's near face, 3 m ahead and a little to the left (sectors 1, 2), and nothing else
    assert 2.9 < band[1] < 3.1 and 2.9 < band[2] < 3.1
    assert np.isinf(band[[0, 70, 71]]).all() and np.isinf(band[5:67]).all()
    assert with_band["reached"] and not with_band["collided"]
    without = _crate_flight(0.0)
    assert without["collided"]  # the scan-only teacher flies into it


def _floor_and_wall(height: float, wall: float) -> np.ndarray:
    """Normalised 24 x 32 depth of a level camera ``height`` over a floor, a wall ``wall`` m ahead."""
    h, w = 24, 32
    v = (np.arange(h) + 0.5 - h / 2.0) / ((h / 2.0) / np.tan(np.radians(58.0) / 2.0))
    floor = np.where(v > 0, height / np.maximum(v, 1e-9), np.inf)  # z-depth of the floor
    img = np.minimum(floor, wall)[:, None] * np.ones((1, w))
    return np.clip(img / 6.0, 0.0, 1.0)[None, None].astype(np.float32)


def test_the_depth_band_leaves_the_floor_and_walls_to_the_scan() -> None:
    """No floor point is an obstacle, at 1 m or at 0.3 m; a wall's points are never nearer than the scan."""
    from agents.guidance.training.teacher import DEPTH_BAND, depth_band_scan

    for height in (1.0, 0.3):
        obs = _obs(np.full(72, 3.0))
        obs["depth"] = _floor_and_wall(height, 2.0)
        obs["state"][0, 4] = height / 3.0
        band = depth_band_scan(obs["depth"], obs["state"], DEPTH_BAND)[0]
        assert np.isfinite(band[0]) and band.min() >= 2.0 - 1e-6, height  # the wall, at its planar range
        obs["depth"] = _floor_and_wall(height, 9.0)  # the floor alone
        assert np.isinf(depth_band_scan(obs["depth"], obs["state"], DEPTH_BAND)).all(), height


def _door_flight(**teacher: object) -> dict:
    """From 2 m east of a 1.1 m door, facing away from it, to a goal 4 m west of it."""
    walls = [
        {"id": "s", "min": [4.95, 0.0, 0.0], "max": [5.05, 1.45, 2.4]},
        {"id": "n", "min": [4.95, 2.55, 0.0], "max": [5.05, 4.0, 2.4]},
    ]
    leg = ((7.0, 2.0, 1.0), (1.0, 2.0, 1.0))
    out = _teacher_flight("door", (10, 4, 2.4), walls, ((8, 2), (1, 2)), leg, 3, 400, **teacher)
    return {"reached": out["reached"], "collided": out["collided"]}


def test_turning_first_toward_the_clear_heading_takes_the_door_the_goal_seeking_teacher_misses() -> None:
    """The ``rooms:7`` time-out: facing away from the door, the goal-seeking blend arcs round,
    ends beside the door with a jamb in its path and hovers there for good."""
    assert _door_flight() == {"reached": False, "collided": False}
    assert _door_flight(gap_lookahead=2.0, turn_first=True) == {"reached": True, "collided": False}


def test_gap_heading_keeps_a_clear_goal_heading_and_otherwise_turns_least() -> None:
    from agents.guidance.training.teacher import SWEPT_HALF_WIDTH, gap_heading
    from coopsar.guidance_io import sector_bearings

    b = sector_bearings()
    x, y = 1.0, np.array([-0.05])  # a wall 1 m ahead, square to the heading, with a door at y in [0.3, 1.4]
    with np.errstate(divide="ignore"):
        along = np.where(np.abs(b) < np.pi / 2, x / np.cos(b), np.inf)
    lateral = along * np.sin(b)
    wall = np.where((lateral < 0.3 + y) | (lateral > 1.4), along, 6.0)
    wall = np.where(np.isfinite(wall), np.minimum(wall, 6.0), 6.0)[None]
    clear = gap_heading(np.full((1, 72), 6.0), np.array([0.2]), np.array([4.0]), SWEPT_HALF_WIDTH, 2.0)
    assert clear[0] == pytest.approx(0.2)  # nothing in the way: the goal's heading
    through = gap_heading(wall, np.array([0.0]), np.array([4.0]), SWEPT_HALF_WIDTH, 2.0)[0]
    # the least turn left that fits the door's 1.1 m: its centre line is at 0.85 m
    assert 0.3 < through < 1.0
    assert np.all(np.abs(wall[0] * np.sin(b - through))[(np.abs(b - through) < np.pi / 2) & (wall[0] < 2.0)] >= 0.45)
    blocked = np.full((1, 72), 0.5)  # boxed in: no heading is clear, the goal's is kept
    assert gap_heading(blocked, np.array([0.7]), np.array([4.0]), SWEPT_HALF_WIDTH, 2.0)[0] == pytest.approx(0.7)


def test_turn_first_holds_the_forward_speed_until_the_aim_is_near_the_nose() -> None:
    open_scan = np.full(72, 3.0)
    for deg, most in ((20.0, np.cos(np.radians(20.0))), (45.0, 0.566 * np.cos(np.radians(45.0))), (70.0, 0.0)):
        a = blend_teacher(_obs(open_scan, theta=np.radians(deg)), turn_first=True)[0]
        assert a[0] == pytest.approx(min(most, 1.0), abs=0.03), deg
        assert a[1] > 0.3  # and turns toward it
    paper = blend_teacher(_obs(open_scan, theta=np.radians(70.0)))[0]
    assert paper[0] == pytest.approx(np.cos(np.radians(70.0)), abs=1e-5)  # the paper's: flies on while turning


def test_turn_first_keeps_the_floor_clearance_and_stops_climbing_under_an_overhang() -> None:
    from agents.guidance.training.teacher import FLOOR_CLEARANCE, ceiling_clearance

    open_scan = np.full(72, 6.0)
    low = _obs(open_scan, theta=0.0, dz=-1.0)
    low["state"][0, 4] = FLOOR_CLEARANCE / 3.0  # at the clearance, a goal 1 m lower
    assert blend_teacher(low)[0][2] < -0.9  # the paper's sinks on
    assert blend_teacher(low, turn_first=True)[0][2] > -1e-6
    # an overhang 0.45 m above, 1 m ahead (a slab's underside), and nothing at the UAV's height
    h, w = 24, 32
    v = (np.arange(h) + 0.5 - h / 2.0) / ((h / 2.0) / np.tan(np.radians(29.0)))
    z = np.where(v < 0, 0.45 / np.maximum(-v, 1e-9), np.inf)  # z-depth of a ceiling 0.45 m up
    depth = np.clip(np.minimum(z, 9.0)[:, None] * np.ones((1, w)) / 6.0, 0.0, 1.0)[None, None].astype(np.float32)
    up = _obs(open_scan, theta=0.0, dz=1.0)
    up["depth"] = depth
    assert ceiling_clearance(depth, open_scan[None]) == pytest.approx(0.45, abs=0.05)
    assert blend_teacher(up)[0][2] > 0.9
    assert blend_teacher(up, turn_first=True)[0][2] == 0.0
    # the same points on a wall the scan sees 1 m ahead are no overhang: the climb goes on
    from coopsar.guidance_io import sector_bearings

    b = sector_bearings()
    wall_scan = np.where(np.abs(b) < np.radians(60.0), 1.0 / np.cos(np.clip(b, -1.2, 1.2)), 6.0)
    assert np.isinf(ceiling_clearance(np.minimum(depth, 1.0 / 6.0), wall_scan[None]))


def test_a_narrow_passage_is_taken_slowly_and_open_space_at_full_speed() -> None:
    from agents.guidance.training.teacher import NARROW_SPEED, SWEPT_HALF_WIDTH, narrow_speed

    assert narrow_speed(np.full((1, 72), 6.0), SWEPT_HALF_WIDTH)[0] == pytest.approx(1.0)
    tight = _strip(0.47)[None]  # walls 0.47 m either side: 2 cm outside the swept path
    assert narrow_speed(tight, SWEPT_HALF_WIDTH)[0] == pytest.approx(NARROW_SPEED, abs=0.05)
    roomy = _strip(0.7)[None]
    assert NARROW_SPEED + 0.1 < narrow_speed(roomy, SWEPT_HALF_WIDTH)[0] < 1.0
    a = blend_teacher(_obs(tight[0], theta=0.0), half_width=SWEPT_HALF_WIDTH, turn_first=True)[0]
    assert a[0] == pytest.approx(NARROW_SPEED, abs=0.05)
    assert blend_teacher(_obs(tight[0], theta=0.0), half_width=SWEPT_HALF_WIDTH)[0][0] > 0.9
