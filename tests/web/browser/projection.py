"""Where a world point appears in the embedded viser canvas (for clicking and dragging).

viser's client starts with the camera of :func:`web.scene.server.initial_camera` and a
three.js perspective camera (vertical field of view 75 degrees, +z up), so a world point
projects with the usual look-at pinhole model onto the canvas' bounding box.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from coopsar.scenario import Scenario
from web.scene.server import INITIAL_FOV_DEG, initial_camera


@dataclass(frozen=True)
class Canvas:
    """The canvas' box on the page, in CSS pixels."""

    x: float
    y: float
    width: float
    height: float


Camera = tuple[tuple[float, float, float], tuple[float, float, float]]


def project(
    scenario: Scenario,
    canvas: Canvas,
    point: tuple[float, float, float],
    camera: Camera | None = None,
    fov_deg: float = INITIAL_FOV_DEG,
) -> tuple[float, float]:
    """Page coordinates of ``point`` seen by a freshly connected scene client (or by ``camera``,
    a ``(position, look_at)`` pair, e.g. the map inspector's framing)."""
    position, look_at = camera or initial_camera(scenario)
    eye, target = np.array(position), np.array(look_at)
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, (0.0, 0.0, 1.0))
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    d = np.asarray(point, dtype=np.float64) - eye
    depth = float(d @ forward)
    half = math.tan(math.radians(fov_deg) / 2.0)
    ndc_x = float(d @ right) / (depth * half * canvas.width / canvas.height)
    ndc_y = float(d @ up) / (depth * half)
    return canvas.x + (ndc_x + 1.0) / 2.0 * canvas.width, canvas.y + (1.0 - ndc_y) / 2.0 * canvas.height
