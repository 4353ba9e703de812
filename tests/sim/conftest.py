"""Small analytic scenes for the simulator tests."""

from __future__ import annotations

import pytest

from coopsar.scenario import Scenario, parse_scenario
from sim.scene import SimScene


def wall_scenario(wall_x: float = 3.0, platform: bool = False) -> Scenario:
    """An open 20 x 20 m hall with one wall whose face is the plane ``x = wall_x``.

    The wall spans y in [-5, 5] and z in [0, 4] (floor to ceiling), 0.2 m thick. With ``platform`` a
    1 m-high platform occupies x in [-6, -3], y in [-2, 2].
    """
    boxes = [{"id": "wall", "kind": "wall", "min": [wall_x, -5.0, 0.0], "max": [wall_x + 0.2, 5.0, 4.0]}]
    if platform:
        boxes.append({"id": "plat", "kind": "platform", "min": [-6.0, -2.0, 0.0], "max": [-3.0, 2.0, 1.0]})
    data = {
        "name": "wall",
        "arena": {"min": [-10.0, -10.0, 0.0], "max": [10.0, 10.0, 4.0], "boxes": boxes},
        "uavs": [{"id": "u1", "home": {"position": [0.0, 0.0, 0.0]}}],
        "graph": {
            "nodes": [
                {"id": "A", "position": [0.0, 0.0, 1.0], "kind": "home"},
                {"id": "B", "position": [1.0, 0.0, 1.0]},
            ]
        },
    }
    return parse_scenario(data)


@pytest.fixture(scope="session")
def wall_scene() -> SimScene:
    return SimScene.from_scenario(wall_scenario())


@pytest.fixture(scope="session")
def platform_scene() -> SimScene:
    return SimScene.from_scenario(wall_scenario(platform=True))
