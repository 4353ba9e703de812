"""The SITL vehicle's sensor suite: every onboard sensor of one airframe, one call per tick.

Forward depth, planar scan and 3-D LiDAR come from this package (:mod:`sim.sensors.depth`,
:mod:`sim.sensors.scan`, :mod:`sim.sensors.lidar3d`); the downward depth camera, the IMU and
the LiDAR-SLAM odometry are the altitude models (:mod:`sim.sensors.downward`,
:mod:`sim.sensors.imu`, :mod:`sim.sensors.odometry`). All draw their noise from one seeded
generator, so a seed reproduces a flight.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from sim.dynamics import Quadrotor
from sim.scene import SimScene
from sim.sensors.depth import DepthCamera, DepthCameraParams
from sim.sensors.downward import DownwardCamera, DownwardCameraParams
from sim.sensors.imu import Imu, ImuParams
from sim.sensors.lidar3d import Lidar3D, Lidar3DParams
from sim.sensors.odometry import SlamOdometry, SlamOdometryParams, feature_poorness
from sim.sensors.scan import PlanarScanner, PlanarScanParams

F64 = NDArray[np.float64]
F32 = NDArray[np.float32]


@dataclass(frozen=True)
class SuiteParams:
    """Which sensors and how.

    Attributes:
        depth: forward depth camera (default 64 x 48: the agent resizes to its policy input).
        scan: planar LiDAR.
        lidar: 3-D LiDAR.
        downward: downward depth camera.
        imu: IMU error model.
        slam: SLAM odometry error model.
    """

    depth: DepthCameraParams = field(default_factory=lambda: DepthCameraParams(width=64, height=48))
    scan: PlanarScanParams = field(default_factory=lambda: PlanarScanParams(rays_per_sector=4))
    lidar: Lidar3DParams = field(default_factory=Lidar3DParams)
    downward: DownwardCameraParams = field(default_factory=DownwardCameraParams)
    imu: ImuParams = field(default_factory=ImuParams)
    slam: SlamOdometryParams = field(default_factory=SlamOdometryParams)


@dataclass
class SlamState:
    """The latest odometry output and the truth it was made from."""

    pos: F64
    yaw: float
    true_pos: F64
    true_yaw: float


class SensorSuite:
    """All sensors of one vehicle.

    Args:
        scene: the geometry.
        params: sensor parameters.
        seed: seed of every noise draw.
    """

    def __init__(self, scene: SimScene, params: SuiteParams | None = None, seed: int = 0) -> None:
        self.scene = scene
        self.params = p = params or SuiteParams()
        self.rng = np.random.default_rng(seed)
        self.key = np.array([self.rng.integers(0, 2**63 - 1)], dtype=np.uint64)
        self.counter = np.zeros(1, np.uint64)
        self.depth = DepthCamera(scene, p.depth)
        self.scanner = PlanarScanner(scene, p.scan)
        self.lidar = Lidar3D(scene, p.lidar)
        self.downward = DownwardCamera(p.downward)
        self.imu = Imu(p.imu, self.rng, 1)
        self.odometry = SlamOdometry(p.slam, self.rng, 1)
        self.slam: SlamState | None = None

    def attitude(self, q: Quadrotor) -> F64:
        """``(1, 3)`` true roll, pitch, yaw."""
        roll, pitch = q.attitude()
        return np.array([[roll[0], pitch[0], q.yaw[0]]])

    def step_slam(self, q: Quadrotor, dt: float) -> SlamState:
        """Advance the odometry by ``dt`` and return its pose."""
        poor = feature_poorness(q.pos, self.scene.boxes, self.params.slam, self.scene.ground_z)
        est = self.odometry.step(q.pos, q.yaw, dt, poor)
        self.slam = SlamState(est.pos[0].copy(), float(est.yaw[0]), q.pos[0].copy(), float(q.yaw[0]))
        return self.slam

    def step_imu(self, q: Quadrotor, dt: float) -> tuple[float, F64]:
        """One IMU sample: vertical velocity (m/s, up) and attitude ``(3,)``."""
        r = self.imu.step(q.vel, self.attitude(q), dt)
        return float(r.vz[0]), r.attitude[0].copy()

    def forward_depth(self, q: Quadrotor) -> F32:
        self.counter += np.uint64(1)
        return self.depth.render(q.pos, q.yaw, self.key, self.counter)[0]

    def planar_scan(self, q: Quadrotor) -> F64:
        return self.scanner.scan(q.pos, q.yaw, self.key, self.counter)[0].copy()

    def down_depth(self, q: Quadrotor) -> F32:
        return self.downward.render(
            q.pos, q.yaw, self.scene.boxes, self.rng, self.attitude(q)[:, :2], self.scene.ground_z
        )[0]

    def cloud(self, q: Quadrotor) -> F32:
        return self.lidar.point_cloud(q.pos[0], float(q.yaw[0]), int(self.key[0]), int(self.counter[0]))
