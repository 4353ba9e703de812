"""The depth stream's back-projection and thinning against the simulator's own depth camera.

A noise-free image rendered by :class:`sim.sensors.depth.DepthCamera` of a box in the
LiDAR's blind cone must come back, through :func:`coopsar.depthcloud.depth_points`, as
points on the box's surfaces (and on the floor and walls elsewhere), in the body frame.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coopsar.depthcloud import DepthPointsConfig, block_size, depth_points
from coopsar.scenario import parse_scenario
from sim.scene import SimScene
from sim.sensors.depth import DepthCamera, DepthCameraParams
from sim.sensors.lidar3d import Lidar3D
from tests.sim.sensors.test_targets import hall

POS = np.array([[1.0, 3.0, 1.0]])  # 1 m up, looking +x along the hall's middle


def _scene(box_x: float) -> tuple[SimScene, np.ndarray, np.ndarray]:
    """The 8 x 6 m hall with one 0.4 x 0.3 x 0.3 m box on the floor, ``box_x`` m ahead."""
    data = hall(objects=False)
    data["targets"] = [{"id": "b", "kind": "box", "position": [1.0 + box_x, 3.0, 0.0]}]
    scene = SimScene.from_scenario(parse_scenario(data))
    lo, hi = scene.lo[scene.n_structure], scene.hi[scene.n_structure]
    return scene, lo, hi


def _to_world(body: np.ndarray, yaw: float = 0.0) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return body @ np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]]) + POS[0]


def _box_distance(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Distance of each point from the box's surface (0 on it; inside counts as its depth)."""
    out = np.linalg.norm(np.maximum(np.maximum(lo - p, 0.0), p - hi), axis=1)
    inside = np.all((p > lo) & (p < hi), axis=1)
    depth = np.minimum(p - lo, hi - p).min(axis=1)
    return np.where(inside, depth, out)


@pytest.mark.parametrize("shape", [(48, 64), (120, 212)])
def test_a_box_in_the_lidars_blind_cone_comes_back_where_it_is(shape: tuple[int, int]) -> None:
    """1.8 m ahead, the box top (0.7 m below the sensors) is under the VLP-16's lowest beam:
    the LiDAR puts no return on it, the depth camera's back-projected points lie on it."""
    scene, lo, hi = _scene(1.8)
    vlp = Lidar3D(scene)
    lidar = vlp.point_cloud(POS[0], 0.0) + np.array([0.0, 0.0, vlp.params.up_offset])
    assert len(lidar) > 1000
    assert not (_box_distance(_to_world(lidar), lo, hi) < 0.05).any()  # blind cone: nothing
    cam = DepthCameraParams(height=shape[0], width=shape[1])
    image = DepthCamera(scene, cam).render(POS, np.array([0.0]))[0]
    cfg = DepthPointsConfig(hfov_deg=cam.hfov_deg, vfov_deg=cam.vfov_deg)
    world = _to_world(depth_points(image, cfg).astype(np.float64))
    b = block_size(shape, cfg.max_grid)
    assert len(world) <= (shape[0] // b) * (shape[1] // b) <= 48 * 64
    on_box = _box_distance(world, lo, hi) < 1e-3
    assert on_box.sum() >= 20
    seen = world[on_box]
    # the near face and the top, to the float32 precision of the image
    assert seen[:, 0].min() == pytest.approx(lo[0], abs=1e-3)
    assert seen[:, 2].max() == pytest.approx(hi[2], abs=1e-3)
    assert lo[1] - 1e-3 <= seen[:, 1].min() and seen[:, 1].max() <= hi[1] + 1e-3
    # every other point is on the floor (nothing else is within 3 m down there)
    assert np.all(np.abs(world[~on_box, 2] - scene.ground_z) < 1e-3)
    # and nothing beyond the 3 m range was sent
    assert world[:, 0].max() - POS[0, 0] <= cfg.max_depth + 1e-4


@settings(max_examples=20, deadline=None)
@given(yaw=st.floats(-0.3, 0.3), x=st.floats(1.4, 2.0), side=st.floats(-0.5, 0.5))
def test_points_are_in_the_body_frame_at_any_heading(yaw: float, x: float, side: float) -> None:
    """Turned by ``yaw``, the camera's points placed by the body pose lie on the box, the floor
    or a wall (the box ``x`` m along the heading and ``side`` m to its left, clear of the
    hall's flight edges): a mirrored or mis-scaled ray would miss the box."""
    data = hall(objects=False)
    bx = POS[0, 0] + x * math.cos(yaw) - side * math.sin(yaw)
    by = POS[0, 1] + x * math.sin(yaw) + side * math.cos(yaw)
    data["targets"] = [{"id": "b", "kind": "box", "position": [bx, by, 0.0]}]
    scene = SimScene.from_scenario(parse_scenario(data))
    lo, hi = scene.lo[scene.n_structure], scene.hi[scene.n_structure]
    image = DepthCamera(scene, DepthCameraParams(width=64, height=48)).render(POS, np.array([yaw]))[0]
    world = _to_world(depth_points(image).astype(np.float64), yaw)
    d = np.minimum(_box_distance(world, lo, hi), np.abs(world[:, 2] - scene.ground_z))
    walls = np.min([_box_distance(world, scene.lo[i], scene.hi[i]) for i in range(scene.n_structure)], axis=0)
    assert np.all(np.minimum(d, walls) < 1e-3)
    assert (_box_distance(world, lo, hi) < 1e-3).sum() >= 10


def test_thinning_keeps_the_median_pixel_of_each_block() -> None:
    """A 4 x 4 block keeps one real pixel (its median depth, on that pixel's own ray): never a
    blend of the two sides of an edge; an all-invalid block keeps nothing."""
    img = np.full((8, 8), np.nan)
    img[:4, :4] = 1.0  # one surface
    img[:4, 4:] = np.array([1.0, 1.0, 2.0, 2.0] * 4).reshape(4, 4)  # an edge: half near, half far
    img[4:, :4] = np.arange(16, dtype=float).reshape(4, 4) * 0.1 + 0.5  # a slope, median ~1.25-1.3
    cfg = DepthPointsConfig(max_grid=(2, 2))
    pts = depth_points(img, cfg)
    assert len(pts) == 3  # the bottom-right block is all holes
    real = img[np.isfinite(img)].astype(np.float32)
    assert all(np.any(real == z) for z in pts[:, 0])  # only real depths, exactly
    assert pts[1, 0] in (1.0, 2.0)  # the edge block: one side's depth, not 1.5
    assert pts[2, 0] == pytest.approx(1.2) or pts[2, 0] == pytest.approx(1.3)


def test_range_limit_and_bad_input() -> None:
    img = np.array([[0.5, 2.9, 3.1, np.inf], [np.nan, 1.0, 6.0, 0.0]])
    pts = depth_points(img, DepthPointsConfig(max_depth=3.0))
    assert sorted(np.round(pts[:, 0], 3)) == [0.5, 1.0, 2.9]
    with pytest.raises(ValueError, match="image"):
        depth_points(np.zeros(5))
    with pytest.raises(ValueError, match="max_depth"):
        DepthPointsConfig(max_depth=0.0)
