"""Observation conventions and the APF reference action follow the documented formulas."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from coopsar.apf import apf_reward, reference_action, terminal_reward
from coopsar.guidance_io import (
    SCAN_SECTORS,
    heading_error,
    normalise_depth,
    normalise_scan,
    scale_action,
    sectorise,
    state_vector,
)

FAR = np.full(SCAN_SECTORS, 5.0)


def scan_with(sector: int, dist: float) -> np.ndarray:
    s = FAR.copy()
    s[sector] = dist
    return s


@given(st.floats(-math.pi + 1e-6, math.pi - 1e-6), st.floats(-2, 2), st.floats(-2, 2))
def test_attractive_mode(theta, z, zg) -> None:
    a = reference_action(theta, z, zg, FAR)
    assert np.isclose(a[0], np.clip(np.cos(theta), 0, 1))
    assert np.isclose(a[1], np.clip(theta * 3 / math.pi, -1, 1))
    assert np.isclose(a[2], np.clip(2 * (zg - z), -1, 1))


def test_repulsive_mode_branches() -> None:
    # Sector 63 is at -45 deg (front right): back off and turn left, 0.5 - 0.25.
    a = reference_action(0.0, 1.0, 1.0, scan_with(63, 0.8))
    assert np.allclose(a, [-0.5 * math.cos(-math.pi / 4), 0.25, 0.0])
    # Sector 9 is at +45 deg (front left): turn right.
    a = reference_action(0.0, 1.0, 1.0, scan_with(9, 0.8))
    assert np.allclose(a[:2], [-0.5 * math.cos(math.pi / 4), -0.25])
    # Exactly abeam (+-90 deg): no turn, no forward push.
    for sector in (18, 54):
        assert np.allclose(reference_action(0.0, 1.0, 1.0, scan_with(sector, 0.5))[:2], [0.0, 0.0], atol=1e-12)
    # Behind: move forward, no turn.
    a = reference_action(0.0, 1.0, 1.0, scan_with(36, 0.5))
    assert np.allclose(a[:2], [0.5, 0.0])
    # Farther than 1 m: attractive.
    assert np.allclose(reference_action(0.0, 1.0, 1.0, scan_with(0, 1.2)), [1.0, 0.0, 0.0])


def test_reward_formula_and_terminals() -> None:
    assert apf_reward([1, 0, 0], [1, 0, 0]) == 1.0
    assert np.isclose(apf_reward([0.5, 0, 0], [1, 0, 0]), 0.75)
    assert apf_reward([-1, -1, -1], [1, 1, 1]) == -1.5
    r = terminal_reward(np.array([0.3, 0.3, 0.3]), np.array([True, False, False]), np.array([False, True, False]))
    assert r.tolist() == [2.0, -2.0, 0.3]


def test_sectorise_and_normalise() -> None:
    bearings = np.radians([0.0, 2.0, 90.0, 359.0, -90.0])
    ranges = np.array([3.0, 2.0, 1.0, 0.5, np.nan])
    s = sectorise(bearings, ranges)
    assert s[0] == 0.5 and s[18] == 1.0 and np.isinf(s[54])
    n = normalise_scan(s)
    assert n.dtype == np.float32 and n[54] == 1.0 and np.isclose(n[0], 0.5 / 6)
    d = normalise_depth(np.array([[np.nan, 3.0, np.inf]]))
    assert d.tolist() == [[0.0, 0.5, 1.0]]


def test_state_vector_and_scaling() -> None:
    s = state_vector([0, 0, 1.0], 0.0, [3, 4, 2.0], 0.0, [0.1, 0.2, 0.3])
    assert s.shape == (8,)
    assert np.allclose(s, [0.5, 0.8, 0.6, 0.5, 1 / 3, 0.1, 0.2, 0.3], atol=1e-6)
    assert np.isclose(heading_error([0, 0, 0], math.pi / 2, [1, 0, 0]), -math.pi / 2)
    assert np.allclose(scale_action([2.0, -0.5, 1.0]), [1.0, -0.5, 0.3])
