"""Geometry primitives against brute-force sampling and analytic cases."""

from __future__ import annotations

import warnings

import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st

from coopsar.geometry import (
    Boxes,
    clearance,
    floor_height,
    point_box_distance,
    points_in_boxes,
    raycast,
    segment_box_distance,
    segment_clear,
)

coord = st.floats(-3.0, 3.0, allow_nan=False)
point = st.tuples(coord, coord, coord)


def one_box(lo=(0.0, 0.0, 0.0), hi=(1.0, 1.0, 1.0), floor=False) -> Boxes:
    return Boxes(np.array([lo], float), np.array([hi], float), np.array([floor]))


@settings(max_examples=150, deadline=None)
@given(point, point)
def test_segment_distance_matches_sampling(a, b) -> None:
    boxes = one_box()
    exact = segment_box_distance(np.array(a), np.array(b), boxes)[0, 0]
    t = np.linspace(0.0, 1.0, 4001)[:, None]
    pts = np.array(a) + t * (np.array(b) - np.array(a))
    sampled = clearance(pts, boxes).min()
    step = np.linalg.norm(np.array(b) - np.array(a)) / 4000
    assert exact <= sampled + 1e-9
    assert exact >= sampled - step - 1e-6


def test_segment_clear_radius() -> None:
    boxes = one_box()
    # A segment 0.5 m above the box top: clear at radius 0.4, blocked at 0.6.
    a, b = np.array([[-1.0, 0.5, 1.5]]), np.array([[2.0, 0.5, 1.5]])
    assert segment_clear(a, b, boxes, 0.4)[0]
    assert not segment_clear(a, b, boxes, 0.6)[0]
    assert not segment_clear([[-1, 0.5, 0.5]], [[2, 0.5, 0.5]], boxes, 0.01)[0]


def test_points_in_boxes_and_clearance() -> None:
    boxes = one_box()
    pts = np.array([[0.5, 0.5, 0.5], [2.0, 0.5, 0.5], [1.3, 0.5, 0.5]])
    assert points_in_boxes(pts, boxes).tolist() == [True, False, False]
    assert points_in_boxes(pts, boxes, margin=0.35).tolist() == [True, False, True]
    assert np.allclose(clearance(pts, boxes), [0.0, 1.0, 0.3])


@settings(max_examples=100, deadline=None)
@given(st.floats(0.5, 5.0), st.floats(-0.4, 0.4), st.floats(-0.4, 0.4))
@example(5.0, 0.4, 0.03125)  # the ray of slope 0.4 over 5 m reaches y = 2.0: it grazed a +-2 m wall's edge
def test_raycast_wall_at_known_distance(dist, dy, dz) -> None:
    wall = one_box((dist, -3.0, -3.0), (dist + 0.1, 3.0, 3.0))  # wider than any ray's reach (5 x 0.4 = 2 m)
    d = np.array([1.0, dy, dz])
    d /= np.linalg.norm(d)
    r = raycast(np.zeros((1, 3)), d[None], wall)[0]
    assert np.isclose(r, dist / d[0])


def test_raycast_miss_inside_and_range() -> None:
    boxes = one_box()
    assert np.isinf(raycast([[-1, 0.5, 0.5]], [[-1, 0, 0]], boxes)[0])
    assert raycast([[0.5, 0.5, 0.5]], [[1, 0, 0]], boxes)[0] == 0.0
    assert np.isinf(raycast([[-5, 0.5, 0.5]], [[1, 0, 0]], boxes, max_range=4.0)[0])
    axis_aligned = raycast([[-1, 0.5, 0.5]], [[1, 0, 0]], boxes)[0]
    assert axis_aligned == 1.0


def test_floor_height_with_platform(sapience) -> None:
    boxes = Boxes.from_scenario(sapience)
    h = floor_height(np.array([[10.5, 3.2], [1.0, 0.0], [6.0, 3.0]]), boxes)
    assert h.tolist() == [1.0, 0.0, 0.0]


def test_raycast_level_ray_on_a_face_hits() -> None:
    # A level ray exactly at the platform-top height touches the platform (same as sim.raycast).
    platform = one_box((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), floor=True)
    assert raycast([[-2.0, 0.5, 1.0]], [[1.0, 0.0, 0.0]], platform)[0] == 2.0
    assert np.isinf(raycast([[-2.0, 0.5, 1.01]], [[1.0, 0.0, 0.0]], platform)[0])


def test_points_absurdly_far_out_are_infinitely_far_without_a_warning() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        d = point_box_distance(np.array([[1e200, 0.5, 0.5], [2.0, 0.5, 0.5]]), one_box())
    assert np.isinf(d[0, 0]) and d[1, 0] == 1.0


slab_z = st.floats(0.3, 3.0, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(point, slab_z, st.floats(0.05, 0.5))
def test_a_platform_is_the_floor_only_for_points_above_it(p, bottom, thickness) -> None:
    """A raised slab (mezzanine) over the point is a ceiling: the floor is the ground under it."""
    slab = one_box((-1.0, -1.0, bottom), (1.0, 1.0, bottom + thickness), floor=True)
    top = bottom + thickness
    over = abs(p[0]) <= 1.0 and abs(p[1]) <= 1.0
    h = float(floor_height(np.array([p]), slab, ground=-5.0)[0])
    expected = top if over and p[2] >= top else -5.0
    assert h == expected
    assert h <= p[2] or h == -5.0  # the floor is never above the point (the ground aside)
    seen_from_above = float(floor_height(np.array([p[:2]]), slab, ground=-5.0)[0])
    assert seen_from_above == (top if over else -5.0)


def test_floor_under_stacked_platforms_is_the_highest_one_below() -> None:
    stage = (np.array([0.0, 0.0, 0.0]), np.array([4.0, 4.0, 0.5]))
    mezzanine = (np.array([0.0, 0.0, 2.0]), np.array([4.0, 4.0, 2.2]))
    boxes = Boxes(np.array([stage[0], mezzanine[0]]), np.array([stage[1], mezzanine[1]]), np.array([True, True]))
    h = floor_height(np.array([[2.0, 2.0, 1.5], [2.0, 2.0, 3.0], [2.0, 2.0, 0.5], [5.0, 2.0, 3.0]]), boxes)
    assert h.tolist() == [0.5, 2.2, 0.5, 0.0]
