"""Altitude-drift suppression: downward depth altimetry fused with IMU vertical velocity.

The onboard loop's z source is :class:`AltitudeFilter` (one :meth:`AltitudeFilter.update`
per depth frame); :mod:`agents.altitude.eval` flies it in simulation against ground truth.
Exports load lazily, so registering the CLI does not import numba.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "AltitudeEstimate": "agents.altitude.filter",
    "AltitudeFilter": "agents.altitude.filter",
    "AltitudeFilterParams": "agents.altitude.filter",
    "LevelChange": "agents.altitude.filter",
    "FivePatchEstimator": "agents.altitude.patches",
    "PatchMeasurement": "agents.altitude.patches",
    "down_in_camera": "agents.altitude.patches",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
