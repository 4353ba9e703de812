"""Altitude-drift suppression: downward depth altimetry fused with IMU vertical velocity.

The onboard loop's z source is :class:`AltitudeFilter` (one :meth:`AltitudeFilter.update`
per depth frame); :mod:`agents.altitude.eval` flies it in simulation against ground truth.
"""

from agents.altitude.filter import AltitudeEstimate, AltitudeFilter, AltitudeFilterParams, LevelChange
from agents.altitude.patches import FivePatchEstimator, PatchMeasurement, down_in_camera

__all__ = [
    "AltitudeEstimate",
    "AltitudeFilter",
    "AltitudeFilterParams",
    "FivePatchEstimator",
    "LevelChange",
    "PatchMeasurement",
    "down_in_camera",
]
