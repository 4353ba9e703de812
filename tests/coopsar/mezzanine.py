"""A two-level hall whose upper level is a mezzanine slab that UAVs fly both over and under."""

from __future__ import annotations

from coopsar.scenario import Scenario, parse_scenario

#: The slab: x in [4, 8], y in [0, 6], z in [SLAB_BOTTOM, SLAB_TOP].
SLAB_BOTTOM, SLAB_TOP = 2.0, 2.2


def mezzanine_data() -> dict:
    """Decoded JSON of the hall: nodes on the ground level, under the slab and on top of it."""
    return {
        "name": "mezzanine",
        "arena": {
            "min": [0.0, 0.0, 0.0],
            "max": [8.0, 6.0, 4.0],
            "boxes": [{"id": "slab", "kind": "platform", "min": [4.0, 0.0, SLAB_BOTTOM], "max": [8.0, 6.0, SLAB_TOP]}],
        },
        "uavs": [
            {"id": "u1", "home": {"position": [1.0, 1.0, 0.0]}, "home_node": "H"},
            {"id": "u2", "home": {"position": [6.5, 3.0, SLAB_TOP]}, "home_node": "TOP"},
        ],
        "graph": {
            "nodes": [
                {"id": "H", "position": [1.0, 1.0, 1.0], "kind": "home"},
                {"id": "UNDER", "position": [6.0, 3.0, 1.0], "kind": "task"},
                {"id": "STAIR", "position": [2.0, 3.0, 3.2]},
                {"id": "TOP", "position": [6.5, 3.0, SLAB_TOP + 1.0], "kind": "home"},
            ]
        },
        "missions": [{"type": "mapping", "id": "m"}],
    }


def mezzanine_scenario() -> Scenario:
    return parse_scenario(mezzanine_data())
