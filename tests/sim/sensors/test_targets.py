"""Targets and clutter are solids every sensor sees, and nothing the fleet's prior knows.

A hall with a standing mannequin, a lying one, a box and a table: each sensor's rays hit
them (at the range the geometry gives), the same scene without them returns something
else, and the structure (the map prior's boxes) and the waypoint graph are unchanged.
"""

from __future__ import annotations

import numpy as np
import pytest

from coopsar.geometry import Boxes
from coopsar.graph import WaypointGraph
from coopsar.objects import object_envelope
from coopsar.scenario import load_scenario, parse_scenario, shipped_scenario
from sim.scene import SimScene
from sim.sensors.depth import DepthCamera
from sim.sensors.lidar3d import Lidar3D
from sim.sensors.scan import PlanarScanner


def hall(objects: bool = True) -> dict:
    """An 8 x 6 m hall flown round its edge; the objects stand in the middle."""
    w, h, t = 8.0, 6.0, 0.1
    boxes = [
        {"id": "s", "min": [-t, -t, 0], "max": [w + t, 0, 2.4]},
        {"id": "n", "min": [-t, h, 0], "max": [w + t, h + t, 2.4]},
        {"id": "w", "min": [-t, 0, 0], "max": [0, h, 2.4]},
        {"id": "e", "min": [w, 0, 0], "max": [w + t, h, 2.4]},
    ]
    nodes = [
        {"id": "H1", "position": [1, 1, 1], "kind": "home"},
        {"id": "T1", "position": [7, 1, 1], "kind": "task"},
        {"id": "T2", "position": [7, 5, 1], "kind": "task"},
        {"id": "T3", "position": [1, 5, 1], "kind": "task"},
    ]
    data: dict = {
        "name": "objects-hall",
        "arena": {"min": [-0.5, -0.5, 0], "max": [w + 0.5, h + 0.5, 3], "boxes": boxes},
        "uavs": [{"id": "uav1", "home": {"position": [1, 1, 0]}}],
        "graph": {"nodes": nodes, "edges": [["H1", "T1"], ["T1", "T2"], ["T2", "T3"], ["T3", "H1"]]},
    }
    if objects:
        data["targets"] = [
            {"id": "standing", "kind": "mannequin", "pose": "standing", "position": [4.0, 3.0, 0.0]},
            {"id": "lying", "kind": "mannequin", "position": [4.0, 4.3, 0.0]},
            {"id": "carton", "kind": "box", "position": [2.6, 3.0, 0.0], "yaw": 1.5707963267948966},
        ]
        data["clutter"] = [{"id": "desk", "kind": "table", "position": [5.6, 2.0, 0.0]}]
    return data


def _inside(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Points in the envelope (grown 2 cm sideways and up), excluding the floor it stands on."""
    g = np.array([0.02, 0.02, 0.02])
    return np.all(points >= lo - g, axis=1) & np.all(points <= hi + g, axis=1) & (points[:, 2] > lo[2] + 0.02)


def test_structure_and_graph_do_not_know_the_objects() -> None:
    with_obj, bare = parse_scenario(hall()), parse_scenario(hall(objects=False))
    assert Boxes.from_scenario(with_obj).ids == Boxes.from_scenario(bare).ids
    assert WaypointGraph(with_obj).edges == WaypointGraph(bare).edges
    scene = SimScene.from_scenario(with_obj)
    assert len(scene.boxes) == scene.n_structure == 4
    assert scene.lo.shape[0] == 4 + 3 + 3 + 1 + 5  # standing 3, lying 3, box 1, table 5 parts


def test_planar_scan_hits_the_standing_mannequin() -> None:
    scene = SimScene.from_scenario(parse_scenario(hall()))
    bare = SimScene.from_scenario(parse_scenario(hall(objects=False)))
    pos, yaw = np.array([[3.0, 3.0, 1.2]]), np.array([0.0])  # the box (0.3 m) is below the scan plane
    scanner = PlanarScanner(scene)
    scanner.scan(pos, yaw)
    ahead = int(np.argmin(np.abs(scanner.beam_bearings)))
    slant = 1.0 / np.cos(scanner.beam_bearings[ahead])
    assert scanner.raw[0, ahead] == pytest.approx(0.75 * slant, abs=1e-5)  # torso front face at x = 4 - 0.25
    other = PlanarScanner(bare)
    other.scan(pos, yaw)
    assert other.raw[0, ahead] == pytest.approx(5.0 * slant, abs=1e-5)  # the east wall


def test_depth_camera_sees_the_standing_mannequin() -> None:
    scene = SimScene.from_scenario(parse_scenario(hall()))
    bare = SimScene.from_scenario(parse_scenario(hall(objects=False)))
    pos, yaw = np.array([[2.0, 3.0, 1.2]]), np.array([0.0])
    img = DepthCamera(scene).render(pos, yaw)[0]
    centre = img[10:14, 15:17]  # the torso is 0.5 m wide: two columns at 1.75 m
    assert np.nanmin(img) == pytest.approx(1.75, abs=1e-4)  # z-depth of the torso's front face
    assert np.allclose(centre, 1.75, atol=1e-4)
    assert np.nanmin(DepthCamera(bare).render(pos, yaw)[0][10:14, 15:17]) > 2.5


@pytest.mark.parametrize("ident", ["standing", "lying", "carton", "desk"])
def test_lidar_sees_every_object(ident: str) -> None:
    s = parse_scenario(hall())
    obj = next(o for o in [*s.targets, *s.clutter] if o.id == ident)
    lo, hi = object_envelope(obj)
    lidar, bare = Lidar3D(SimScene.from_scenario(s)), Lidar3D(SimScene.from_scenario(parse_scenario(hall(False))))
    hits = misses = 0
    for x, y in [(1.0, 1.0), (7.0, 1.0), (7.0, 5.0), (1.0, 5.0)]:  # the graph's corners, 1 m up
        pos = np.array([x, y, 1.0])
        up = np.array([0.0, 0.0, lidar.params.up_offset])
        hits += int(_inside(lidar.point_cloud(pos, 0.0) + pos + up, lo, hi).sum())
        misses += int(_inside(bare.point_cloud(pos, 0.0) + pos + up, lo, hi).sum())
    assert hits >= 10
    assert misses == 0


def test_sapience_targets_are_in_the_scene() -> None:
    s = load_scenario(shipped_scenario("sapience"))
    assert {t.kind for t in s.targets} == {"mannequin", "box"} and len(s.targets) == 8
    scene = SimScene.from_scenario(s)
    assert scene.lo.shape[0] > scene.n_structure == len(s.arena.boxes)
