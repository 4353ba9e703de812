"""MapBuilder: voxel accumulation in the odometry frame, duplicates, bounds, bad input."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.mapping.ingest import IngestConfig, MapBuilder, body_to_odom, pack_keys, unpack_keys


def _wall_scan(n: int = 500, x: float = 3.0, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack([np.full(n, x), rng.uniform(-1, 1, n), rng.uniform(-0.5, 0.5, n)]).astype(np.float32)


def test_points_land_in_the_odometry_frame() -> None:
    b = MapBuilder(voxel_size=0.05)
    pts = np.array([[2.0, 0.0, 0.0]], np.float32)
    assert b.add_scan("uav1", 0, (1.0, 2.0, 1.5, math.pi / 2), pts)
    cloud = b.cloud("uav1")
    # Body +x rotated by +90 deg yaw points along odometry +y.
    np.testing.assert_allclose(cloud[0], [1.0, 4.0, 1.5], atol=1e-9)
    assert b.point_count("uav1") == 1


def test_duplicate_seq_applied_once() -> None:
    b = MapBuilder(voxel_size=0.1)
    scan = _wall_scan()
    assert b.add_scan("uav1", 7, (0, 0, 1, 0), scan)
    before = b.cloud("uav1").copy()
    w_before = b.weights("uav1").sum()
    assert not b.add_scan("uav1", 7, (0, 0, 1, 0), scan)
    np.testing.assert_array_equal(b.cloud("uav1"), before)
    assert b.weights("uav1").sum() == w_before
    assert b.stats("uav1").duplicates == 1
    # The same seq from another UAV is a different scan.
    assert b.add_scan("uav2", 7, (0, 0, 1, 0), scan)


def test_out_of_order_seq_accepted_and_stale_refused() -> None:
    b = MapBuilder(config=IngestConfig(seq_window=10))
    s = _wall_scan(10)
    assert b.add_scan("u", 5, (0, 0, 0, 0), s)
    assert b.add_scan("u", 3, (0, 0, 0, 0), s)  # late but inside the window
    assert b.add_scan("u", 100, (0, 0, 0, 0), s)
    assert not b.add_scan("u", 4, (0, 0, 0, 0), s)  # older than the window
    assert b.stats("u").stale == 1


def test_repeated_scans_do_not_grow_the_map() -> None:
    b = MapBuilder(config=IngestConfig(voxel_size=0.05, flush_points=2000))
    for seq in range(200):
        b.add_scan("u", seq, (0, 0, 1, 0), _wall_scan(800, seed=seq))
    n = b.point_count("u")
    # A 2 m x 1 m wall at 5 cm is 40 x 20 voxels (plus the edge row), whatever the flight length.
    assert n <= 41 * 21 * 2
    assert b.weights("u").sum() == 200 * 800


def test_seq_memory_is_bounded() -> None:
    b = MapBuilder(config=IngestConfig(seq_window=50))
    s = _wall_scan(5)
    for seq in range(2000):
        b.add_scan("u", seq, (0, 0, 0, 0), s)
    assert len(b._grids["u"].seqs) <= 100


def test_voxel_cap_coarsens_the_grid() -> None:
    b = MapBuilder(config=IngestConfig(voxel_size=0.01, max_voxels=1000, flush_points=100))
    rng = np.random.default_rng(1)
    pts = rng.uniform(-3, 3, (5000, 3)).astype(np.float32)
    pts = pts[np.linalg.norm(pts, axis=1) > 0.5]
    b.add_scan("u", 0, (0, 0, 0, 0), pts)
    st_ = b.stats("u")
    assert st_.voxels <= 1000
    assert st_.coarsened >= 1 and st_.voxel_size > 0.01
    # Coarsening keeps all the evidence and keeps centroids inside the data's extent.
    assert b.weights("u").sum() == pts.shape[0]
    assert np.all(np.abs(b.cloud("u")) <= 3.0 + 1e-9)


def test_range_filter_and_non_finite_points() -> None:
    b = MapBuilder(config=IngestConfig(min_range=0.5, max_range=10.0))
    pts = np.array([[0.1, 0, 0], [np.nan, 0, 0], [20.0, 0, 0], [3.0, 0, 0]], np.float32)
    b.add_scan("u", 0, (0, 0, 0, 0), pts)
    np.testing.assert_allclose(b.cloud("u"), [[3.0, 0, 0]], atol=1e-6)


@pytest.mark.parametrize(
    ("args", "word"),
    [
        (("", 0, (0, 0, 0, 0), np.zeros((1, 3), np.float32)), "uav_id"),
        (("u", -1, (0, 0, 0, 0), np.zeros((1, 3), np.float32)), "seq"),
        (("u", 0, (0, 0, 0), np.zeros((1, 3), np.float32)), "pose"),
        (("u", 0, (0, 0, float("nan"), 0), np.zeros((1, 3), np.float32)), "pose"),
        (("u", 0, (0, 0, 0, 0), np.zeros((4, 2), np.float32)), "shape"),
        (("u", 0, (0, 0, 0, 0), np.zeros((4, 3), np.int32)), "floating"),
    ],
)
def test_bad_input_names_the_problem(args: tuple, word: str) -> None:
    with pytest.raises(ValueError, match=word):
        MapBuilder().add_scan(*args)


def test_bad_config_refused() -> None:
    with pytest.raises(ValueError, match="voxel_size"):
        MapBuilder(voxel_size=0.0)


def test_unknown_uav_is_empty() -> None:
    b = MapBuilder()
    assert b.point_count("nobody") == 0
    assert b.cloud("nobody").shape == (0, 3)


def test_concurrent_writers_and_reader() -> None:
    b = MapBuilder(config=IngestConfig(voxel_size=0.05, flush_points=1000))

    def writer(uid: str) -> None:
        for seq in range(100):
            b.add_scan(uid, seq, (0, 0, 1, 0), _wall_scan(300, seed=seq))
            b.add_scan(uid, seq, (0, 0, 1, 0), _wall_scan(300, seed=seq))

    threads = [threading.Thread(target=writer, args=(u,)) for u in ("a", "b")]
    for t in threads:
        t.start()
    for _ in range(20):
        b.cloud("a")
    for t in threads:
        t.join()
    for u in ("a", "b"):
        assert b.stats(u).scans == 100 and b.stats(u).duplicates == 100
        assert b.weights(u).sum() == 100 * 300


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(*[st.integers(-(2**20), 2**20 - 1)] * 3), min_size=1, max_size=50))
def test_key_packing_round_trips(ijk: list[tuple[int, int, int]]) -> None:
    a = np.array(ijk, np.int64)
    np.testing.assert_array_equal(unpack_keys(pack_keys(a)), a)


@settings(max_examples=60, deadline=None)
@given(
    st.floats(-50, 50),
    st.floats(-50, 50),
    st.floats(-5, 5),
    st.floats(-math.pi, math.pi),
)
def test_body_to_odom_is_rigid(x: float, y: float, z: float, yaw: float) -> None:
    rng = np.random.default_rng(0)
    p = rng.normal(size=(20, 3))
    q = body_to_odom((x, y, z, yaw), p)
    d_p = np.linalg.norm(p[:, None] - p[None], axis=-1)
    d_q = np.linalg.norm(q[:, None] - q[None], axis=-1)
    np.testing.assert_allclose(d_p, d_q, atol=1e-9)
    np.testing.assert_allclose(q[:, 2] - p[:, 2], z, atol=1e-9)


def test_views_point_back_to_the_vehicle() -> None:
    b = MapBuilder(voxel_size=0.05)
    pose = (1.0, 2.0, 1.5, 0.7)
    pts = _wall_scan(300)
    b.add_scan("u", 0, pose, pts)
    cloud, views = b.cloud_and_views("u")
    assert views.shape == cloud.shape
    np.testing.assert_allclose(np.linalg.norm(views, axis=1), 1.0, atol=1e-9)
    to_vehicle = np.array(pose[:3]) - cloud
    to_vehicle /= np.linalg.norm(to_vehicle, axis=1, keepdims=True)
    # Each view is the mean of its points' directions, within a voxel of the centroid's.
    assert np.einsum("ij,ij->i", views, to_vehicle).min() > 0.99
    np.testing.assert_array_equal(b.views("u"), views)


def test_views_of_a_surface_seen_from_both_sides_cancel() -> None:
    b = MapBuilder(voxel_size=0.5)
    wall = np.array([[1.0, 0.0, 0.0]], np.float32)
    b.add_scan("u", 0, (0.0, 0.0, 0.0, 0.0), wall)  # from -x: the point is at x=1
    b.add_scan("u", 1, (2.0, 0.0, 0.0, math.pi), wall)  # from +x, facing -x: the same point
    cloud, views = b.cloud_and_views("u")
    np.testing.assert_allclose(cloud, [[1.0, 0.0, 0.0]], atol=1e-9)
    np.testing.assert_allclose(views, 0.0)


def test_views_survive_coarsening() -> None:
    b = MapBuilder(config=IngestConfig(voxel_size=0.01, max_voxels=1000, flush_points=100))
    pts = _wall_scan(5000, x=2.0, seed=3)
    b.add_scan("u", 0, (0, 0, 0, 0), pts)
    assert b.stats("u").coarsened >= 1
    cloud, views = b.cloud_and_views("u")
    assert views.shape == cloud.shape
    # The wall at x = 2 was seen from the origin: every view points towards -x.
    assert views[:, 0].max() < -0.8


def test_check_seq_off_applies_every_scan() -> None:
    """The server de-duplicates durably before the builder, so with check_seq=False nothing is refused."""
    b = MapBuilder(config=IngestConfig(seq_window=2))
    pts = np.array([[2.0, 0.0, 0.0]], np.float32)
    assert b.add_scan("uav1", 100, (0.0, 0.0, 1.0, 0.0), pts)
    assert not b.add_scan("uav1", 1, (0.0, 0.0, 1.0, 0.0), pts)  # stale for the window
    assert b.add_scan("uav1", 1, (0.0, 0.0, 1.0, 0.0), pts, check_seq=False)
    assert b.add_scan("uav1", 1, (0.0, 0.0, 1.0, 0.0), pts, check_seq=False)
    assert b.stats("uav1").scans == 3
