"""The BC teachers: the paper's a* and the proximity blend."""

from __future__ import annotations

import numpy as np

from agents.guidance.training.teacher import apf_teacher, blend_teacher
from coopsar.apf import reference_action


def _obs(scan_m: np.ndarray, theta: float = 0.3, rng: float = 5.0, dz: float = 0.2) -> dict:
    state = np.array([[rng / 10.0, np.sin(theta), np.cos(theta), dz / 2.0, 0.33, 0, 0, 0]], np.float32)
    return {
        "depth": np.ones((1, 1, 24, 32), np.float32),
        "scan": (scan_m / 6.0)[None].astype(np.float32),
        "state": state,
    }


def test_apf_teacher_is_the_paper_reference() -> None:
    scan = np.full(72, 3.0)
    scan[5] = 0.8
    a = apf_teacher(_obs(scan))[0]
    assert np.allclose(a, reference_action(0.3, 0.0, 0.2, scan), atol=1e-5)


def test_blend_is_attractive_in_the_open_and_repulsive_when_close() -> None:
    open_scan = np.full(72, 3.0)
    assert np.allclose(blend_teacher(_obs(open_scan))[0], reference_action(0.3, 0.0, 0.2, open_scan), atol=1e-5)
    close = np.full(72, 3.0)
    close[2] = 0.4
    assert np.allclose(blend_teacher(_obs(close))[0], reference_action(0.3, 0.0, 0.2, close), atol=1e-5)


def test_blend_keeps_going_in_a_corridor_where_the_paper_apf_stops() -> None:
    corridor = np.full(72, 5.0)
    corridor[18] = corridor[54] = 0.75  # walls 0.75 m to the left and right
    paper = apf_teacher(_obs(corridor, theta=0.0))[0]
    blend = blend_teacher(_obs(corridor, theta=0.0))[0]
    assert abs(paper[0]) < 1e-6  # the paper's repulsive mode hovers
    assert blend[0] > 0.3


def test_blend_slows_down_near_the_goal() -> None:
    open_scan = np.full(72, 3.0)
    assert blend_teacher(_obs(open_scan, theta=0.0, rng=0.4))[0][0] <= 0.4 + 1e-6
