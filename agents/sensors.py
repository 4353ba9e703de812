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
from typing import Any, Protocol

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
        imu_dz: vertical displacement integrated from every IMU sample since the previous
            frame the source returned, metres up (``None``: unknown, the altitude filter then
            predicts with ``imu_vz`` times the frame interval). A reader that fell behind
            skips frames but not their motion: without it, a 1 s stall of the agent during a
            climb left the altitude estimate 1.2 m low, and the UAV climbed into the ceiling.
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
    imu_dz: float | None = None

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


#: Topics every frame needs (the first tick after connecting usually lacks some).
_FRAME_TOPICS = ("slam", "depth", "scan", "down")


def _complete(bundle: Any) -> bool:
    """Whether a tick carries every topic a frame needs (ground truth does not count)."""
    return all(t in bundle.messages and not bundle.messages[t].is_truth for t in _FRAME_TOPICS)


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
        self._imu_t: float | None = None
        self._dz = 0.0  # integrated since the last frame returned
        self.frames = 0
        self.incomplete = 0
        self.skipped = 0  # complete ticks passed over because a newer one was waiting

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
        bundles = [b for b in self._sub.read_bundles(timeout_s) if b.seq != self._last_seq]
        complete = [i for i, b in enumerate(bundles) if _complete(b)]
        self.incomplete += len(bundles) - len(complete)
        last = complete[-1] if complete else len(bundles) - 1
        for b in bundles[: last + 1]:
            self._integrate_imu(b)
        frame = self._frame(bundles[last]) if complete else None
        for b in bundles[last + 1 :]:  # incomplete ticks after the frame: their motion is the next frame's
            self._integrate_imu(b)
        self.skipped += max(len(complete) - 1, 0)
        return frame

    def _integrate_imu(self, bundle: Any) -> None:
        """Add one tick's IMU sample to the displacement since the last frame (trapezoidal)."""
        imu = bundle.messages.get("imu")
        if imu is None or imu.is_truth:
            return
        att = np.asarray(imu.arrays.get("attitude", np.zeros(3)), dtype=np.float64).ravel()
        vz = float(np.asarray(imu.arrays["vz"]).ravel()[0])
        t = float(bundle.stamp)
        if self._imu_t is not None and t > self._imu_t:
            self._dz += 0.5 * (self._imu[0] + vz) * (t - self._imu_t)
        self._imu, self._imu_t = (vz, float(att[0]), float(att[1])), t

    def _frame(self, bundle: Any) -> SensorFrame:
        """The frame of one complete tick (every topic of :data:`_FRAME_TOPICS` present)."""
        msgs = {k: m for k, m in bundle.messages.items() if not m.is_truth}
        pose = np.asarray(msgs["slam"].arrays["pose"], dtype=np.float64).ravel()
        depth = msgs["depth"].arrays["depth"]
        scan = np.asarray(msgs["scan"].arrays["ranges"], dtype=np.float64).ravel()
        down = msgs["down"].arrays["depth"]
        cloud = msgs["cloud"].arrays["points"] if "cloud" in msgs else None
        first = self._last_seq is None
        self._last_seq = bundle.seq
        self.frames += 1
        vz, roll, pitch = self._imu
        dz, self._dz = self._dz, 0.0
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
            imu_dz=None if first else dz,
        )

    def close(self) -> None:
        self._sub.close()
