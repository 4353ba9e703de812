"""A room whose one box only the depth camera sees: the scenario of the depth-stream tests."""

from __future__ import annotations


def blind_room() -> dict:
    """Two rooms joined by a 0.9 m door; the UAV takes off in the west one and flies through
    the door to the east one's middle and back. The box (0.4 x 0.3 x 0.3 m) sits by the east
    room's south wall, 1.1-1.6 m from the route: from the 1 m flight height its top is under
    the VLP-16's lowest beam (15 degrees down: nearer than 2.6 m is blind), and the wall
    beside the door hides it from the take-off, where the LiDAR is low enough to see it.
    The forward depth camera (its lower edge 29 degrees down) sees it through the door."""
    w, h, t = 4.0, 3.0, 0.1
    boxes = [
        {"id": "door_s", "min": [2.0, 0.0, 0], "max": [2.1, 1.05, 2.4]},
        {"id": "door_n", "min": [2.0, 1.95, 0], "max": [2.1, h, 2.4]},
        {"id": "s", "min": [-t, -t, 0], "max": [w + t, 0, 2.4]},
        {"id": "n", "min": [-t, h, 0], "max": [w + t, h + t, 2.4]},
        {"id": "w", "min": [-t, 0, 0], "max": [0, h, 2.4]},
        {"id": "e", "min": [w, 0, 0], "max": [w + t, h, 2.4]},
    ]
    nodes = [
        {"id": "H1", "position": [0.5, 1.5, 1], "kind": "home"},
        {"id": "D", "position": [2.05, 1.5, 1], "kind": "waypoint"},
        {"id": "T1", "position": [3.5, 1.5, 1], "kind": "task"},
    ]
    return {
        "name": "blind-room",
        "arena": {"min": [-0.5, -0.5, 0], "max": [w + 0.5, h + 0.5, 3], "boxes": boxes},
        "uavs": [{"id": "uav1", "home": {"position": [0.5, 1.5, 0]}}],
        "graph": {"nodes": nodes, "edges": [["H1", "D"], ["D", "T1"]]},
        "targets": [{"id": "carton", "kind": "box", "position": [3.4, 0.4, 0.0]}],
        "missions": [{"type": "mapping", "id": "mapping"}],
    }
