"""The numba ray caster agrees with coopsar.geometry.raycast and hits the ground plane."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from coopsar.geometry import Boxes, raycast
from coopsar.scenario import Scenario
from sim.raycast import cast_body_rays, cast_rays, parallel_enabled, set_parallel

coord = st.floats(-3.0, 3.0, allow_nan=False).map(lambda x: round(x, 9))


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    fa, fb = np.isfinite(a), np.isfinite(b)
    return bool(np.array_equal(fa, fb) and np.allclose(a[fa], b[fb], atol=1e-9))


@settings(max_examples=60, deadline=None)
@given(
    o=st.lists(st.tuples(coord, coord, coord), min_size=1, max_size=20),
    d=st.lists(st.tuples(coord, coord, coord), min_size=1, max_size=20),
    box=st.tuples(coord, coord, coord, st.floats(0.1, 2.0), st.floats(0.1, 2.0), st.floats(0.1, 2.0)),
)
def test_cast_rays_matches_geometry(o: list, d: list, box: tuple) -> None:
    n = min(len(o), len(d))
    origins = np.array(o[:n])
    dirs = np.array(d[:n])
    norms = np.linalg.norm(dirs, axis=1)
    dirs = np.where(norms[:, None] > 1e-6, dirs / np.maximum(norms, 1e-12)[:, None], [1.0, 0.0, 0.0])
    lo = np.array([box[:3]])
    hi = lo + np.array([box[3:]])
    boxes = Boxes(lo, hi, np.zeros(1, bool))
    assert _same(cast_rays(origins, dirs, lo, hi), raycast(origins, dirs, boxes))
    # the pattern kernel (used by every sensor) must agree too, ray by ray from each origin
    for i in range(n):
        got = cast_body_rays(origins[i : i + 1], [0.0], dirs, lo, hi)[0]
        assert _same(got, raycast(np.repeat(origins[i : i + 1], n, 0), dirs, boxes))


def test_axis_aligned_and_zero_components(sapience: Scenario) -> None:
    b = Boxes.from_scenario(sapience)
    rng = np.random.default_rng(1)
    o = rng.uniform([-1, -1.5, 0.1], [11.5, 5.5, 2.8], (3000, 3))
    axes = np.eye(3)[rng.integers(0, 3, 3000)] * rng.choice([-1.0, 1.0], (3000, 1))
    assert _same(cast_rays(o, axes, b.lo, b.hi), raycast(o, axes, b))
    d = rng.normal(size=(3000, 3))
    d[:1000, 2] = 0.0
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    assert _same(cast_rays(o, d, b.lo, b.hi), raycast(o, d, b))
    yaw = rng.uniform(-np.pi, np.pi, 50)
    body = d[:200]
    got = cast_body_rays(o[:50], yaw, body, b.lo, b.hi)
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    world = np.stack(
        [c * body[:, 0] - s * body[:, 1], s * body[:, 0] + c * body[:, 1], np.broadcast_to(body[:, 2], (50, 200))], -1
    )
    want = raycast(np.repeat(o[:50, None, :], 200, 1), world, b)
    assert _same(got, want)


def test_ground_plane_and_max_range() -> None:
    lo, hi = np.zeros((0, 3)), np.zeros((0, 3))
    d = np.array([[0.0, 0.0, -1.0], [np.sqrt(0.5), 0.0, -np.sqrt(0.5)], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    o = np.array([[0.0, 0.0, 2.0]] * 4)
    r = cast_rays(o, d, lo, hi, ground_z=0.0)
    np.testing.assert_allclose(r[:2], [2.0, 2.0 * np.sqrt(2.0)])
    assert np.isinf(r[2:]).all()
    assert np.isinf(cast_rays(o[:1], d[:1], lo, hi, max_range=1.5, ground_z=0.0)).all()
    r_body = cast_body_rays(o[:1], [0.7], d, lo, hi, ground_z=0.0)[0]
    np.testing.assert_allclose(r_body[:2], r[:2])


def test_inside_box_is_zero() -> None:
    lo, hi = np.array([[0.0, 0.0, 0.0]]), np.array([[1.0, 1.0, 1.0]])
    assert cast_rays([[0.5, 0.5, 0.5]], [[1.0, 0.0, 0.0]], lo, hi)[0] == 0.0
    assert cast_body_rays([[0.5, 0.5, 0.5]], [0.0], [[0.0, 1.0, 0.0]], lo, hi)[0, 0] == 0.0


def test_parallel_kernel_agrees(sapience: Scenario) -> None:
    b = Boxes.from_scenario(sapience)
    rng = np.random.default_rng(2)
    pos = rng.uniform([0, -1, 0.5], [11, 5, 2], (16, 3))
    yaw = rng.uniform(-np.pi, np.pi, 16)
    d = rng.normal(size=(300, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    seq = cast_body_rays(pos, yaw, d, b.lo, b.hi, ground_z=0.0)
    was = parallel_enabled()
    try:
        set_parallel(True)
        par = cast_body_rays(pos, yaw, d, b.lo, b.hi, ground_z=0.0)
    finally:
        set_parallel(was)
    assert _same(seq, par)


def test_culling_is_exact_for_sensor_patterns(sapience: Scenario) -> None:
    from sim.raycast import bounding_planes
    from sim.sensors.depth import DepthCameraParams
    from sim.sensors.scan import PlanarScanParams

    b = Boxes.from_scenario(sapience)
    rng = np.random.default_rng(3)
    pos = rng.uniform([-1, -1.5, 0.3], [11.5, 5.5, 2.8], (40, 3))
    yaw = rng.uniform(-np.pi, np.pi, 40)
    cam_dirs, _ = DepthCameraParams(width=40, height=30).ray_directions()
    planes = bounding_planes(cam_dirs)
    assert len(planes) == 5
    full = cast_body_rays(pos, yaw, cam_dirs, b.lo, b.hi, ground_z=0.0)
    culled = cast_body_rays(pos, yaw, cam_dirs, b.lo, b.hi, ground_z=0.0, planes=planes)
    assert _same(full, culled)
    # range culling: every hit within the cull range is kept, the rest are beyond it anyway
    far = cast_body_rays(pos, yaw, cam_dirs, b.lo, b.hi, ground_z=0.0, planes=planes, cull_range=4.0)
    near = full <= 4.0
    np.testing.assert_array_equal(far[near], full[near])
    assert np.all((far[~near] > 4.0) | np.isinf(far[~near]))
    bearings = PlanarScanParams().bearings()
    scan_dirs = np.stack([np.cos(bearings), np.sin(bearings), np.zeros_like(bearings)], -1)
    sp = bounding_planes(scan_dirs)
    assert len(sp) == 2
    assert _same(
        cast_body_rays(pos, yaw, scan_dirs, b.lo, b.hi, planes=sp), cast_body_rays(pos, yaw, scan_dirs, b.lo, b.hi)
    )


def test_single_precision_kernel_close_to_double(sapience: Scenario) -> None:
    from sim.raycast import bounding_planes
    from sim.sensors.depth import DepthCameraParams

    b = Boxes.from_scenario(sapience)
    rng = np.random.default_rng(5)
    pos = rng.uniform([-1, -1.5, 0.3], [11.5, 5.5, 2.8], (40, 3))
    yaw = rng.uniform(-np.pi, np.pi, 40)
    d, _ = DepthCameraParams(width=48, height=36).ray_directions()
    pl = bounding_planes(d)
    f64 = cast_body_rays(pos, yaw, d, b.lo, b.hi, ground_z=0.0, planes=pl)
    f32 = cast_body_rays(pos, yaw, d, b.lo, b.hi, ground_z=0.0, planes=pl, single=True)
    both = np.isfinite(f64) & np.isfinite(f32)
    assert np.mean(np.isfinite(f64) == np.isfinite(f32)) > 0.999
    np.testing.assert_allclose(f32[both], f64[both], atol=1e-5)
