"""Free-space consistency (gcs.mapping.freespace) and what it changes in register().

Unit tests on synthetic surfaces with known rays; then simulated flights (VLP-16 scans, SLAM
poses, the clouds' view directions) of generated buildings whose right merge the structure
scores alone refused as ambiguous, and whose 180-degree copy they accepted.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from gcs.mapping.freespace import FreeSpace, crossing_share, free_space, occupied_share, refutes
from gcs.mapping.merge import MergeConfig, register
from gcs.mapping.simulate import SimulatedMap, simulate_map, symmetric_hall
from gcs.mapping.transforms import pose_to_matrix, transform_error
from tests.gcs.mapping.conftest import generated_building


def _plane(axis: int, at: float, step: float = 0.05, span: float = 2.0) -> np.ndarray:
    """Grid points on the plane ``x[axis] == at`` over ``[0, span]`` in the other two axes."""
    u = np.arange(0.0, span + 1e-9, step)
    a, b = np.meshgrid(u, u, indexing="ij")
    cols = [a.ravel(), b.ravel()]
    cols.insert(axis, np.full(a.size, at))
    return np.column_stack(cols)


def _unit(axis: int, sign: float = 1.0, n: int = 1) -> np.ndarray:
    v = np.zeros((n, 3))
    v[:, axis] = sign
    return v


def test_free_samples_lie_along_the_views_and_avoid_the_clouds_own_points() -> None:
    wall = _plane(0, 0.0)
    views = _unit(0, 1.0, len(wall))
    free = free_space(wall, views, cKDTree(wall), clear=0.15, depths=(0.2, 0.35, 0.5))
    assert len(free.samples) == 3 * len(wall)
    assert set(np.round(free.samples[:, 0], 6)) == {0.2, 0.35, 0.5}
    assert np.allclose(free.rays, [1.0, 0.0, 0.0])
    # An object standing 0.35 m in front of the wall, in the same cloud: no free samples near it.
    with_obj = np.vstack([wall, _plane(0, 0.35, span=0.5)])
    views2 = np.vstack([views, _unit(0, 1.0, len(with_obj) - len(wall))])
    free2 = free_space(with_obj, views2, cKDTree(with_obj), clear=0.15, depths=(0.2, 0.35, 0.5))
    near = cKDTree(with_obj[len(wall) :]).query(free2.samples)[0]
    assert near.min() >= 0.15
    # Unknown views (zero, as MapBuilder gives a voxel seen from opposite sides) carve nothing.
    assert len(free_space(wall, np.zeros_like(wall), cKDTree(wall), 0.15).samples) == 0


def test_a_surface_across_the_rays_conflicts_and_one_they_graze_does_not() -> None:
    wall = _plane(0, 0.0)
    free = free_space(wall, _unit(0, 1.0, len(wall)), cKDTree(wall), clear=0.15)
    tree = cKDTree(free.samples)
    across = _plane(0, 0.35)  # another cloud's wall, 35 cm in front: where the rays passed
    assert crossing_share(across, _unit(0, 1.0, len(across)), free, tree, 0.1) > 0.95
    behind = _plane(0, -0.4)  # behind the wall: unseen, so no conflict
    assert crossing_share(behind, _unit(0, 1.0, len(behind)), free, tree, 0.1) == 0.0
    # A floor seen at a grazing angle: its rays run 2 to 5 cm above it for metres. The other
    # cloud's floor there is within reach of those samples but is not contradicted by them.
    floor = _plane(2, 0.0)
    graze = np.tile(np.array([[-0.995, 0.0, 0.0998]]), (len(floor), 1))
    f_free = free_space(floor, graze, cKDTree(floor), clear=0.01)
    other_floor = _plane(2, 0.0) + np.array([0.025, 0.025, 0.0])
    share = crossing_share(other_floor, _unit(2, 1.0, len(other_floor)), f_free, cKDTree(f_free.samples), 0.1)
    assert share == 0.0
    assert occupied_share(f_free, cKDTree(other_floor), _unit(2, 1.0, len(other_floor)), 0.1) == 0.0


@settings(max_examples=25, deadline=None)
@given(
    x=st.floats(-20, 20),
    y=st.floats(-20, 20),
    z=st.floats(-2, 2),
    yaw=st.floats(-math.pi, math.pi),
)
def test_conflict_shares_do_not_depend_on_the_frame(x: float, y: float, z: float, yaw: float) -> None:
    """Moving both clouds and the free space by one rigid motion changes no share."""
    wall = _plane(0, 0.0, step=0.1)
    free = free_space(wall, _unit(0, 1.0, len(wall)), cKDTree(wall), clear=0.15)
    rng = np.random.default_rng(0)
    other = _plane(0, 0.3, step=0.1) + rng.normal(0.0, 0.02, (len(wall), 3))
    normals = _unit(0, 1.0, len(other))
    t = pose_to_matrix((x, y, z, yaw))
    moved, moved_n, moved_free = other @ t[:3, :3].T + t[:3, 3], normals @ t[:3, :3].T, free.moved(t)
    a = crossing_share(other, normals, free, cKDTree(free.samples), 0.1)
    b = crossing_share(moved, moved_n, moved_free, cKDTree(moved_free.samples), 0.1)
    assert a == pytest.approx(b, abs=2.0 / len(other))
    c = occupied_share(free, cKDTree(other), normals, 0.1)
    d = occupied_share(moved_free, cKDTree(moved), moved_n, 0.1)
    assert c == pytest.approx(d, abs=2.0 / len(free.samples))


def test_refutes_needs_both_the_ratio_and_the_margin() -> None:
    assert refutes(0.02, 0.001, 3.0, 0.0015)
    assert not refutes(0.0012, 0.0001, 3.0, 0.0015)  # both nearly clean: noise, not evidence
    assert not refutes(0.02, 0.01, 3.0, 0.0015)  # both conflict alike
    assert not refutes(0.0, 0.0, 3.0, 0.0015)
    empty = FreeSpace(np.zeros((0, 3)), np.zeros((0, 3)))
    assert occupied_share(empty, cKDTree(_plane(0, 0.0)), _unit(0, 1.0, 1681), 0.1) == 0.0


# ---------------------------------------------------------------- on simulated flights
_FLIGHTS: dict[tuple[str, int], SimulatedMap] = {}


def _flight(kind: str, seed: int) -> SimulatedMap:
    if (kind, seed) not in _FLIGHTS:
        _FLIGHTS[(kind, seed)] = simulate_map(generated_building(kind, seed), 0, points_per_uav=30_000)
    return _FLIGHTS[(kind, seed)]


def _turned_copy(sim: SimulatedMap, angle: float) -> np.ndarray:
    """The true relative pose turned about the building's centre: the prior of a self-similar copy."""
    lo, hi = np.asarray(sim.scenario.arena.min, float), np.asarray(sim.scenario.arena.max, float)
    centre = np.array([(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0, 0.0])
    turn = pose_to_matrix((0.0, 0.0, 0.0, angle))
    turn[:3, 3] = centre - turn[:3, :3] @ centre
    home1 = sim.odom_in_world["uav1"]
    return np.linalg.inv(home1) @ turn @ home1 @ sim.true_relative("uav1", "uav2")


def _register(sim: SimulatedMap, prior: np.ndarray, cfg: MergeConfig | None = None):
    return register(sim.clouds["uav2"], sim.clouds["uav1"], prior, cfg, sim.views["uav2"], sim.views["uav1"])


# Development buildings of issue 25 (the held-out ones are never used in tests).
BUILDINGS = [("pillars", 307), ("hall", 523), ("rooms", 211)]


@pytest.mark.parametrize(("kind", "seed"), BUILDINGS)
def test_right_merge_of_a_self_similar_building_is_accepted(kind: str, seed: int) -> None:
    sim = _flight(kind, seed)
    truth = sim.true_relative("uav1", "uav2")
    r = _register(sim, truth)
    rot, trans = transform_error(r.transformation, truth)
    assert r.accepted, r.reason
    assert rot < 0.25 and trans < 0.03
    assert r.free_space_conflict is not None and r.free_space_conflict < 0.002
    # The structure scores alone cannot confirm it: a wrong copy explains as much or more.
    off = _register(sim, truth, MergeConfig(free_space_check=False))
    assert not off.accepted and ("ambiguous" in off.reason or "inconsistent with the prior" in off.reason)


@pytest.mark.parametrize(("kind", "seed"), BUILDINGS)
def test_prior_on_the_turned_copy_is_refused_by_the_free_space(kind: str, seed: int) -> None:
    sim = _flight(kind, seed)
    truth = sim.true_relative("uav1", "uav2")
    r = _register(sim, _turned_copy(sim, math.pi))
    rot, trans = transform_error(r.transformation, truth)
    assert not r.accepted or (rot < 0.5 and trans < 0.05), f"accepted the copy: {rot:.1f} deg, {trans:.2f} m"
    assert "free space" in r.reason
    assert r.free_space_conflict is not None and r.free_space_conflict > 0.005


def test_the_free_space_cannot_break_a_true_symmetry() -> None:
    """The symmetric hall seen from both corners: its quarter-turned copy has no conflict either."""
    sim = simulate_map(symmetric_hall(), 0, points_per_uav=30_000)
    r = _register(sim, sim.true_relative("uav1", "uav2"))
    assert not r.accepted
    assert "ambiguous" in r.reason or "inconsistent" in r.reason
    assert r.free_space_conflict is not None and r.free_space_conflict < 0.002
    turned = [a for a in r.alternatives if "free_space_conflict" in a]
    assert turned and min(a["free_space_conflict"] for a in turned) < 0.002


def test_fleet_merge_registers_both_uavs_of_a_generated_building() -> None:
    from gcs.mapping.posegraph import merge_fleet

    sim = _flight("rooms", 211)
    fleet = merge_fleet(sim.clouds, sim.odom_in_world, "uav1", views=sim.views)
    assert fleet.frames["uav2"].registered, fleet.frames["uav2"].reason
    rot, trans = transform_error(fleet.frames["uav2"].pose, sim.odom_in_world["uav2"])
    assert rot < 0.25 and trans < 0.03
