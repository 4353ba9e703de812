"""The detector on synthetic clouds with known answers (structure + objects, noisy)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from coopsar.depthcloud import depth_points
from coopsar.objects import object_parts
from coopsar.scenario import Clutter, Scenario, Target, parse_scenario
from gcs.mapping.ingest import DepthBuilder
from gcs.search.detect import DetectorConfig, detect, min_area_rectangle, point_margins, robust_bounds
from gcs.search.live import depth_ranges
from gcs.search.structure import residual
from sim.scene import SimScene
from sim.sensors.depth import DepthCamera
from sim.sitl.suite import SuiteParams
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


def _depth_cloud(s: Scenario, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What a UAV's depth stream gives of ``s``: the SITL camera's noisy images (its c z^2 error,
    holes) along a pass towards the hall's middle, through the agent's back-projection into a
    real :class:`DepthBuilder`: voxel centroids, view directions and ranges (world = odometry)."""
    scene = SimScene.from_scenario(s)
    cam = DepthCamera(scene, SuiteParams().depth)
    b = DepthBuilder()
    poses = [(x, y, 0.0) for y in (2.6, 3.0, 3.4) for x in np.arange(0.6, 2.2, 0.15)]
    for k, (x, y, yaw) in enumerate(poses):
        image = cam.render([[x, y, 1.0]], [yaw], np.array([seed + 1], np.uint64), np.array([k + 1], np.uint64))[0]
        b.add_scan("uav1", k, (x, y, 1.0, yaw), depth_points(image))
    return b.cloud_views_ranges("uav1")


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_box_only_depth_points_see_is_found_where_it_is(seed: int) -> None:
    """LiDAR structure only (the box under its blind cone), the box in the depth points: found,
    a box, where it is; the depth noise round it (4.5 cm at 3 m) makes nothing else."""
    t = Target(id="b", kind="box", position=(3.3, 3.0, 0.0))
    data = hall(objects=False)
    data["targets"] = [{"id": "b", "kind": "box", "position": list(t.position)}]
    dp, dv, dr = _depth_cloud(parse_scenario(data), seed)
    lp, lv = structure_cloud(HALL)
    lp = lp + np.random.default_rng(seed).normal(0.0, 0.015, lp.shape)
    assert detect(lp, HALL, lv) == []  # the LiDAR alone: nothing to find
    pts, views = np.concatenate([lp, dp]), np.concatenate([lv, dv])
    ranges = np.concatenate([np.full(len(lp), np.nan), depth_ranges(dr)])
    (d,) = detect(pts, HALL, views, ranges=ranges)
    assert d.kind == "box" and math.dist(d.position, t.position) < 0.08, d


def test_depth_points_of_bare_structure_are_structure_within_their_range_tolerance() -> None:
    """The stereo error grows as c z^2: with the LiDAR's fixed 7 cm many of the floor and wall
    points 2-3 m away are left as 'objects'; the range-grown tolerance keeps them structure."""
    dp, dv, dr = _depth_cloud(HALL, 5)
    ranges = depth_ranges(dr)
    assert np.nanmax(dr) > 2.9  # the stream reaches its 3 m limit (z-depth; range a bit more)
    fixed = residual(dp, HALL, 0.07).sum()
    grown = residual(dp, HALL, point_margins(ranges, len(dp), DetectorConfig())).sum()
    assert fixed > 10 * max(grown, 1) and grown < 0.002 * len(dp), (fixed, grown, len(dp))
    assert detect(dp, HALL, dv, ranges=ranges) == []


def test_point_margins_and_robust_bounds() -> None:
    cfg = DetectorConfig()
    m = point_margins(np.array([np.nan, 1.0, 2.0, 3.0]), 4, cfg)
    assert m[0] == cfg.margin and m[1] == pytest.approx(math.hypot(0.07, 0.015))
    assert m[3] == pytest.approx(math.hypot(0.07, 3 * 0.005 * 9)) and np.all(np.diff(m) > 0)
    assert np.all(point_margins(None, 3, cfg) == cfg.margin)
    with pytest.raises(ValueError, match="ranges"):
        point_margins(np.zeros(2), 3, cfg)
    v = np.concatenate([np.linspace(0.0, 1.0, 101), [5.0, -5.0]])[:, None]  # two far outliers
    depth = np.zeros(len(v), bool)
    lo, hi = robust_bounds(v, None, 0.05)
    assert (lo[0], hi[0]) == (-5.0, 5.0)  # LiDAR: the extremes
    depth[:] = True
    lo, hi = robust_bounds(v, depth, 0.05)
    assert -0.01 < lo[0] < 0.1 and 0.9 < hi[0] < 1.01  # depth: the outliers trimmed
    depth[-1] = False  # one LiDAR point at -5 still counts whole
    lo, hi = robust_bounds(v, depth, 0.05)
    assert lo[0] == -5.0 and hi[0] < 1.01
