"""Flight-controller IMU outputs: vertical velocity and attitude, with their errors.

What the onboard altitude filter reads from the autopilot is not raw accelerometer data
but the flight controller's estimator output (PX4 EKF2 / ArduPilot EKF3): the vertical
velocity of the vehicle (here in the world frame, z up; MAVLink reports it in NED, z down)
and the attitude. Its errors are modelled as

* ``vz = vz_true + b(t) + n``: white noise ``n`` (vibration and barometer noise entering
  the estimator) plus a bias ``b`` that starts at a per-flight offset and wanders as a
  random walk (barometer drift from prop wash, temperature, accelerometer bias
  instability leaking through the estimator);
* attitude = truth + a first-order Gauss-Markov error per axis (slow estimator error, not
  white: consecutive samples are correlated with time constant ``attitude_tau``).

Attitude convention (the simulator's, see :meth:`sim.dynamics.Quadrotor.attitude`):
``(roll, pitch, yaw)`` in radians; roll positive right wing down, pitch positive nose up,
yaw counter-clockwise from world +x. :func:`body_to_world` gives the matching rotation of
body FLU (forward, left, up) vectors into the world frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

F64 = NDArray[np.float64]


def body_to_world(attitude: ArrayLike) -> F64:
    """Rotation matrices ``(N, 3, 3)`` taking body FLU vectors to the world frame.

    ``R = Rz(yaw) @ Ry(-pitch) @ Rx(roll)``: roll about the forward axis (positive lowers
    the right wing), pitch positive nose up (a negative rotation about the FLU y axis,
    which points left), then yaw about world z.

    Args:
        attitude: ``(N, 3)`` or ``(3,)`` roll, pitch, yaw in radians.
    """
    a = np.atleast_2d(np.asarray(attitude, dtype=np.float64))
    if a.shape[-1] != 3:
        raise ValueError(f"attitude must be (N, 3) roll, pitch, yaw; got shape {np.shape(attitude)}")
    cr, sr = np.cos(a[:, 0]), np.sin(a[:, 0])
    cp, sp = np.cos(-a[:, 1]), np.sin(-a[:, 1])
    cy, sy = np.cos(a[:, 2]), np.sin(a[:, 2])
    r = np.empty((a.shape[0], 3, 3))
    r[:, 0, 0] = cy * cp
    r[:, 0, 1] = cy * sp * sr - sy * cr
    r[:, 0, 2] = cy * sp * cr + sy * sr
    r[:, 1, 0] = sy * cp
    r[:, 1, 1] = sy * sp * sr + cy * cr
    r[:, 1, 2] = sy * sp * cr - cy * sr
    r[:, 2, 0] = -sp
    r[:, 2, 1] = cp * sr
    r[:, 2, 2] = cp * cr
    return r


@dataclass(frozen=True)
class ImuParams:
    """Error model of the flight controller's vertical velocity and attitude.

    The figures are those of a Pixhawk-class autopilot (ICM-42688-P / ICM-20689 IMUs,
    MS5611 / BMP388 barometer) running PX4 EKF2 indoors:

    Attributes:
        vz_noise_std: white noise on each vertical-velocity sample, m/s. EKF2's vertical
            velocity on a hovering multirotor scatters by a few cm/s (the accelerometer's
            ~70 ug/sqrt(Hz) noise density is negligible; vibration and the barometer's
            ~0.1 m RMS altitude noise fused through the filter dominate): 0.03 m/s.
        vz_bias_init_std: standard deviation of the per-flight vertical-velocity bias at
            start, m/s. Barometric altitude indoors drifts by decimetres over minutes (prop
            wash, door drafts, temperature), i.e. a vertical-velocity bias of ~1-3 cm/s
            once the EKF has absorbed it: 0.02 m/s.
        vz_bias_walk: random-walk intensity of that bias, m/s per sqrt(s) (~5 mm/s change
            per minute-scale: 0.0007 m/s/sqrt(s) gives ~5 mm/s after 60 s).
        attitude_std: steady-state standard deviation of the roll and pitch error, rad
            (EKF2 tilt error on a well-calibrated vehicle ~0.1-0.3 deg: 0.2 deg).
        yaw_std: steady-state standard deviation of the yaw error, rad (magnetometer
            yaw indoors is poor, ~1-2 deg; SLAM provides the yaw the agent uses: 1.5 deg).
        attitude_tau: correlation time of the attitude errors, s (estimator time scale: 5 s).
    """

    vz_noise_std: float = 0.03
    vz_bias_init_std: float = 0.02
    vz_bias_walk: float = 0.0007
    attitude_std: float = math.radians(0.2)
    yaw_std: float = math.radians(1.5)
    attitude_tau: float = 5.0

    def __post_init__(self) -> None:
        for name in ("vz_noise_std", "vz_bias_init_std", "vz_bias_walk", "attitude_std", "yaw_std"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"ImuParams.{name} must be >= 0, got {getattr(self, name)}")
        if not self.attitude_tau > 0.0:
            raise ValueError(f"ImuParams.attitude_tau must be > 0, got {self.attitude_tau}")


class ImuReading(NamedTuple):
    """One batched IMU sample.

    Attributes:
        vz: ``(N,)`` measured vertical velocity, m/s, world frame z up.
        attitude: ``(N, 3)`` measured roll, pitch, yaw, rad.
    """

    vz: F64
    attitude: F64


class Imu:
    """Vertical velocity and attitude of ``n`` flight controllers, stepped together.

    Args:
        params: error model.
        rng: random source (all draws come from it, so a seed reproduces a flight).
        n: number of vehicles.
    """

    def __init__(self, params: ImuParams | None, rng: np.random.Generator, n: int) -> None:
        if n < 1:
            raise ValueError(f"need at least one IMU, got n={n}")
        self.params = params or ImuParams()
        self.rng = rng
        self.n = n
        p = self.params
        self.bias: F64 = rng.normal(0.0, p.vz_bias_init_std, n) if p.vz_bias_init_std > 0 else np.zeros(n)
        std = np.array([p.attitude_std, p.attitude_std, p.yaw_std])
        self.attitude_error: F64 = rng.normal(size=(n, 3)) * std

    def step(self, true_vel: ArrayLike, true_attitude: ArrayLike, dt: float) -> ImuReading:
        """Advance the error processes by ``dt`` and return this sample.

        Args:
            true_vel: ``(N, 3)`` true world velocity, m/s (only z is used).
            true_attitude: ``(N, 3)`` true roll, pitch, yaw, rad.
            dt: time since the previous sample, s (> 0).
        """
        if not dt > 0.0:
            raise ValueError(f"dt must be > 0, got {dt}")
        v = np.asarray(true_vel, dtype=np.float64)
        att = np.asarray(true_attitude, dtype=np.float64)
        if v.shape != (self.n, 3):
            raise ValueError(f"true_vel must have shape ({self.n}, 3), got {v.shape}")
        if att.shape != (self.n, 3):
            raise ValueError(f"true_attitude must have shape ({self.n}, 3), got {att.shape}")
        p = self.params
        rng = self.rng
        self.bias = self.bias + p.vz_bias_walk * math.sqrt(dt) * rng.standard_normal(self.n)
        vz = v[:, 2] + self.bias + p.vz_noise_std * rng.standard_normal(self.n)
        phi = math.exp(-dt / p.attitude_tau)
        std = np.array([p.attitude_std, p.attitude_std, p.yaw_std])
        self.attitude_error = phi * self.attitude_error + math.sqrt(1.0 - phi * phi) * std * rng.standard_normal(
            (self.n, 3)
        )
        measured = att + self.attitude_error
        measured[:, 2] = (measured[:, 2] + math.pi) % (2.0 * math.pi) - math.pi
        return ImuReading(vz, measured)
