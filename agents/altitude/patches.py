"""The paper's five-patch height estimator for a downward depth image.

The median depth is taken in five equal patches, one at the image centre and one at the
centre of each quadrant; the height is the median of the five values. Medians reject the
stereo camera's flying pixels and holes, and five spread-out patches give a wide view of
what is below, so a ledge is seen as a clean switch: when the UAV crosses an edge the
patches change level one after another and the median of five switches when the
centre one does (the four quadrant patches straddle the centre symmetrically).

Additions that keep the estimator robust where the plain medians are not:

* invalid pixels (``nan``, ``inf``, ``<= 0``: RealSense reports 0 for no depth) are ignored;
  a patch with fewer than ``min_valid_fraction`` valid pixels is itself invalid;
* tilt: given the attitude, every pixel's z-depth is converted to a vertical drop with the
  world-down direction in the camera frame, and the patches are laid out around the nadir
  pixel instead of the image centre, so the centre patch looks straight down;
* hysteresis at a patch straddling an edge: given the predicted height, a patch whose
  pixels are split between two levels keeps the predicted level while at least
  ``support_fraction`` of its valid pixels support it (within ``band`` of the prediction),
  so a slowly crossed edge does not make the patch flicker between levels;
* ambiguity: a patch whose median is supported by few of its pixels (the median fell on
  the platform's side face, seen edge-on for a frame or two at the ledge) is invalid for
  that frame rather than reporting a height between the two floors;
* an even number of valid patches has two middle values: the one nearer the prediction
  is taken, never their mean (which would be a height halfway between two floors).

Image convention (see :mod:`sim.sensors.downward`): pinhole, optical axis body down,
columns towards body forward, rows towards body right, pixel ``(i, j)`` at normalised
``x = (j + 0.5 - W/2) / fx``, ``y = (i + 0.5 - H/2) / fy``, ``fx = (W/2) / tan(hfov/2)``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba as nb
import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]

#: Patch centres as fractions of the image (row, column) relative to the layout centre.
_OFFSETS = ((0.0, 0.0), (-0.25, -0.25), (-0.25, 0.25), (0.25, -0.25), (0.25, 0.25))


class PatchMeasurement(NamedTuple):
    """One image's five-patch height.

    Attributes:
        height: vertical drop from the camera to the surface below, m (``nan``: no patch
            valid).
        valid_patches: how many of the five patches were valid.
        patch_heights: ``(5,)`` heights of the centre and the four quadrant patches, m
            (``nan`` for invalid patches).
    """

    height: float
    valid_patches: int
    patch_heights: F64


def down_in_camera(roll: float, pitch: float) -> tuple[float, float, float]:
    """World-down unit vector in the camera frame for a body attitude.

    Roll positive right wing down, pitch positive nose up (the simulator's convention);
    the camera axes are body forward, body right, body down.
    """
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    return -sp, sr * cp, cr * cp


class FivePatchEstimator:
    """Five-patch median height for images of one shape.

    Args:
        shape: image ``(height, width)`` in pixels.
        hfov_deg: column-direction field of view, degrees.
        vfov_deg: row-direction field of view, degrees.
        patch_fraction: patch side as a fraction of the image side (0.1: a 106 x 60 image
            has 11 x 6 pixel patches).
        min_valid_fraction: a patch needs at least this fraction of valid pixels.
        support_fraction: hysteresis: a straddling patch keeps the predicted level while
            at least this fraction of its valid pixels lie within ``band`` of it.
        band: half-width of the support band around the predicted height, m.
        min_support: a patch whose value has fewer than this fraction of its valid pixels
            within ``band`` is ambiguous and invalid this frame (its median fell on the
            few pixels of a vertical face seen at a ledge, or between two levels).
    """

    def __init__(
        self,
        shape: tuple[int, int],
        hfov_deg: float = 87.0,
        vfov_deg: float = 58.0,
        patch_fraction: float = 0.1,
        min_valid_fraction: float = 0.2,
        support_fraction: float = 0.47,
        band: float = 0.15,
        min_support: float = 0.25,
    ) -> None:
        h, w = int(shape[0]), int(shape[1])
        if h < 2 or w < 2:
            raise ValueError(f"depth image must be at least 2x2, got {h}x{w}")
        if not 0.0 < patch_fraction <= 0.5:
            raise ValueError(f"patch_fraction must be in (0, 0.5], got {patch_fraction}")
        self.shape = (h, w)
        self.ph = max(1, round(h * patch_fraction))
        self.pw = max(1, round(w * patch_fraction))
        self.fx = (w / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
        self.fy = (h / 2.0) / math.tan(math.radians(vfov_deg) / 2.0)
        self.x_n: F64 = (np.arange(w) + 0.5 - w / 2.0) / self.fx
        self.y_n: F64 = (np.arange(h) + 0.5 - h / 2.0) / self.fy
        self.min_valid = max(1, math.ceil(min_valid_fraction * self.ph * self.pw))
        self.support_fraction = support_fraction
        self.band = band
        self._cfg: F64 = np.array(
            [self.ph, self.pw, 0.0, 0.0, 1.0, math.nan, band, support_fraction, self.min_valid, min_support],
            dtype=np.float64,
        )

    def measure(
        self,
        depth: NDArray[np.floating],
        predicted: float | None = None,
        down: tuple[float, float, float] | None = None,
    ) -> PatchMeasurement:
        """Height below the camera from one depth image.

        Args:
            depth: ``(H, W)`` z-depths in metres; ``nan``, ``inf`` or ``<= 0`` are invalid.
            predicted: the height the caller expects, m (enables the straddle hysteresis
                and the tie-break of an even number of valid patches); ``None``: plain medians.
            down: world-down unit vector in the camera frame (:func:`down_in_camera`);
                ``None``: the camera is taken as level and the layout is image-centred.
        """
        if depth.shape != self.shape:
            raise ValueError(f"depth image has shape {depth.shape}, expected {self.shape}")
        cfg = self._cfg
        if down is None:
            cfg[2:5] = 0.0, 0.0, 1.0
        else:
            cfg[2:5] = down
        cfg[5] = math.nan if predicted is None else predicted
        out = np.empty(7)
        _five_patch(depth, self.x_n, self.y_n, cfg, out)
        return PatchMeasurement(float(out[5]), int(out[6]), out[:5])


@nb.njit(cache=True, inline="always")
def _within(sorted_vals: F64, centre: float, half_width: float) -> tuple[int, int]:
    """First index and count of the sorted values within ``centre +- half_width``."""
    lo = np.searchsorted(sorted_vals, centre - half_width, side="left")
    hi = np.searchsorted(sorted_vals, centre + half_width, side="right")
    return lo, hi - lo


@nb.njit(cache=True)
def _five_patch(depth: NDArray[np.floating], x_n: F64, y_n: F64, cfg: F64, out: F64) -> None:
    """Five patch heights into ``out[:5]``, their median into ``out[5]``, the valid count into ``out[6]``.

    ``cfg``: patch height and width (pixels), world-down ``dx, dy, dz`` in the camera frame,
    the predicted height (``nan``: none), the support band, the support fraction, the
    minimum valid pixels per patch and the minimum own support of a patch value.
    """
    h, w = depth.shape
    ph, pw = int(cfg[0]), int(cfg[1])
    dx, dy, dz = cfg[2], cfg[3], cfg[4]
    predicted, band, support_fraction, min_valid = cfg[5], cfg[6], cfg[7], int(cfg[8])
    min_support = cfg[9]
    has_pred = predicted == predicted
    # Layout centre: the nadir pixel (image centre when level), in fractional pixels.
    zz = max(dz, 1e-6)
    cj = w / 2.0 + (dx / zz) / (x_n[1] - x_n[0])
    ci = h / 2.0 + (dy / zz) / (y_n[1] - y_n[0])
    buf = np.empty(ph * pw)
    good = np.empty(5)
    k_good = 0
    for k in range(5):
        oi = 0.0 if k == 0 else (-0.25 if k < 3 else 0.25)
        oj = 0.0 if k == 0 else (-0.25 if k % 2 == 1 else 0.25)
        r0 = min(max(int(ci + oi * h - ph / 2.0 + 0.5), 0), h - ph)
        c0 = min(max(int(cj + oj * w - pw / 2.0 + 0.5), 0), w - pw)
        n = 0
        for a in range(ph):
            i = r0 + a
            fy = dy * y_n[i] + dz
            for b in range(pw):
                j = c0 + b
                v = depth[i, j]
                if math.isfinite(v) and v > 0.0:
                    buf[n] = v * (fy + dx * x_n[j])
                    n += 1
        if n < min_valid:
            out[k] = np.nan
            continue
        vals = buf[:n]
        vals.sort()
        value = vals[n // 2]
        if has_pred:
            first, support = _within(vals, predicted, band)
            if support > 0 and support >= support_fraction * n:
                value = vals[first + support // 2]
        _, own = _within(vals, value, band)
        if own < min_support * n:
            out[k] = np.nan
            continue
        # Refine to the median of the value's own tight cluster, so a patch straddling an
        # edge reports its level, not that level's noise tail or the side face's pixels.
        first, tight = _within(vals, value, band / 3.0)
        if tight > 0:
            value = vals[first + tight // 2]
        out[k] = value
        good[k_good] = value
        k_good += 1
    out[6] = k_good
    if k_good == 0:
        out[5] = np.nan
        return
    g = np.sort(good[:k_good])
    if k_good % 2 == 1:
        out[5] = g[k_good // 2]
        return
    lo, hi = g[k_good // 2 - 1], g[k_good // 2]
    if has_pred and abs(hi - predicted) < abs(lo - predicted):
        out[5] = hi
    else:
        out[5] = lo
