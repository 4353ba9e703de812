"""A one-platform world and a flight driver feeding simulated sensors to the altitude filter."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from agents.altitude import AltitudeEstimate, AltitudeFilter
from coopsar.geometry import Boxes, floor_height
from sim.sensors.downward import DownwardCamera, DownwardCameraParams
from sim.sensors.imu import Imu, ImuParams

DT = 1.0 / 30.0
#: The D455 decimated by 8: a quarter of the eval's pixels keeps these tests fast.
CAMERA = DownwardCameraParams(width=106, height=60)
#: A 1 m platform whose edge is the plane x = 2 (the sapience platform height).
PLATFORM = Boxes(np.array([[2.0, -5.0, 0.0]]), np.array([[10.0, 5.0, 1.0]]), np.array([True]), ("platform",))


@dataclass
class Flown:
    t: np.ndarray
    pos: np.ndarray
    floor: np.ndarray
    est: list[AltitudeEstimate]

    @property
    def z(self) -> np.ndarray:
        return np.array([e.z for e in self.est])

    @property
    def err(self) -> np.ndarray:
        """``|z - truth|`` per frame, 0 before the filter has initialised (a mid-air start)."""
        init = np.array([e.initialised for e in self.est])
        return np.where(init, np.abs(self.z - self.pos[:, 2]), 0.0)

    def level_frames(self) -> list[int]:
        return [k for k, e in enumerate(self.est) if e.level_change]

    def true_step_frames(self) -> list[int]:
        return (np.flatnonzero(np.abs(np.diff(self.floor)) > 0.3) + 1).tolist()


def path(*pieces: tuple[float, float, float, float]) -> np.ndarray:
    """Positions at 30 Hz through ``(x, y, z, speed)`` waypoints, straight lines at constant speed
    (``speed = 0`` with a repeated point hovers for ``y`` ... use :func:`hover`)."""
    pts = [np.array(pieces[0][:3])]
    for x, y, z, speed in pieces[1:]:
        a, b = pts[-1], np.array([x, y, z])
        n = max(1, round(np.linalg.norm(b - a) / speed / DT))
        pts += [a + (b - a) * (i / n) for i in range(1, n + 1)]
    return np.array(pts)


def hover(p: np.ndarray, seconds: float) -> np.ndarray:
    return np.repeat(np.asarray(p)[None, :], round(seconds / DT), axis=0)


def fly(
    positions: np.ndarray,
    filt: AltitudeFilter,
    seed: int = 0,
    imu: Imu | None = None,
    blind: np.ndarray | None = None,
    boxes: Boxes = PLATFORM,
    camera: DownwardCameraParams | None = None,
    skip: np.ndarray | None = None,
) -> Flown:
    """Fly ``positions`` (level attitude) and feed every frame to ``filt``.

    ``blind`` marks frames whose depth image is all ``nan``. ``skip`` marks frames the
    consumer never sees (a late control tick): the IMU still samples them, and the next
    frame fed carries their integrated displacement (``imu_dz``), as
    :class:`agents.sensors.SimSensorSource` gives it. ``Flown`` then lists the fed frames only.
    """
    rng = np.random.default_rng(seed)
    cam = DownwardCamera(camera or CAMERA)
    imu = imu or Imu(ImuParams(), np.random.default_rng(seed + 1), 1)
    vel = np.gradient(positions, DT, axis=0)
    est, fed = [], []
    dz, vz_prev = None if skip is None else 0.0, None
    for k, p in enumerate(positions):
        depth = cam.render(p[None, :], np.zeros(1), boxes, rng)[0]
        if blind is not None and blind[k]:
            depth[:] = np.nan
        vz = float(imu.step(vel[k][None, :], np.zeros((1, 3)), DT).vz[0])
        if dz is not None and vz_prev is not None:
            dz += 0.5 * (vz_prev + vz) * DT
        vz_prev = vz
        if skip is not None and skip[k]:
            continue
        first = not fed
        est.append(filt.update(depth, vz, k * DT, (0.0, 0.0), imu_dz=None if dz is None or first else dz))
        fed.append(k)
        dz = None if dz is None else 0.0
    pos = positions[fed]
    return Flown(np.array(fed) * DT, pos, floor_height(pos[:, :2], boxes), est)


@pytest.fixture
def filt() -> AltitudeFilter:
    return AltitudeFilter(home_floor_z=0.0)
