"""Drift-free global z from downward depth and IMU vertical velocity (the paper's altitude fix).

One :meth:`AltitudeFilter.update` per depth frame does, in order:

1. **Prediction.** ``z_pred = z + (vz_imu - b) dt`` with the estimated IMU bias ``b``
   (``z + dz_imu - b dt`` when the caller gives the displacement integrated from every IMU
   sample since the last frame: after skipped frames ``vz_imu dt`` misses the motion).
2. **Five-patch height** ``h`` (:mod:`agents.altitude.patches`), the predicted height
   ``h_pred = z_pred + camera_height - floor`` steering its hysteresis.
3. **Level-change detection.** The paper compares the IMU vertical velocity with the one
   derived from successive depth measurements. Their deviation integrated over the frame
   is the height change the IMU does not explain, ``r = h - h_pred``: over a flat floor it
   is noise (millimetres, whatever the climb rate), when the floor under the camera steps
   it is the step. ``|r| > step_threshold`` is a level change: the floor offset becomes
   ``z_pred + camera_height - h``, snapped to a floor level seen before when within
   ``snap_tolerance`` (so returning to the take-off floor restores exactly its offset, and
   the small error a first visit carried does not accumulate), otherwise a new level.
4. **Complementary filter** with bias estimation. The depth-derived global z
   ``z_meas = floor + h - camera_height`` corrects the prediction through a second-order
   loop, ``z += k1 dt e`` and ``b -= k2 dt e`` with ``e = z_meas - z_pred``,
   ``k1 = 2 zeta w``, ``k2 = w^2`` (the z gain capped at 1; the bias learnt only from
   frames at most ``bias_max_dt`` apart, see :class:`AltitudeFilterParams`). A first-order
   complementary filter (no ``b``) would sit ``bias * time_constant`` off the truth and
   leak that error into every floor offset it sets; the integral term estimates the bias
   instead, so the steady error is zero.
5. **Coasting.** With no valid patch (below the camera's minimum depth at take-off and
   landing, a dropped frame, a hole-filled view) the filter integrates the bias-corrected
   IMU velocity and says so (``coasting``, ``coast_time``).

Guards: a change back to the level just left within ``reversal_window`` must persist for
``reversal_confirm_frames`` (unconfirmed frames are not fused), and without ``initial_z``
the first ``init_frames`` valid heights must agree before they set z.

The patch kernel is one numba call over the five patches (~850 pixels at 212 x 120), the
rest scalar Python: tens of microseconds per sample (the first call compiles the kernel,
cached on disk afterwards).
It is the onboard loop's z source; keep :meth:`AltitudeFilter.update` and
:class:`AltitudeEstimate` stable.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from agents.altitude.patches import FivePatchEstimator, down_in_camera


@dataclass(frozen=True)
class AltitudeFilterParams:
    """Parameters of :class:`AltitudeFilter` (SI units).

    Attributes:
        step_threshold: unexplained height change that is a level change, m. Must sit well
            above the five-patch height noise (~5 mm at 2 m for a D455) and below the
            smallest floor step to track (0.3 m); floor relief smaller than this is read as
            height above the floor.
        snap_tolerance: a new floor offset within this of a known level is that level, m
            (< ``step_threshold``).
        correction_freq: natural frequency ``w`` of the depth-correction loop, rad/s.
        damping: damping ratio ``zeta`` of that loop.
        max_bias: bound on the estimated IMU vertical-velocity bias, m/s.
        camera_height: height of the camera above the vehicle's position reference
            (the point whose z is estimated), m.
        hfov_deg: depth camera field of view along image columns, degrees (D455: 87).
        vfov_deg: depth camera field of view along image rows, degrees (D455: 58).
        patch_fraction: patch side as a fraction of the image side.
        min_valid_fraction: a patch needs at least this fraction of valid pixels.
        support_fraction: a patch straddling an edge keeps the predicted level while at
            least this fraction of its valid pixels support it (hysteresis against flicker).
        max_levels: floor levels remembered for snapping (oldest forgotten first, never
            the take-off floor).
        min_support_fraction: a patch value supported by fewer of its pixels (within
            ``step_threshold``) is ambiguous and ignored for the frame.
        reversal_window: a level change back to the level left less than this long ago, s,
            must be confirmed ...
        reversal_confirm_frames: ... by this many consecutive frames (the frames before
            confirmation are not fused). A noisy patch near an edge can show the old level
            for a frame after a crossing; a real turn-back over the edge persists.
        init_frames: without ``initial_z``, the first this many consecutive valid heights
            must agree (within ``step_threshold``) before they set z (a lone garbage frame at
            take-off, below the camera's minimum depth, must not).
        estimate_bias: estimate the IMU bias (second-order loop). ``False`` gives the
            first-order complementary filter (time constant ``1 / (2 zeta w)``), kept for
            the evaluation's ablation.
        rest_height: height of the position reference above the floor while the vehicle
            stands on it, m (:meth:`AltitudeFilter.rest`).
        bias_max_dt: a frame further than this after the previous one corrects z but does
            not update the bias, s. The integral gain ``k2 dt`` is only a small correction
            for frame intervals well under the loop's time constant; after a late control
            tick (1 to 2 s under CPU starvation) it moved the bias by up to 5x the error per
            frame, swung it to ``max_bias``, and the next gap's ``bias * dt`` then read as a
            change of floor level (the full-loop demo's UAV climbed into the ceiling).
    """

    step_threshold: float = 0.15
    snap_tolerance: float = 0.08
    correction_freq: float = 2.0
    damping: float = 1.0
    max_bias: float = 0.3
    camera_height: float = 0.0
    hfov_deg: float = 87.0
    vfov_deg: float = 58.0
    patch_fraction: float = 0.08
    min_valid_fraction: float = 0.2
    support_fraction: float = 0.47
    min_support_fraction: float = 0.25
    reversal_window: float = 0.5
    reversal_confirm_frames: int = 3
    max_levels: int = 32
    init_frames: int = 3
    estimate_bias: bool = True
    rest_height: float = 0.0
    bias_max_dt: float = 0.2

    def __post_init__(self) -> None:
        if not self.step_threshold > 0.0:
            raise ValueError(f"step_threshold must be > 0 m, got {self.step_threshold}")
        if not 0.0 <= self.snap_tolerance < self.step_threshold:
            raise ValueError(
                f"snap_tolerance must be in [0, step_threshold={self.step_threshold}) m, got {self.snap_tolerance}"
            )
        if not (self.correction_freq > 0.0 and self.damping > 0.0):
            raise ValueError("correction_freq and damping must be > 0")
        if not self.max_bias >= 0.0:
            raise ValueError(f"max_bias must be >= 0 m/s, got {self.max_bias}")
        if not (0.0 < self.hfov_deg < 180.0 and 0.0 < self.vfov_deg < 180.0):
            raise ValueError("hfov_deg and vfov_deg must be in (0, 180)")
        if not 0.0 < self.patch_fraction <= 0.5:
            raise ValueError(f"patch_fraction must be in (0, 0.5], got {self.patch_fraction}")
        if not (0.0 < self.min_valid_fraction <= 1.0 and 0.0 < self.support_fraction <= 1.0):
            raise ValueError("min_valid_fraction and support_fraction must be in (0, 1]")
        if not 0.0 <= self.min_support_fraction <= 1.0:
            raise ValueError(f"min_support_fraction must be in [0, 1], got {self.min_support_fraction}")
        if self.reversal_window < 0.0 or self.reversal_confirm_frames < 1:
            raise ValueError("reversal_window must be >= 0 s and reversal_confirm_frames >= 1")
        if self.init_frames < 1:
            raise ValueError(f"init_frames must be >= 1, got {self.init_frames}")
        if self.max_levels < 1:
            raise ValueError(f"max_levels must be >= 1, got {self.max_levels}")
        if not self.bias_max_dt > 0.0:
            raise ValueError(f"bias_max_dt must be > 0 s, got {self.bias_max_dt}")
        if not (math.isfinite(self.rest_height) and self.rest_height >= 0.0):
            raise ValueError(f"rest_height must be finite and >= 0 m, got {self.rest_height}")


@dataclass(frozen=True, slots=True)
class AltitudeEstimate:
    """The filter's output for one sample.

    Attributes:
        t: sample time, s.
        z: global z of the vehicle, m (world frame, z up): the onboard loop's altitude.
        height: height above the floor under the vehicle, ``z - floor_z``, m.
        floor_z: global z of the floor level the camera sees (the floor offset), m.
        measured_height: this frame's five-patch height below the camera, m (``nan`` when
            no patch was valid).
        residual: height change not explained by the IMU this frame, m (``nan``: none).
        level_change: a level change was detected on this sample.
        level_changes: level changes detected since the start (or the last reset).
        coasting: no valid patch this frame: ``z`` is the IMU prediction alone.
        coast_time: time since the last frame with a valid height, s.
        vz_bias: estimated IMU vertical-velocity bias, m/s (subtracted from the IMU).
        valid_patches: valid patches this frame (0-5).
        initialised: a valid depth frame has been seen since the start.
    """

    t: float
    z: float
    height: float
    floor_z: float
    measured_height: float
    residual: float
    level_change: bool
    level_changes: int
    coasting: bool
    coast_time: float
    vz_bias: float
    valid_patches: int
    initialised: bool


@dataclass(frozen=True, slots=True)
class LevelChange:
    """A detected level change: at ``t`` the floor under the camera went ``from_z -> to_z``."""

    t: float
    from_z: float
    to_z: float


class AltitudeFilter:
    """Depth-camera altimetry fused with IMU vertical velocity.

    Args:
        params: filter parameters.
        home_floor_z: global z of the take-off floor, m (the home pose's z on the floor).
        initial_z: vehicle z at the first sample if known, m. ``None``: the first
            ``init_frames`` agreeing valid depth frames set ``z = home_floor_z + height -
            camera_height`` (the vehicle is over the take-off floor when the filter starts,
            on the ground or hovering); until then ``z = home_floor_z`` (sitting on it)
            plus the IMU integral.
    """

    def __init__(
        self, params: AltitudeFilterParams | None = None, home_floor_z: float = 0.0, initial_z: float | None = None
    ) -> None:
        self.params = params or AltitudeFilterParams()
        p = self.params
        self._k1 = 2.0 * p.damping * p.correction_freq
        self._k2 = p.correction_freq**2 if p.estimate_bias else 0.0
        self._estimator: FivePatchEstimator | None = None
        self.events: deque[LevelChange] = deque(maxlen=1024)
        self.reset(home_floor_z, initial_z)

    def reset(self, home_floor_z: float = 0.0, initial_z: float | None = None) -> None:
        """Start over (a new flight): forget levels, bias, events and time."""
        if not math.isfinite(home_floor_z):
            raise ValueError(f"home_floor_z must be finite, got {home_floor_z}")
        self.home_floor_z = float(home_floor_z)
        self.levels: list[float] = [self.home_floor_z]
        self.floor_z = self.home_floor_z
        self.initialised = initial_z is not None
        self.z = float(initial_z) if initial_z is not None else self.home_floor_z
        self.bias = 0.0
        self.level_changes = 0
        self.coast_time = 0.0
        self._t: float | None = None
        self._pending = 0
        self._init: list[float] = []
        self.events.clear()

    def _patches(self, shape: tuple[int, int]) -> FivePatchEstimator:
        est = self._estimator
        if est is None or est.shape != shape:
            p = self.params
            est = FivePatchEstimator(
                shape,
                p.hfov_deg,
                p.vfov_deg,
                p.patch_fraction,
                p.min_valid_fraction,
                p.support_fraction,
                p.step_threshold,
                p.min_support_fraction,
            )
            self._estimator = est
        return est

    def _known(self, floor: float) -> float | None:
        """The known level nearest ``floor`` if within ``snap_tolerance``."""
        best = min(self.levels, key=lambda lv: abs(lv - floor))
        return best if abs(best - floor) <= self.params.snap_tolerance else None

    def _snap(self, floor: float) -> float:
        """The known level nearest ``floor`` within ``snap_tolerance``, else ``floor`` as a new level."""
        known = self._known(floor)
        if known is not None:
            return known
        self.levels.append(floor)
        if len(self.levels) > self.params.max_levels:
            del self.levels[1]
        return floor

    def update(
        self,
        depth_m: NDArray[np.floating],
        imu_vz: float,
        t: float,
        attitude: tuple[float, float] | None = None,
        imu_dz: float | None = None,
    ) -> AltitudeEstimate:
        """Feed one depth frame with the IMU vertical velocity at its time.

        Args:
            depth_m: ``(H, W)`` downward z-depths in metres; ``nan``, ``inf`` or ``<= 0``
                are invalid pixels.
            imu_vz: flight-controller vertical velocity, m/s, world frame **z up** (negate
                MAVLink's NED ``vz``).
            t: sample time, s (strictly increasing).
            attitude: optional ``(roll, pitch)``, rad (roll positive right wing down, pitch
                positive nose up): tilt-compensates the depths and centres the patches on
                the nadir.
            imu_dz: optional vertical displacement integrated from every IMU sample since
                the previous call, metres up (:attr:`agents.sensors.SensorFrame.imu_dz`). The
                prediction then uses it instead of ``imu_vz * dt``: after frames were skipped
                (a late control tick), ``imu_vz * dt`` misses the motion in between, and the
                filter takes the climb it missed for a change of floor level.

        Raises:
            ValueError: a malformed image, a non-finite ``imu_vz`` or ``t``, or ``t`` not
                after the previous sample.
        """
        if not isinstance(depth_m, np.ndarray) or depth_m.ndim != 2:
            raise ValueError(f"depth_m must be a 2-D numpy array, got {type(depth_m).__name__} {np.shape(depth_m)}")
        vz = float(imu_vz)
        t = float(t)
        if not (math.isfinite(vz) and math.isfinite(t)):
            raise ValueError(f"imu_vz and t must be finite, got imu_vz={imu_vz}, t={t}")
        if imu_dz is not None and not math.isfinite(imu_dz):
            raise ValueError(f"imu_dz must be finite or None, got {imu_dz}")
        if self._t is not None and not t > self._t:
            raise ValueError(f"sample times must increase: t={t} after t={self._t}")
        dt = 0.0 if self._t is None else t - self._t
        self._t = t
        p = self.params
        z_pred = self.z + (vz * dt if imu_dz is None else float(imu_dz)) - self.bias * dt
        down = None
        if attitude is not None:
            roll, pitch = float(attitude[0]), float(attitude[1])
            if not (math.isfinite(roll) and math.isfinite(pitch)):
                raise ValueError(f"attitude must be finite, got {attitude}")
            down = down_in_camera(roll, pitch)
        h_pred = z_pred + p.camera_height - self.floor_z
        m = self._patches(depth_m.shape).measure(depth_m, h_pred if self.initialised else None, down)
        h = m.height
        level_change = False
        residual = math.nan
        if m.valid_patches == 0:
            self.z = z_pred
            self.coast_time += dt
        elif not self.initialised:
            self.z = z_pred
            self.coast_time = 0.0
            self._init.append(h)
            if len(self._init) >= p.init_frames:
                recent = self._init[-p.init_frames :]
                if max(recent) - min(recent) <= p.step_threshold:
                    self.z = self.floor_z + h - p.camera_height
                    self.initialised = True
        else:
            residual = h - h_pred
            self.coast_time = 0.0
            if abs(residual) > p.step_threshold:
                candidate = z_pred + p.camera_height - h
                if self._unconfirmed_reversal(candidate, t):
                    self.z = z_pred
                    return self._estimate(t, h, residual, False, False, m.valid_patches)
                floor = self._snap(candidate)
                self.events.append(LevelChange(t, self.floor_z, floor))
                self.floor_z = floor
                self.level_changes += 1
                level_change = True
            self._pending = 0
            e = self.floor_z + h - p.camera_height - z_pred
            self.z = z_pred + min(self._k1 * dt, 1.0) * e
            if not level_change and dt <= p.bias_max_dt:
                b = self.bias - self._k2 * dt * e
                self.bias = min(max(b, -p.max_bias), p.max_bias)
        return self._estimate(t, h, residual, level_change, m.valid_patches == 0, m.valid_patches)

    def rest(self, t: float) -> AltitudeEstimate:
        """The vehicle stands on the floor (the autopilot's land detector says so): z is that floor.

        On the ground the downward camera is below its minimum depth, so :meth:`update` can
        only coast on the IMU, and the IMU's bias error integrates without bound: minutes
        parked between two missions left the estimate tens of metres off, and the next
        take-off then "found" a floor at that height. Standing still on a known level is an
        exact measurement instead: ``z = floor_z + rest_height``, the clock advances, the
        bias estimate is kept (nothing was learnt about it) and the coast time is zero.

        Raises:
            ValueError: a non-finite ``t`` or one not after the previous sample.
        """
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"t must be finite, got {t}")
        if self._t is not None and not t > self._t:
            raise ValueError(f"sample times must increase: t={t} after t={self._t}")
        self._t = t
        self.z = self.floor_z + self.params.rest_height
        self.initialised = True
        self.coast_time = 0.0
        self._pending = 0
        self._init.clear()
        return self._estimate(t, math.nan, math.nan, False, False, 0)

    def _unconfirmed_reversal(self, candidate: float, t: float) -> bool:
        """True while a change back to the level just left still awaits confirmation."""
        p = self.params
        if not self.events or t - self.events[-1].t > p.reversal_window:
            return False
        if self._known(candidate) != self.events[-1].from_z:
            return False
        self._pending += 1
        if self._pending >= p.reversal_confirm_frames:
            self._pending = 0
            return False
        return True

    def _estimate(
        self, t: float, h: float, residual: float, level_change: bool, coasting: bool, valid: int
    ) -> AltitudeEstimate:
        return AltitudeEstimate(
            t=t,
            z=self.z,
            height=self.z - self.floor_z,
            floor_z=self.floor_z,
            measured_height=h,
            residual=residual,
            level_change=level_change,
            level_changes=self.level_changes,
            coasting=coasting,
            coast_time=self.coast_time,
            vz_bias=self.bias,
            valid_patches=valid,
            initialised=self.initialised,
        )
