"""What the onboard loop knows between ticks: the phase, the pose estimate, the job and the landing.

Shared by the dispatcher (:mod:`agents.loop.onboard`), the phases (:mod:`agents.loop.phases`)
and the failsafe (:mod:`agents.loop.failsafe`); none of these types does any I/O.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import Any, Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from agents.path import PathFollower


class Phase(StrEnum):
    """What the UAV is doing."""

    GROUND = "ground"
    TAKEOFF = "takeoff"
    FLY = "fly"
    HOVER = "hover"
    LANDING = "landing"
    LANDED = "landed"


class Policy(Protocol):
    def act(self, depth: NDArray, scan: NDArray, state: NDArray) -> NDArray[np.float64]: ...


class AltitudeEstimator(Protocol):
    """The altitude filter's interface (:class:`agents.altitude.AltitudeFilter`).

    ``update`` takes the downward depth image, the IMU vertical velocity (up), the sample
    time and ``(roll, pitch)``, and returns an estimate with the world ``z`` and the
    ``floor_z`` under the vehicle (or a bare float z).
    """

    def update(
        self,
        depth_m: Any,
        imu_vz: float,
        t: float,
        attitude: tuple[float, float] | None = None,
        imu_dz: float | None = None,
    ) -> Any: ...


@dataclass
class Job:
    """The current assignment (or return path) being flown."""

    assignment_id: int
    kind: str
    task: str | None
    follower: PathFollower
    on_arrival: str
    land_duration_s: float = 0.0
    landing_height: float | None = None
    start_at: float = 0.0
    arrived: bool = False
    start_position: NDArray[np.float64] | None = None


@dataclass
class Landing:
    """A landing in progress and what follows it."""

    surface_z: float | None
    duration_s: float | None
    then: Literal["takeoff", "stay"]
    assignment_id: int | None
    node: str | None
    speed: float = 0.3
    touchdown_t: float | None = None


@dataclass
class Estimate:
    """The loop's pose estimate (world ENU)."""

    position: NDArray[np.float64]
    yaw: float
    floor_z: float
    t: float
