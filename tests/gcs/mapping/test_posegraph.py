"""merge_fleet(): three UAVs into one frame, loops optimised, unregistered UAVs reported."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coopsar.scenario import Scenario
from gcs.mapping.accuracy import surface_samples
from gcs.mapping.merge import MergeConfig
from gcs.mapping.posegraph import merge_fleet
from gcs.mapping.transforms import apply, pose_to_matrix, transform_error

FRAMES = {"a": (0.0, 0.0, 0.0, 0.3), "b": (6.0, 2.0, 0.0, 2.0), "c": (10.5, 3.2, 1.0, math.pi)}
REGIONS = {"a": (-9.0, 7.0), "b": (2.0, 9.5), "c": (4.5, 99.0)}


def _fleet(scenario: Scenario, seed: int = 0) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    rng = np.random.default_rng(seed)
    pts = surface_samples(scenario, 0.05).points
    clouds, truth = {}, {}
    for u, (lo, hi) in REGIONS.items():
        sel = pts[(pts[:, 0] > lo) & (pts[:, 0] < hi)]
        sel = sel[rng.choice(len(sel), 12_000, replace=False)] + rng.normal(0, 0.01, (12_000, 3))
        truth[u] = pose_to_matrix(FRAMES[u])
        clouds[u] = apply(np.linalg.inv(truth[u]), sel)
    return clouds, truth


def test_three_uavs_merge_into_one_frame_through_a_loop(sapience: Scenario) -> None:
    clouds, truth = _fleet(sapience)
    priors = {u: t @ pose_to_matrix((0.3, -0.2, 0.0, math.radians(7.0))) for u, t in truth.items()}
    priors["a"] = truth["a"]
    fleet = merge_fleet(clouds, priors, reference="a")
    assert set(fleet.pairs) == {("a", "b"), ("a", "c"), ("b", "c")}
    accepted = [k for k, r in fleet.pairs.items() if r.accepted]
    assert len(accepted) >= 2, {k: r.reason for k, r in fleet.pairs.items()}
    assert fleet.optimised == (len(accepted) == 3)
    for u in "abc":
        f = fleet.frames[u]
        assert f.registered, f.reason
        rot, trans = transform_error(f.pose, truth[u])
        assert rot < 0.5 and trans < 0.05, (u, rot, trans)
    assert fleet.frames["a"].via == ["a"]
    d = fleet.to_json()
    assert d["reference"] == "a" and len(d["pairs"]) == 3


def test_uav_without_overlap_is_left_at_its_prior(sapience: Scenario) -> None:
    clouds, truth = _fleet(sapience)
    clouds["far"] = clouds["a"] + np.array([500.0, 0.0, 0.0])
    priors = dict(truth, far=np.eye(4))
    fleet = merge_fleet({k: clouds[k] for k in ("a", "b", "far")}, priors, "a", MergeConfig(global_fallback="none"))
    assert fleet.frames["b"].registered
    far = fleet.frames["far"]
    assert not far.registered and "prior" in far.reason
    np.testing.assert_array_equal(far.pose, np.eye(4))


def test_bad_arguments(sapience: Scenario) -> None:
    clouds, truth = _fleet(sapience)
    with pytest.raises(ValueError, match="no prior"):
        merge_fleet(clouds, {"a": truth["a"]})
    with pytest.raises(ValueError, match="reference"):
        merge_fleet(clouds, truth, reference="nobody")
