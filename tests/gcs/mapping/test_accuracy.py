"""Accuracy and completeness against analytic box geometry."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from coopsar.scenario import Scenario, parse_scenario
from gcs.mapping.accuracy import distance_to_surfaces, map_accuracy, merge_errors, surface_samples
from gcs.mapping.transforms import pose_to_matrix


def _one_box() -> Scenario:
    """A 2 x 2 x 1 m box standing on the ground inside a 10 x 10 m arena."""
    return parse_scenario(
        {
            "name": "one-box",
            "arena": {
                "min": [0, 0, 0],
                "max": [10, 10, 3],
                "boxes": [{"id": "b", "kind": "obstacle", "min": [4, 4, 0], "max": [6, 6, 1]}],
            },
            "uavs": [{"id": "u", "home": {"position": [1, 1, 0]}}],
            "graph": {"nodes": [{"id": "H", "position": [1, 1, 1], "kind": "home"}]},
        }
    )


def test_surface_samples_cover_exactly_the_visible_area() -> None:
    s = _one_box()
    spacing = 0.05
    ss = surface_samples(s, spacing)
    # Visible: 4 sides (2 x 1 m each) + top (4 m^2) + ground (100 - 4 m^2); the bottom is hidden.
    area_vertical, area_up = 4 * 2.0, 4.0 + 96.0
    assert abs(ss.vertical.sum() * spacing**2 - area_vertical) < 1e-9
    assert abs((~ss.vertical).sum() * spacing**2 - area_up) < 0.05
    assert not np.any(
        (ss.points[:, 2] < 1e-9) & (np.abs(ss.points[:, 0] - 5) < 0.99) & (np.abs(ss.points[:, 1] - 5) < 0.99)
    )


def test_distance_to_surfaces_is_exact() -> None:
    s = _one_box()
    pts = np.array([[3.7, 5.0, 0.5], [5.0, 5.0, 1.25], [5.0, 5.0, 0.9], [8.0, 8.0, 2.0], [4.5, 5.0, 0.5]])
    np.testing.assert_allclose(distance_to_surfaces(pts, s), [0.3, 0.25, 0.1, 2.0, 0.5], atol=1e-12)


@settings(max_examples=50, deadline=None)
@given(st.floats(0.0, 10.0), st.floats(0.0, 10.0), st.floats(0.0, 3.0))
def test_distance_is_never_more_than_to_the_ground(x: float, y: float, z: float) -> None:
    d = distance_to_surfaces(np.array([[x, y, z]]), _one_box())[0]
    assert 0.0 <= d <= z + 1e-12


def test_perfect_map_scores_perfectly_and_half_map_half() -> None:
    s = _one_box()
    truth = surface_samples(s, 0.02).points
    acc = map_accuracy(truth, s, spacing=0.05)
    assert acc.mean < 1e-9 and acc.within_tolerance == 1.0
    assert acc.completeness > 0.999 and acc.completeness_vertical > 0.999
    half = truth[truth[:, 0] < 5.0]
    acc_half = map_accuracy(half, s, spacing=0.05)
    assert 0.45 < acc_half.completeness < 0.55


def test_offset_map_is_measured_inaccurate() -> None:
    s = _one_box()
    pts = surface_samples(s, 0.05).points + np.array([0.0, 0.0, 0.08])
    acc = map_accuracy(pts, s, spacing=0.05)
    assert 0.07 < acc.median < 0.09
    assert acc.completeness < 0.2


def test_empty_map() -> None:
    acc = map_accuracy(np.zeros((0, 3)), _one_box())
    assert acc.points == 0 and acc.completeness == 0.0


def test_merge_errors() -> None:
    t = pose_to_matrix((1.0, 2.0, 0.0, 0.5))
    e = merge_errors({"a": t @ pose_to_matrix((0.02, 0.0, 0.0, np.radians(0.3)))}, {"a": t, "b": t})
    assert abs(e["a"]["rotation_deg"] - 0.3) < 1e-6
    assert abs(e["a"]["translation_m"] - 0.02) < 1e-9
    assert "b" not in e
