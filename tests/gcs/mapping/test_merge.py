"""register(): accuracy from a perturbed prior, refusal, symmetric-hall safety, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coopsar.scenario import Scenario
from gcs.mapping.merge import MergeConfig, correction, register
from gcs.mapping.transforms import pose_to_matrix, transform_error
from tests.gcs.mapping.conftest import CloudPair


def _off(truth: np.ndarray, dx: float, dy: float, dz: float, yaw_deg: float) -> np.ndarray:
    """The truth with the source origin displaced and turned (the prior's error model)."""
    return truth @ pose_to_matrix((dx, dy, dz, math.radians(yaw_deg)))


@pytest.mark.parametrize(("yaw", "shift"), [(12.0, (0.8, 0.3, 0.1)), (-14.0, (-0.5, 0.6, -0.2))])
def test_perturbed_prior_is_corrected(sapience_pair: CloudPair, yaw: float, shift: tuple[float, float, float]) -> None:
    p = sapience_pair
    prior = _off(p.truth, *shift, yaw)
    assert transform_error(prior, p.truth)[0] > 10.0
    r = register(p.source, p.target, prior)
    rot, trans = transform_error(r.transformation, p.truth)
    assert r.accepted, r.reason
    assert rot <= 0.5 and trans <= 0.03
    assert r.fitness > 0.3 and 0.0 < r.inlier_rmse < r.inlier_distance
    assert r.method == "icp" and r.reason == ""
    yaw_c, trans_c, tilt_c = correction(prior, r.transformation)
    assert yaw_c == pytest.approx(abs(yaw), abs=0.5) and tilt_c < 1e-6
    assert trans_c > 0.3


def test_correction_beyond_bounds_is_refused_or_right(sapience_pair: CloudPair) -> None:
    p = sapience_pair
    r = register(p.source, p.target, _off(p.truth, 0.2, 0.0, 0.0, 40.0))
    rot, trans = transform_error(r.transformation, p.truth)
    if r.accepted:
        assert rot <= 0.5 and trans <= 0.03
    else:
        assert "bounds" in r.reason or "fitness" in r.reason or "prior" in r.reason


def test_no_overlap_is_refused_for_low_fitness(sapience_pair: CloudPair) -> None:
    p = sapience_pair
    far = p.source + np.array([200.0, 0.0, 0.0])
    r = register(far, p.target, p.truth, MergeConfig(global_fallback="none"))
    assert not r.accepted
    assert "fitness" in r.reason


@pytest.mark.parametrize("yaw", [90.0, -90.0, pytest.param(180.0, marks=pytest.mark.slow)])
def test_symmetric_hall_prior_off_by_quarter_turns_is_never_accepted_wrong(hall_pair: CloudPair, yaw: float) -> None:
    p = hall_pair
    r = register(p.source, p.target, _off(p.truth, 0.3, -0.2, 0.0, yaw), MergeConfig(ransac_iterations=20_000))
    rot, trans = transform_error(r.transformation, p.truth)
    if r.accepted:
        assert rot <= 0.5 and trans <= 0.03, f"accepted a wrong alignment: {rot:.1f} deg, {trans:.2f} m"
    else:
        assert r.reason


def test_symmetric_hall_correct_prior_is_flagged_ambiguous(hall_pair: CloudPair) -> None:
    """The geometry cannot confirm even a right prior in a perfectly symmetric hall: say so."""
    p = hall_pair
    r = register(p.source, p.target, _off(p.truth, 0.2, 0.1, 0.0, 5.0))
    assert not r.accepted
    assert "ambiguous" in r.reason or "inconsistent" in r.reason
    assert r.alternatives
    # The local answer itself was right; only its uniqueness is in doubt.
    rot, trans = transform_error(r.transformation, p.truth)
    assert rot < 0.5 and trans < 0.05
    # Without the symmetry check the local answer is returned as accepted.
    r2 = register(p.source, p.target, _off(p.truth, 0.2, 0.1, 0.0, 5.0), MergeConfig(symmetry_check=False))
    assert r2.accepted


def test_six_dof_mode_also_registers(sapience_pair: CloudPair) -> None:
    p = sapience_pair
    r = register(p.source, p.target, _off(p.truth, 0.4, 0.2, 0.0, 8.0), MergeConfig(dof=6))
    rot, trans = transform_error(r.transformation, p.truth)
    assert r.accepted, r.reason
    assert rot <= 0.5 and trans <= 0.05


def test_result_json_is_plain(sapience_pair: CloudPair) -> None:
    import json

    p = sapience_pair
    r = register(p.source, p.target, _off(p.truth, 0.1, 0.1, 0.0, 3.0))
    d = json.loads(json.dumps(r.to_json()))
    assert set(d) >= {"transformation", "fitness", "inlier_rmse", "accepted", "reason", "pose", "timings"}
    assert np.asarray(d["transformation"]).shape == (4, 4)


@pytest.mark.parametrize(
    ("src", "word"),
    [
        (np.zeros((100, 2)), "shape"),
        (np.full((100, 3), np.nan), "NaN"),
        (np.zeros((3, 3)), "at least 10"),
    ],
)
def test_bad_clouds_are_refused_with_the_reason(src: np.ndarray, word: str) -> None:
    tgt = np.random.default_rng(0).normal(size=(100, 3))
    with pytest.raises(ValueError, match=word):
        register(src, tgt, np.eye(4))


def test_bad_prior_and_config() -> None:
    pts = np.random.default_rng(0).normal(size=(100, 3))
    with pytest.raises(ValueError, match="4x4"):
        register(pts, pts, np.eye(3))
    with pytest.raises(ValueError, match="one entry per level"):
        MergeConfig(voxel_sizes=(0.1,), iterations=(10, 10))


@pytest.mark.parametrize("yaw", [90.0, -90.0])
def test_symmetric_copy_inside_the_bounds_is_refused_as_ambiguous(hall_pair: CloudPair, yaw: float) -> None:
    """Prior off by 90 degrees about the hall's centre: a perfect, wrong fit sits right at the prior.

    Only the symmetry check can catch this one (the bounds and the fitness are both fine).
    """
    p = hall_pair
    turn = pose_to_matrix((0.0, 0.0, 0.0, math.radians(yaw)))
    centre = np.array([5.0, 5.0, 0.0])
    turn[:3, 3] = centre - turn[:3, :3] @ centre
    prior = turn @ p.truth
    r = register(p.source, p.target, prior)
    rot, _ = transform_error(r.transformation, p.truth)
    assert not r.accepted, f"accepted an alignment {rot:.1f} deg from the truth"
    assert "ambiguous" in r.reason or "inconsistent" in r.reason
    r_off = register(p.source, p.target, prior, MergeConfig(symmetry_check=False, global_fallback="none"))
    assert r_off.accepted and transform_error(r_off.transformation, p.truth)[0] > 80.0, "the trap is real"


def test_views_orient_normals_on_a_simulated_flight(sapience: Scenario) -> None:
    """Two simulated sapience flights (VLP-16 scans, SLAM pose noise), seeded at the truth.

    Without view directions this pair falls into the thin-wall optimum (about 0.7 degrees
    and 11 cm off when measured); the oriented normals keep it within the bench's targets.
    """
    from gcs.mapping.simulate import simulate_map

    sim = simulate_map(sapience, 1, points_per_uav=30_000)
    truth = sim.true_relative("uav1", "uav2")
    r = register(sim.clouds["uav2"], sim.clouds["uav1"], truth, None, sim.views["uav2"], sim.views["uav1"])
    rot, trans = transform_error(r.transformation, truth)
    assert r.accepted, r.reason
    assert rot < 0.25 and trans < 0.03


def test_views_must_match_their_cloud() -> None:
    pts = np.random.default_rng(0).normal(size=(100, 3))
    with pytest.raises(ValueError, match="views must have"):
        register(pts, pts, np.eye(4), None, np.zeros((99, 3)), np.zeros((100, 3)))
    with pytest.raises(ValueError, match="views contain NaN"):
        register(pts, pts, np.eye(4), None, np.full((100, 3), np.nan), np.zeros((100, 3)))


def test_near_symmetric_building_is_accepted_right_and_its_copy_refused(demo_scenario: Scenario) -> None:
    """The demo building is its own 180-degree copy but for a T-shaped obstacle.

    On a real demo flight the coarse structure score tied the two and uav2 was refused as
    ambiguous (these simulated flights do not reproduce that tie); the detail score must
    tell them apart both ways: the right prior is accepted, a prior on the turned copy is
    refused (or corrected), never accepted wrong.
    """
    from gcs.mapping.simulate import simulate_map

    sim = simulate_map(demo_scenario, 0, points_per_uav=30_000)
    truth = sim.true_relative("uav1", "uav2")
    views = (sim.views["uav2"], sim.views["uav1"])
    r = register(sim.clouds["uav2"], sim.clouds["uav1"], truth, None, *views)
    rot, trans = transform_error(r.transformation, truth)
    assert r.accepted, r.reason
    assert rot < 0.25 and trans < 0.03
    lo, hi = np.asarray(demo_scenario.arena.min, float), np.asarray(demo_scenario.arena.max, float)
    centre = np.array([(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0, 0.0])
    turn = pose_to_matrix((0.0, 0.0, 0.0, math.pi))
    turn[:3, 3] = centre - turn[:3, :3] @ centre
    home1 = sim.odom_in_world["uav1"]
    copy = np.linalg.inv(home1) @ turn @ home1 @ truth
    r = register(sim.clouds["uav2"], sim.clouds["uav1"], copy, None, *views)
    rot, trans = transform_error(r.transformation, truth)
    assert not r.accepted or (rot < 0.5 and trans < 0.05), "the turned copy was accepted"


def test_evaluate_on_the_cached_tree_matches_open3d(sapience_pair: CloudPair) -> None:
    # _evaluate reuses the level's k-d tree instead of open3d's evaluate_registration (which
    # builds one per call): same fitness and inlier RMSE, at the truth and off it.
    import open3d as o3d

    from gcs.mapping.merge import _evaluate, _levels

    levels = _levels(sapience_pair.source, sapience_pair.target, MergeConfig())
    for t in (sapience_pair.truth, _off(sapience_pair.truth, 0.3, -0.2, 0.05, 4.0)):
        for lv in (levels[0], levels[-1]):
            want = o3d.pipelines.registration.evaluate_registration(lv.source, lv.target, lv.voxel, t)
            fit, rmse = _evaluate(lv, t, lv.voxel)
            assert fit == pytest.approx(want.fitness, abs=1e-3)
            assert rmse == pytest.approx(want.inlier_rmse, rel=1e-3)
            assert 0.0 < fit <= 1.0
