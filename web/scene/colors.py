"""Colours used by the scene and the dashboard (the dashboard uses the same UAV palette)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

RGB = tuple[int, int, int]

UAV_PALETTE: tuple[RGB, ...] = (
    (31, 119, 180),
    (214, 39, 40),
    (44, 160, 44),
    (148, 103, 189),
    (255, 127, 14),
    (23, 190, 207),
    (227, 119, 194),
    (140, 86, 75),
)

NODE_STATE: dict[str, RGB] = {
    "free": (69, 90, 100),
    "assigned": (245, 124, 0),
    "visited": (46, 125, 50),
}
NODE_SELECTED: RGB = (233, 30, 99)

BOX_KIND: dict[str, RGB] = {
    "wall": (84, 110, 122),
    "obstacle": (121, 85, 72),
    "platform": (161, 136, 127),
}


def uav_color(index: int) -> RGB:
    """Colour of the ``index``-th UAV of a scenario (stable across views)."""
    return UAV_PALETTE[index % len(UAV_PALETTE)]


def height_colors(z: NDArray[np.floating], lo: float | None = None, hi: float | None = None) -> NDArray[np.uint8]:
    """Map heights to a blue-green-yellow-red ramp (``(N, 3)`` uint8)."""
    z = np.asarray(z, dtype=np.float32)
    if z.size == 0:
        return np.zeros((0, 3), dtype=np.uint8)
    lo = float(np.percentile(z, 1)) if lo is None else lo
    hi = float(np.percentile(z, 99)) if hi is None else hi
    t = np.clip((z - lo) / max(hi - lo, 1e-6), 0.0, 1.0)
    stops = np.array([[48, 18, 59], [40, 150, 230], [60, 220, 120], [250, 220, 40], [220, 40, 30]], dtype=np.float32)
    x = t * (len(stops) - 1)
    i = np.minimum(x.astype(np.int64), len(stops) - 2)
    f = (x - i)[:, None]
    return (stops[i] * (1.0 - f) + stops[i + 1] * f).astype(np.uint8)
