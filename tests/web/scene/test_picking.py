"""Click rays meet the ground or the platform under them; walls are named."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from coopsar.geometry import Boxes, floor_height
from coopsar.scenario import Scenario
from web.scene.picking import pick_floor


def test_ray_straight_down_hits_ground_and_platform(sapience: Scenario) -> None:
    boxes = Boxes.from_scenario(sapience)
    ground = pick_floor((1.2, 0.2, 5.0), (0, 0, -1), boxes)
    assert ground is not None and ground.on_floor and ground.floor_z == 0.0
    assert np.allclose(ground.point, (1.2, 0.2, 0.0))
    platform = pick_floor((8.0, 3.0, 5.0), (0, 0, -1), boxes)
    assert platform is not None and platform.on_floor and platform.floor_z == 1.0
    assert np.isclose(platform.point[2], 1.0)


def test_ray_into_wall_names_the_wall(sapience: Scenario) -> None:
    boxes = Boxes.from_scenario(sapience)
    hit = pick_floor((3.3, 0.0, 1.0), (0, 1, 0), boxes)
    assert hit is not None and not hit.on_floor and hit.box_id == "wall_corridor"


def test_ray_upwards_misses(sapience: Scenario) -> None:
    assert pick_floor((1.0, 0.0, 1.0), (0, 0, 1), Boxes.from_scenario(sapience)) is None
    assert pick_floor((1.0, 0.0, 1.0), (0, 0, 0), Boxes.from_scenario(sapience)) is None


@settings(max_examples=60, deadline=None)
@given(
    x=st.floats(-1.4, 11.5),
    y=st.floats(-1.5, 5.5),
    dx=st.floats(-1, 1),
    dy=st.floats(-1, 1),
)
def test_floor_hits_lie_on_the_floor(sapience: Scenario, x: float, y: float, dx: float, dy: float) -> None:
    boxes = Boxes.from_scenario(sapience)
    hit = pick_floor((x, y, 6.0), (dx, dy, -1.0), boxes)
    assert hit is not None
    if hit.on_floor:
        expected = float(floor_height(np.array([hit.point]), boxes)[0])
        assert abs(hit.point[2] - expected) < 1e-6
        assert hit.floor_z == expected
