"""ENU <-> NED conversion, the one boundary where frames change."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from coopsar.frames import enu_to_ned, ned_to_enu, wrap_angle, yaw_enu_to_ned, yaw_ned_to_enu

f = st.floats(-1e3, 1e3, allow_nan=False)


@given(st.tuples(f, f, f))
def test_position_roundtrip(v) -> None:
    assert np.allclose(ned_to_enu(enu_to_ned(v)), v)


@given(st.floats(-10, 10))
def test_yaw_roundtrip(yaw) -> None:
    assert math.isclose(wrap_angle(yaw_ned_to_enu(yaw_enu_to_ned(yaw)) - yaw), 0.0, abs_tol=1e-9) or math.isclose(
        abs(wrap_angle(yaw_ned_to_enu(yaw_enu_to_ned(yaw)) - yaw)), 2 * math.pi, abs_tol=1e-9
    )


def test_known_axes() -> None:
    assert enu_to_ned([1.0, 2.0, 3.0]).tolist() == [2.0, 1.0, -3.0]
    assert math.isclose(yaw_enu_to_ned(0.0), math.pi / 2)  # facing +x (east) is heading 90 deg
    assert math.isclose(yaw_enu_to_ned(math.pi / 2), 0.0)  # facing +y (north) is heading 0
