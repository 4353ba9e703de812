"""The gravity-aligned 4-DOF point-to-plane solver."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.mapping.icp4 import icp_4dof, tukey_weights
from gcs.mapping.transforms import apply, matrix_to_pose, pose_to_matrix, transform_error


def _corner(n: int = 3000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A floor and two walls meeting at the origin, plus a pillar: every DOF is observable."""
    rng = np.random.default_rng(seed)
    u = rng.uniform(0, 4, (n, 2))
    floor = np.column_stack([u[:, 0], u[:, 1], np.zeros(n)])
    wall_x = np.column_stack([np.zeros(n), u[:, 0], u[:, 1] * 0.6])
    wall_y = np.column_stack([u[:, 0], np.zeros(n), u[:, 1] * 0.6])
    pillar = np.column_stack([np.full(n // 4, 2.0), rng.uniform(2, 2.3, n // 4), rng.uniform(0, 2, n // 4)])
    pts = np.concatenate([floor, wall_x, wall_y, pillar])
    nrm = np.concatenate(
        [np.tile([0, 0, 1.0], (n, 1)), np.tile([1.0, 0, 0], (n, 1)), np.tile([0, 1.0, 0], (n, 1)),
         np.tile([1.0, 0, 0], (n // 4, 1))]
    )  # fmt: skip
    return pts, nrm


@settings(max_examples=15, deadline=None)
@given(st.floats(-0.08, 0.08), st.floats(-0.08, 0.08), st.floats(-0.05, 0.05), st.floats(-2.0, 2.0))
def test_recovers_a_small_4dof_offset(dx: float, dy: float, dz: float, yaw_deg: float) -> None:
    target, normals = _corner()
    truth = pose_to_matrix((dx, dy, dz, math.radians(yaw_deg)))
    source = apply(np.linalg.inv(truth), target)
    r = icp_4dof(source, target, normals, np.eye(4), max_correspondence=0.3, loss_k=0.3, iterations=30)
    rot, trans = transform_error(r.transformation, truth)
    assert rot < 0.05 and trans < 0.005


def test_drops_roll_and_pitch_of_the_start() -> None:
    target, normals = _corner()
    tilted = np.eye(4)
    c, s = math.cos(0.05), math.sin(0.05)
    tilted[:3, :3] = [[1, 0, 0], [0, c, -s], [0, s, c]]
    r = icp_4dof(target, target, normals, tilted, 0.3, 0.3, 10)
    assert abs(r.transformation[2, 2] - 1.0) < 1e-12
    assert np.allclose(matrix_to_pose(r.transformation), 0.0, atol=1e-6)


def test_tukey_weights() -> None:
    w = tukey_weights(np.array([0.0, 0.5, 1.0, 2.0]), 1.0)
    np.testing.assert_allclose(w, [1.0, 0.5625, 0.0, 0.0])


def _thin_wall_scene(n: int = 4000, seed: int = 0) -> tuple[np.ndarray, ...]:
    """A 10 cm thick wall seen from one side by the target and from the other by the source.

    Both clouds also see a far wall across the room (y = 4), two end walls (x = 0 and
    x = 4) and the floor, so every DOF is pinned without the thin wall. Normals are
    oriented towards the side each surface was seen from (the other surfaces' signs do not
    matter here: both clouds give them the same). The true transform is identity.
    """
    rng = np.random.default_rng(seed)

    def patch(fixed: int, value: float, m: int) -> np.ndarray:
        u = rng.uniform(0.0, 4.0, (m, 2))
        cols = [u[:, 0], u[:, 1] * 0.6]
        cols.insert(fixed, np.full(m, value))
        return np.column_stack(cols)

    def floor(m: int) -> np.ndarray:
        u = rng.uniform(0.0, 4.0, (m, 2))
        return np.column_stack([u[:, 0], u[:, 1], np.zeros(m)])

    def cloud(face_y: float, face_normal: float) -> tuple[np.ndarray, np.ndarray]:
        pts = np.concatenate([patch(1, face_y, n), patch(1, 4.0, n // 4), patch(0, 0.0, n // 4),
                              patch(0, 4.0, n // 4), floor(n // 2)])  # fmt: skip
        nrm = np.concatenate([np.tile([0, face_normal, 0.0], (n, 1)), np.tile([0, -1.0, 0], (n // 4, 1)),
                              np.tile([1.0, 0, 0], (n // 4, 1)), np.tile([-1.0, 0, 0], (n // 4, 1)),
                              np.tile([0, 0, 1.0], (n // 2, 1))])  # fmt: skip
        return pts + rng.normal(0.0, 0.005, pts.shape), nrm

    # The wall fills 0 <= y <= 0.1. The target saw its face at y = 0.1 from the room (+y);
    # the source saw its face at y = 0 from outside (-y) and the room through a doorway.
    target, t_n = cloud(0.1, 1.0)
    source, s_n = cloud(0.0, -1.0)
    return source, s_n, target, t_n


def test_oriented_normals_keep_a_thin_wall_from_pulling() -> None:
    source, s_n, target, t_n = _thin_wall_scene()
    common = dict(max_correspondence=0.2, loss_k=0.2, iterations=50)
    plain = icp_4dof(source, target, t_n, np.eye(4), **common)
    unsigned = icp_4dof(source, target, t_n, np.eye(4), source_normals=s_n, min_normal_cos=0.5, **common)
    oriented = icp_4dof(source, target, t_n, np.eye(4), source_normals=s_n, min_normal_cos=0.5, oriented=True, **common)
    # Pairing one face with the other pulls the source across the wall's thickness...
    assert abs(plain.transformation[1, 3]) > 0.03
    assert abs(unsigned.transformation[1, 3]) > 0.03
    # ...unless the normals say which side each face was seen from.
    _, trans = transform_error(oriented.transformation, np.eye(4))
    assert trans < 0.005


def test_normal_check_drops_floor_points_next_to_a_wall() -> None:
    target, normals = _corner()
    r = icp_4dof(
        target, target, normals, np.eye(4), 0.3, 0.3, 5, source_normals=normals, min_normal_cos=0.9, oriented=True
    )
    assert np.allclose(matrix_to_pose(r.transformation), 0.0, atol=1e-6)
    # With the normals flipped, nothing is compatible any more and the start is kept.
    r = icp_4dof(
        target, target, normals, np.eye(4), 0.3, 0.3, 5, source_normals=-normals, min_normal_cos=0.9, oriented=True
    )
    assert r.inliers == 0
