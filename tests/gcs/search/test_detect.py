"""The detector on synthetic clouds with known answers (structure + objects, noisy)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from coopsar.objects import object_parts
from coopsar.scenario import Clutter, Target, parse_scenario
from gcs.search.detect import detect, min_area_rectangle
from gcs.search.structure import residual
from tests.gcs.search.synthetic import box_surface, scene_cloud, structure_cloud
from tests.sim.sensors.test_targets import hall

HALL = parse_scenario(hall(objects=False))
QUARTER = st.integers(0, 3).map(lambda k: k * math.pi / 2)


def test_structure_alone_leaves_nothing() -> None:
    pts, views = structure_cloud(HALL)
    noisy = pts + np.random.default_rng(0).normal(0, 0.015, pts.shape)
    assert residual(noisy, HALL, 0.07).sum() < 10  # a 4.7-sigma tail: a handful of points of 79 000
    assert detect(noisy, HALL, views) == []


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    kind=st.sampled_from(["box", "lying", "standing"]),
    x=st.floats(2.5, 5.5),
    y=st.floats(2.3, 3.7),
    yaw=QUARTER,
    noise=st.floats(0.0, 0.015),
    seed=st.integers(0, 2**16),
)
def test_one_target_is_found_where_it_is(kind: str, x: float, y: float, yaw: float, noise: float, seed: int) -> None:
    pose = None if kind == "box" else kind
    t = Target(id="t", kind="box" if kind == "box" else "mannequin", pose=pose, position=(x, y, 0.0), yaw=yaw)
    pts, views = scene_cloud(HALL, [t], noise, seed)
    found = detect(pts, HALL, views)
    assert len(found) == 1, found
    d = found[0]
    assert (d.kind, d.pose) == (t.kind, pose)
    assert math.dist(d.position, t.position) < 0.06
    assert 0.0 < d.confidence < 1.0


@pytest.mark.parametrize("kind", ["debris", "table", "chair", "cabinet"])
def test_clutter_is_not_a_target(kind: str) -> None:
    c = Clutter(id="c", kind=kind, position=(4.0, 3.0, 0.0))
    pts, views = scene_cloud(HALL, [c], 0.01, 1)
    assert detect(pts, HALL, views) == []


@pytest.mark.parametrize("noise", [0.0, 0.008])
def test_a_lying_persons_head_seen_alone_is_not_called_a_box(noise: float) -> None:
    """Only the head of a lying person was seen (rooms 613 of issue 25): 0.25 x 0.2 m and 0.21 m tall.

    A box's top is always seen, so a box reads 0.27-0.37 m tall; the head is too low for one,
    and too short for a person: nothing is reported rather than a wrong box. The margin is
    thin: the tallest point of a cluster rises with the noise (the real head read 0.22 m;
    with this test's per-point 1.5 cm noise, no voxel averaging, it reads 0.25 m and would
    pass for a box), so the noise here is kept to what the voxel map's points carry.
    """
    t = Target(id="m", kind="mannequin", pose="lying", position=(4.0, 3.0, 0.0), yaw=math.pi / 2)
    lo, hi = object_parts(t)
    head, head_views = box_surface(lo[2], hi[2], 0.04)
    floor, floor_views = structure_cloud(HALL)
    pts = np.concatenate([floor, head])
    pts = pts + np.random.default_rng(3).normal(0.0, noise, pts.shape)
    assert detect(pts, HALL, np.concatenate([floor_views, head_views])) == []


def test_half_seen_targets_are_completed_from_the_view_side() -> None:
    """Only the faces towards -x and the top were seen: the centre is put behind the near face."""
    t = Target(id="m", kind="mannequin", position=(4.0, 3.0, 0.0), yaw=math.pi / 2)  # width along x
    b = Target(id="b", kind="box", position=(2.5, 2.0, 0.0))
    pts, views = scene_cloud(HALL, [t, b], 0.0, 0, faces=[(0, -1), (2, 1)])
    found = sorted(detect(pts, HALL, views), key=lambda d: d.position[0])
    assert [d.kind for d in found] == ["box", "mannequin"]
    assert math.dist(found[0].position, b.position) < 0.05
    assert math.dist(found[1].position, t.position) < 0.05


def test_a_target_on_a_platform_rests_on_its_top() -> None:
    data = hall(objects=False)
    data["arena"]["boxes"].append({"id": "deck", "kind": "platform", "min": [4.5, 2.0, 0.0], "max": [6.5, 4.0, 1.0]})
    s = parse_scenario(data)
    t = Target(id="m", kind="mannequin", pose="standing", position=(5.5, 3.0, 1.0))
    pts, views = scene_cloud(s, [t], 0.01, 2)
    (d,) = detect(pts, s, views)
    assert d.pose == "standing" and d.position[2] == pytest.approx(1.0)


def test_min_area_rectangle_finds_a_turned_rectangle() -> None:
    g = np.stack(np.meshgrid(np.linspace(-0.8, 0.8, 30), np.linspace(-0.2, 0.2, 10)), -1).reshape(-1, 2)
    a = math.radians(30.0)
    turned = g @ np.array([[math.cos(a), math.sin(a)], [-math.sin(a), math.cos(a)]])
    yaw, lo, hi = min_area_rectangle(turned)
    assert math.degrees(yaw) == pytest.approx(30.0, abs=3.0)
    assert sorted(hi - lo) == pytest.approx([0.4, 1.6], abs=0.05)


def test_bad_shapes_are_refused() -> None:
    with pytest.raises(ValueError, match=r"points must be \(N, 3\)"):
        detect(np.zeros((4, 2)), HALL)
    with pytest.raises(ValueError, match="views must match"):
        detect(np.zeros((4, 3)), HALL, np.zeros((3, 3)))
