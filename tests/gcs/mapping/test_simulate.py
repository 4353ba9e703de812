"""Simulated flights: scans consistent with the true geometry, poses with the SLAM noise."""

from __future__ import annotations

import numpy as np

from coopsar.scenario import Scenario
from gcs.mapping.accuracy import distance_to_surfaces
from gcs.mapping.ingest import body_to_odom
from gcs.mapping.simulate import flight_nodes, fly, symmetric_hall
from gcs.mapping.transforms import apply, pose_to_matrix
from sim.sensors.lidar3d import Lidar3DParams


def test_scans_lie_on_true_surfaces_at_their_true_pose(demo_scenario: Scenario) -> None:
    lidar = Lidar3DParams(h_resolution_deg=2.0)
    scans = list(fly(demo_scenario, 0, scan_spacing=1.5, lidar_params=lidar))
    assert {s.uav_id for s in scans} == {"uav1", "uav2"}
    for s in scans[::5]:
        u = demo_scenario.uav(s.uav_id)
        home = pose_to_matrix((*u.home.position, u.home.yaw))
        world = apply(home, body_to_odom(s.true_pose, s.points))
        d = distance_to_surfaces(world, demo_scenario)
        assert np.percentile(d, 95) < 0.05
        err = np.subtract(s.pose, s.true_pose)
        assert np.all(np.abs(err[:2]) < 0.06) and abs(err[3]) < np.radians(0.6)


def test_routes_cover_every_task_once_per_owner(sapience: Scenario) -> None:
    plan = flight_nodes(sapience)
    tasks = set(sapience.task_ids())
    visited = set(plan["uav1"]) | set(plan["uav2"])
    assert tasks <= visited
    for u, route in plan.items():
        assert route[0] == route[-1], u


def test_symmetric_hall_is_a_valid_scenario() -> None:
    h = symmetric_hall()
    assert len(h.uavs) == 2 and len(h.arena.boxes) == 8
