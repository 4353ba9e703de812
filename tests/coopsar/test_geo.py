"""Local ENU <-> geodetic about an origin (PX4's azimuthal equidistant map projection)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from coopsar.geo import EARTH_RADIUS_M, Geodetic, enu_to_geodetic, geodetic_to_enu
from coopsar.scenario import GeoOrigin, parse_scenario, shipped_scenario

ZURICH = Geodetic(47.397742, 8.545594, 488.0)


def test_origin_maps_to_itself_and_north_is_latitude() -> None:
    assert enu_to_geodetic(ZURICH, 0.0, 0.0, 0.0) == ZURICH
    g = enu_to_geodetic(ZURICH, 0.0, 111.2, 2.0)
    assert g.lat - ZURICH.lat == pytest.approx(math.degrees(111.2 / EARTH_RADIUS_M), rel=1e-6)
    assert g.lon == pytest.approx(ZURICH.lon, abs=1e-12) and g.alt == 490.0
    east = enu_to_geodetic(ZURICH, 100.0, 0.0, 0.0)
    assert east.lon > ZURICH.lon and east.lat == pytest.approx(ZURICH.lat, abs=1e-6)


@given(
    st.floats(-80.0, 80.0),
    st.floats(-179.0, 179.0),
    st.floats(-5000.0, 5000.0),
    st.floats(-5000.0, 5000.0),
    st.floats(-100.0, 100.0),
)
def test_round_trip(lat: float, lon: float, e: float, n: float, u: float) -> None:
    origin = Geodetic(lat, lon, 100.0)
    back = geodetic_to_enu(origin, enu_to_geodetic(origin, e, n, u))
    assert back == pytest.approx((e, n, u), abs=1e-3)


def test_scenario_origin_is_optional_with_a_default_and_validated() -> None:
    import json

    data = json.loads(shipped_scenario("sapience").read_text())
    assert parse_scenario(data).geo_origin == GeoOrigin()
    data["origin"] = {"lat": -33.9, "lon": 151.2, "alt": 20.0}
    assert parse_scenario(data).geo_origin.lat == -33.9
    data["origin"] = {"lat": 95.0, "lon": 0.0, "alt": 0.0}
    with pytest.raises(ValueError, match=r"origin\.lat"):
        parse_scenario(data)
