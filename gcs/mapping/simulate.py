"""Simulated mapping flights: the simulator's VLP-16 and SLAM odometry, for tests and the bench.

A UAV flies the waypoint graph; every ``scan_spacing`` metres it takes one sweep of the
simulator's VLP-16-like LiDAR (:class:`sim.sensors.lidar3d.Lidar3D`: ray-cast against the
scenario's boxes and the ground, with range noise) and tags it with its pose from the
simulator's LiDAR-SLAM error model (:class:`sim.sensors.odometry.SlamOdometry`), expressed
in the UAV's own odometry frame (origin and heading at its home pose): exactly what
arrives over the link. Feeding those scans to a :class:`gcs.mapping.ingest.MapBuilder`
gives the per-UAV clouds the merge works on; the ground truth comes along.

The SLAM z: onboard, the altitude filter replaces SLAM's drifting z before scans are sent
(the paper's fix), so by default the scan z carries that filter's residual error
(:class:`ScanPoseNoise`); ``z_source="raw"`` keeps the SLAM model's drifting z instead.
With ``depth`` the UAVs also send their forward depth camera's points
(:func:`coopsar.depthcloud.depth_points` of the SITL's camera image, the function the
onboard agent sends with), as :data:`coopsar.protocol.SENSOR_DEPTH` scans in the same
``seq`` space, for the search's evaluation; without it the flight is LiDAR only, as before.

This module is for simulation only; the ground station itself never imports ``sim``.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from coopsar.depthcloud import DepthPointsConfig, depth_points
from coopsar.graph import WaypointGraph
from coopsar.protocol import SENSOR_DEPTH, SENSOR_LIDAR
from coopsar.scenario import MappingMission, Scenario, parse_scenario
from gcs.mapping.ingest import IngestConfig, MapBuilder, Pose4
from gcs.mapping.transforms import pose_to_matrix

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class ScanPoseNoise:
    """How the pose attached to each scan is corrupted.

    Attributes:
        z_source: "filtered" (the onboard altitude filter's z, the default a real flight
            sends) or "raw" (LiDAR-SLAM's own z with its corridor drift).
        z_residual_std: steady-state 1-sigma of the filtered z error, metres (the altitude
            issue's acceptance bound is 3 cm RMS; 2 cm is taken).
        z_residual_tau: correlation time of that error, seconds.
    """

    z_source: Literal["filtered", "raw"] = "filtered"
    z_residual_std: float = 0.02
    z_residual_tau: float = 5.0


@dataclass
class FlightScan:
    """One scan as the link delivers it, plus its ground truth.

    ``t``: seconds since the UAV's take-off (distance flown over cruise speed); ``sensor``:
    :data:`~coopsar.protocol.SENSOR_LIDAR` or :data:`~coopsar.protocol.SENSOR_DEPTH`.
    """

    uav_id: str
    seq: int
    pose: Pose4
    points: NDArray[np.float32]
    true_pose: Pose4
    t: float = 0.0
    sensor: int = SENSOR_LIDAR


@dataclass
class SimulatedMap:
    """Per-UAV clouds in their odometry frames, with the truth needed to score a merge.

    Attributes:
        clouds: uav id -> ``(P, 3)`` cloud in that UAV's odometry frame.
        odom_in_world: uav id -> 4x4 pose of its odometry frame in the world (its home pose).
        scans: uav id -> number of scans flown.
        views: uav id -> ``(P, 3)`` unit directions from each cloud point back to the vehicle
            (:meth:`gcs.mapping.ingest.MapBuilder.views`, same order as ``clouds``).
    """

    scenario: Scenario
    clouds: dict[str, F64]
    odom_in_world: dict[str, F64]
    scans: dict[str, int] = field(default_factory=dict)
    views: dict[str, F64] = field(default_factory=dict)

    def true_relative(self, target: str, source: str) -> F64:
        """The 4x4 transform taking ``source``'s odometry frame into ``target``'s."""
        return np.linalg.inv(self.odom_in_world[target]) @ self.odom_in_world[source]


def _split_tasks(scenario: Scenario, graph: WaypointGraph) -> dict[str, list[str]]:
    """Give each mapping task to the UAV whose home node is nearest along the graph."""
    mission = next((m for m in scenario.missions if isinstance(m, MappingMission)), None)
    tasks = (mission.tasks if mission and mission.tasks else None) or graph.of_kind("task")
    homes = {u.id: graph.home_node(u.id) for u in scenario.uavs}
    out: dict[str, list[str]] = {u: [] for u in homes}
    for t in tasks:
        best = min(homes, key=lambda u: graph.distance(homes[u], t))
        out[best].append(t)
    return out


def flight_nodes(scenario: Scenario, graph: WaypointGraph | None = None) -> dict[str, list[str]]:
    """A plausible mapping flight per UAV: its share of the tasks, nearest first, then home."""
    g = graph or WaypointGraph(scenario)
    plan: dict[str, list[str]] = {}
    for uav, tasks in _split_tasks(scenario, g).items():
        here = g.home_node(uav)
        route = [here]
        todo = list(tasks)
        while todo:
            nxt = min(todo, key=lambda t: g.distance(here, t))
            todo.remove(nxt)
            route += g.path(here, nxt)[1:]
            here = nxt
        route += g.path(here, g.home_node(uav))[1:]
        plan[uav] = route
    return plan


def _sample_path(points: F64, spacing: float) -> tuple[F64, F64]:
    """Positions every ``spacing`` m along a polyline, with the heading of travel."""
    out_p, out_y = [], []
    yaw = math.atan2(points[1, 1] - points[0, 1], points[1, 0] - points[0, 0]) if len(points) > 1 else 0.0
    for a, b in itertools.pairwise(points):
        seg = b - a
        length = float(np.linalg.norm(seg))
        if length < 1e-9:
            continue
        if np.linalg.norm(seg[:2]) > 1e-6:
            yaw = math.atan2(seg[1], seg[0])
        n = max(1, math.ceil(length / spacing))
        for k in range(n):
            out_p.append(a + seg * (k / n))
            out_y.append(yaw)
    out_p.append(points[-1])
    out_y.append(yaw)
    return np.array(out_p), np.array(out_y)


def fly(
    scenario: Scenario,
    seed: int,
    pose_noise: ScanPoseNoise | None = None,
    scan_spacing: float = 0.3,
    routes: dict[str, list[str]] | None = None,
    lidar_params: object | None = None,
    slam_params: object | None = None,
    depth: DepthPointsConfig | None = None,
    depth_camera: object | None = None,
) -> Iterator[FlightScan]:
    """Fly every UAV's mapping route and yield its scans (UAV by UAV, in flight order).

    Poses are in each UAV's odometry frame: origin and heading at its home pose. Points are
    in the body frame (the LiDAR's mount height added back), as the protocol requires.

    Args:
        scenario: the building.
        seed: seeds the LiDAR noise and the SLAM error processes.
        pose_noise: which z the scans carry; see :class:`ScanPoseNoise`.
        scan_spacing: metres flown between kept scans (a real VLP-16 gives one each ~6 cm
            at 0.6 m/s; the voxel grid makes denser sampling redundant).
        routes: uav id -> node route; default :func:`flight_nodes`.
        lidar_params: :class:`sim.sensors.lidar3d.Lidar3DParams` (default: VLP-16).
        slam_params: :class:`sim.sensors.odometry.SlamOdometryParams` (default model).
        depth: also send depth-camera points with these settings (range, thinning, rate;
            the field of view and mount offset are the camera's), each frame right after the
            LiDAR sweep taken at the same place, every ``round(speed / rate / spacing)``-th
            place (every one at the default 2 Hz, 0.6 m/s, 0.3 m); ``None``: LiDAR only
            (seqs ``0, 1, ...`` as before).
        depth_camera: :class:`sim.sensors.depth.DepthCameraParams` (default: the SITL
            vehicle's, :class:`sim.sitl.suite.SuiteParams`: 64 x 48, the D455's 87 x 58
            degrees, its noise and holes).
    """
    from sim.scene import SimScene
    from sim.sensors.depth import DepthCamera, DepthCameraParams
    from sim.sensors.lidar3d import Lidar3D
    from sim.sensors.odometry import SlamOdometry, SlamOdometryParams, feature_poorness
    from sim.sitl.suite import SuiteParams

    noise = pose_noise or ScanPoseNoise()
    rng = np.random.default_rng(seed)
    g = WaypointGraph(scenario)
    scene = SimScene.from_scenario(scenario)
    lidar = Lidar3D(scene, lidar_params)  # type: ignore[arg-type]
    mount = np.array([0.0, 0.0, lidar.params.up_offset], dtype=np.float32)
    sp = slam_params if isinstance(slam_params, SlamOdometryParams) else SlamOdometryParams()
    plan = routes or flight_nodes(scenario, g)
    camera = None
    if depth is not None:
        cam = depth_camera if isinstance(depth_camera, DepthCameraParams) else SuiteParams().depth
        camera = DepthCamera(scene, cam)
        depth = DepthPointsConfig(
            hfov_deg=cam.hfov_deg,
            vfov_deg=cam.vfov_deg,
            max_depth=depth.max_depth,
            max_grid=depth.max_grid,
            offset=(cam.forward_offset, 0.0, cam.up_offset),
            rate_hz=depth.rate_hz,
        )
    for ui, uav in enumerate(scenario.uavs):
        nodes = plan.get(uav.id, [])
        if not nodes:
            continue
        pts = np.array([uav.home.position] + [g.position(n) for n in nodes], dtype=np.float64)
        pos, yaw = _sample_path(pts, scan_spacing)
        dt = scan_spacing / uav.cruise_speed
        poor = feature_poorness(pos, g.boxes, sp, scene.ground_z)
        slam = SlamOdometry(sp, np.random.default_rng([seed, ui]), 1)
        home = np.linalg.inv(pose_to_matrix((*uav.home.position, uav.home.yaw)))
        z_err = rng.normal(0.0, noise.z_residual_std)
        a_z = math.exp(-dt / noise.z_residual_tau)
        key = int(np.random.default_rng([seed, ui, 7]).integers(1, 2**62))
        depth_key = np.random.default_rng([seed, ui, 11]).integers(1, 2**62, size=1).astype(np.uint64)
        every = 0
        if depth is not None and depth.rate_hz > 0:
            every = max(1, round(uav.cruise_speed / depth.rate_hz / scan_spacing))
        seq = 0
        for k in range(len(pos)):
            est = slam.step(pos[k : k + 1], yaw[k], dt, float(poor[k]))
            z_err = a_z * z_err + math.sqrt(1.0 - a_z * a_z) * rng.normal(0.0, noise.z_residual_std)
            e_world = est.pos[0].copy()
            if noise.z_source == "filtered":
                e_world[2] = pos[k, 2] + z_err
            points = lidar.point_cloud(pos[k], float(yaw[k]), key=key, counter=k) + mount
            t_odom = home[:3, :3] @ pos[k] + home[:3, 3]
            e_odom = home[:3, :3] @ e_world + home[:3, 3]
            truth: Pose4 = (float(t_odom[0]), float(t_odom[1]), float(t_odom[2]), float(yaw[k] - uav.home.yaw))
            pose: Pose4 = (float(e_odom[0]), float(e_odom[1]), float(e_odom[2]), float(est.yaw[0] - uav.home.yaw))
            yield FlightScan(uav.id, seq, pose, points, truth, k * dt)
            seq += 1
            if camera is not None and every and k % every == 0:
                image = camera.render(pos[k : k + 1], yaw[k : k + 1], depth_key, np.array([k + 1], np.uint64))[0]
                cloud = depth_points(image, depth)
                if len(cloud):
                    yield FlightScan(uav.id, seq, pose, cloud, truth, k * dt, SENSOR_DEPTH)
                    seq += 1


def simulate_map(
    scenario: Scenario,
    seed: int,
    points_per_uav: int | None = 100_000,
    voxel_size: float = 0.03,
    pose_noise: ScanPoseNoise | None = None,
    scan_spacing: float = 0.3,
) -> SimulatedMap:
    """Fly, ingest, and return each UAV's cloud (randomly thinned to ``points_per_uav``).

    With ``points_per_uav=None`` the voxel clouds are returned whole.
    """
    builder = MapBuilder(config=IngestConfig(voxel_size=voxel_size, min_range=0.0, max_range=1e3))
    counts: dict[str, int] = {}
    for s in fly(scenario, seed, pose_noise, scan_spacing):
        builder.add_scan(s.uav_id, s.seq, s.pose, s.points)
        counts[s.uav_id] = counts.get(s.uav_id, 0) + 1
    rng = np.random.default_rng(seed + 1_000_003)
    clouds, views = {}, {}
    for u in scenario.uavs:
        c, v = builder.cloud_and_views(u.id)
        if points_per_uav is not None and c.shape[0] > points_per_uav:
            keep = rng.choice(c.shape[0], points_per_uav, replace=False)
            c, v = c[keep], v[keep]
        clouds[u.id], views[u.id] = c, v
    truth = {u.id: pose_to_matrix((*u.home.position, u.home.yaw)) for u in scenario.uavs}
    return SimulatedMap(scenario, clouds, truth, counts, views)


def symmetric_hall(side: float = 10.0, pillars: bool = True) -> Scenario:
    """A square hall with four-fold rotational symmetry (walls and, optionally, pillars).

    Every 90-degree turn about the centre maps it onto itself, so a registration seeded 90
    degrees off converges to a perfect but wrong fit: the case the merge must refuse. Two
    UAVs start at opposite corners, facing each other.
    """
    h, t, z = side, 0.1, 2.4
    boxes = [
        {"id": "wall_s", "kind": "wall", "min": [-t, -t, 0], "max": [h + t, 0.0, z]},
        {"id": "wall_n", "kind": "wall", "min": [-t, h, 0], "max": [h + t, h + t, z]},
        {"id": "wall_w", "kind": "wall", "min": [-t, 0.0, 0], "max": [0.0, h, z]},
        {"id": "wall_e", "kind": "wall", "min": [h, 0.0, 0], "max": [h + t, h, z]},
    ]
    if pillars:
        for i, (cx, cy) in enumerate([(0.3, 0.3), (0.7, 0.3), (0.7, 0.7), (0.3, 0.7)]):
            x, y = cx * h, cy * h
            boxes.append(
                {"id": f"pillar{i}", "kind": "obstacle", "min": [x - 0.3, y - 0.3, 0], "max": [x + 0.3, y + 0.3, z]}
            )
    q = [0.2 * h, 0.5 * h, 0.8 * h]
    nodes = [{"id": f"N{i}{j}", "position": [q[i], q[j], 1.0], "kind": "task"} for i in range(3) for j in range(3)]
    nodes += [
        {"id": "HA", "position": [0.15 * h, 0.15 * h, 1.0], "kind": "home"},
        {"id": "HB", "position": [0.85 * h, 0.85 * h, 1.0], "kind": "home"},
    ]
    data = {
        "name": "symmetric-hall",
        "description": "Square hall with four-fold symmetry, for registration ambiguity tests.",
        "arena": {"min": [-0.5, -0.5, 0.0], "max": [h + 0.5, h + 0.5, 3.0], "boxes": boxes},
        "uavs": [
            {"id": "uav1", "home": {"position": [0.15 * h, 0.15 * h, 0.0], "yaw": math.pi / 4}, "home_node": "HA"},
            {"id": "uav2", "home": {"position": [0.85 * h, 0.85 * h, 0.0], "yaw": -3 * math.pi / 4}, "home_node": "HB"},
        ],
        "graph": {"nodes": nodes},
        "missions": [{"type": "mapping", "id": "mapping"}],
    }
    return parse_scenario(data, "symmetric-hall")
