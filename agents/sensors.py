"""Where the onboard loop gets its perception: one interface, filled by a driver or the simulator.

On a real airframe the companion computer reads its forward depth camera (RealSense), its
planar and 3-D LiDARs, a downward range camera, the IMU and the LiDAR-SLAM odometry from
their drivers (ROS 2 topics, librealsense). In simulation the SITL vehicle publishes the
same quantities on a local channel. :class:`SensorSource` is the seam between the two: the
loop only ever sees :class:`SensorFrame` objects in SI units and the conventions of
:mod:`coopsar.guidance_io`, whoever produced them.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from coopsar.guidance_io import SCAN_SECTORS

F32 = NDArray[np.float32]


@dataclass(frozen=True)
class SensorFrame:
    """One synchronised set of sensor readings.

    Attributes:
        t: sensor clock (the vehicle's time), seconds.
        slam_pose: LiDAR-SLAM odometry ``(x, y, z, yaw)`` in the world frame (its z drifts,
            which is why the loop takes altitude from the altitude filter instead).
        depth: forward depth image ``(H, W)`` in metres; ``nan`` = invalid pixel,
            ``inf`` = nothing in range.
        scan: ``(72,)`` planar LiDAR, minimum range per 5-degree sector in metres (``inf``
            = no return), sector ``s`` centred on bearing ``5 s`` degrees CCW from forward.
        down_depth: downward range image ``(h, w)`` in metres (``nan`` = invalid), the
            altitude filter's input.
        imu_vz: IMU vertical velocity, m/s up.
        roll, pitch: attitude, radians.
        cloud: 3-D LiDAR points ``(K, 3)`` in the body frame (FLU), or ``None`` when this
            frame carries no new sweep.
    """

    t: float
    slam_pose: tuple[float, float, float, float]
    depth: F32
    scan: NDArray[np.float64]
    down_depth: F32
    imu_vz: float
    roll: float = 0.0
    pitch: float = 0.0
    cloud: F32 | None = None

    def __post_init__(self) -> None:
        if np.shape(self.scan) != (SCAN_SECTORS,):
            raise ValueError(f"scan must have shape ({SCAN_SECTORS},), got {np.shape(self.scan)}")
        if np.ndim(self.depth) != 2:
            raise ValueError(f"depth must be an (H, W) image, got shape {np.shape(self.depth)}")
        if self.cloud is not None and (np.ndim(self.cloud) != 2 or np.shape(self.cloud)[1] != 3):
            raise ValueError(f"cloud must be (K, 3), got shape {np.shape(self.cloud)}")
        if not all(math.isfinite(v) for v in (self.t, *self.slam_pose)):
            raise ValueError(f"non-finite time or pose: t={self.t} pose={self.slam_pose}")

    @property
    def floor_range(self) -> float:
        """Median valid downward range, metres (``nan`` when the downward camera sees nothing)."""
        d = np.asarray(self.down_depth, dtype=np.float64)
        d = d[np.isfinite(d)]
        return float(np.median(d)) if d.size else float("nan")


class SensorSource(Protocol):
    """A producer of sensor frames (a driver bundle or the simulator channel)."""

    def read(self, timeout_s: float) -> SensorFrame | None:
        """The newest frame not returned before, waiting up to ``timeout_s``; ``None`` if none came."""
        ...

    def close(self) -> None: ...


def resize_depth(depth: F32, shape: tuple[int, int]) -> F32:
    """Resample a depth image to ``shape`` (H, W) by nearest pixel, keeping ``nan``/``inf`` semantics.

    The policy was trained at a fixed, small resolution; a camera driver delivers its own.
    Nearest-pixel sampling (not averaging) keeps invalid pixels invalid instead of blending
    them into plausible-looking ranges.
    """
    d = np.asarray(depth, dtype=np.float32)
    h, w = shape
    if d.shape == (h, w):
        return d
    rows = ((np.arange(h) + 0.5) * d.shape[0] / h).astype(np.int64)
    cols = ((np.arange(w) + 0.5) * d.shape[1] / w).astype(np.int64)
    return d[np.ix_(rows, cols)]


class SimSensorSource:
    """The simulation adapter: reads the SITL vehicle's sensor channel (:mod:`sim.channel`).

    The vehicle publishes each sensor tick as topics ``slam`` (``pose`` = x, y, z, yaw),
    ``imu`` (``vz``, ``attitude`` = roll, pitch, yaw), ``depth`` (``depth``), ``scan``
    (``ranges``, 72 sectors), ``down`` (``depth``) and, at the LiDAR rate, ``cloud``
    (``points``, body frame), closed by a ``tick``. Ground-truth messages (the channel's
    truth flag) are evaluation data and are never read here.

    Args:
        address: ``host:port`` of the vehicle's channel.
        connect_timeout_s: how long to keep trying to connect.

    Raises:
        ConnectionError: no channel answered in time. ValueError: a malformed address.
    """

    def __init__(self, address: str, connect_timeout_s: float = 10.0) -> None:
        from sim.channel import SensorSubscriber

        self.address = address
        self._sub = SensorSubscriber(address, connect_timeout_s=connect_timeout_s)
        self._last_seq: int | None = None
        self._imu: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.frames = 0
        self.incomplete = 0

    @property
    def connected(self) -> bool:
        return self._sub.connected

    def read(self, timeout_s: float) -> SensorFrame | None:
        """The newest complete tick as a :class:`SensorFrame` (``None`` if none arrived in time).

        A tick missing a topic (the first one after connecting usually is) is skipped.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            frame = self._read_once(max(0.0, deadline - time.monotonic()))
            if frame is not None or time.monotonic() >= deadline:
                return frame

    def _read_once(self, timeout_s: float) -> SensorFrame | None:
        bundle = self._sub.read_bundle(timeout_s, latest=True)
        if bundle is None or bundle.seq == self._last_seq:
            return None
        msgs = {k: m for k, m in bundle.messages.items() if not m.is_truth}
        imu = msgs.get("imu")
        if imu is not None:
            att = np.asarray(imu.arrays.get("attitude", np.zeros(3)), dtype=np.float64).ravel()
            self._imu = (float(np.asarray(imu.arrays["vz"]).ravel()[0]), float(att[0]), float(att[1]))
        try:
            pose = np.asarray(msgs["slam"].arrays["pose"], dtype=np.float64).ravel()
            depth = msgs["depth"].arrays["depth"]
            scan = np.asarray(msgs["scan"].arrays["ranges"], dtype=np.float64).ravel()
            down = msgs["down"].arrays["depth"]
        except KeyError:
            self.incomplete += 1
            return None
        cloud = msgs["cloud"].arrays["points"] if "cloud" in msgs else None
        self._last_seq = bundle.seq
        self.frames += 1
        vz, roll, pitch = self._imu
        return SensorFrame(
            t=float(bundle.stamp),
            slam_pose=(float(pose[0]), float(pose[1]), float(pose[2]), float(pose[3])),
            depth=np.asarray(depth, dtype=np.float32),
            scan=scan,
            down_depth=np.asarray(down, dtype=np.float32),
            imu_vz=vz,
            roll=roll,
            pitch=pitch,
            cloud=None if cloud is None else np.asarray(cloud, dtype=np.float32),
        )

    def close(self) -> None:
        self._sub.close()
