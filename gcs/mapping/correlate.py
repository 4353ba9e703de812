"""Bounded search over yaw and translation by FFT cross-correlation of oriented occupancy grids.

ICP only converges from close by, and its basin is lopsided indoors: a large floor matches
under any horizontal slide, so a wide robust loss lets partial-overlap boundaries drag the
cloud sideways, while a narrow one cannot pull in a 1 m error. This module replaces the
first guess with an exhaustive search inside the prior's bounds: for each yaw in a fan
around the prior, both clouds are rasterised into occupancy grids split by surface
orientation (floors and ceilings; walls facing three azimuth sectors), and the correlation
over every translation comes from one FFT per channel. Each channel is normalised, so walls
count as much as the floor whatever their point counts. The best few (yaw, shift) peaks
seed ICP.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import fft as sfft

from gcs.mapping.transforms import yaw_matrix

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class Peak:
    """A correlation maximum: the yaw offset (rad) and shift (m) applied after the prior."""

    yaw: float
    shift: F64
    score: float


def _channels(normals: F64, n_sectors: int = 3) -> NDArray[np.int64]:
    """Orientation class of each normal: 0 horizontal surface, 1..n wall sectors by azimuth mod pi."""
    nz = np.abs(normals[:, 2])
    az = np.mod(np.arctan2(normals[:, 1], normals[:, 0]), math.pi)
    sector = 1 + np.minimum((az / (math.pi / n_sectors)).astype(np.int64), n_sectors - 1)
    return np.where(nz > 0.7, 0, sector)


def _grid(points: F64, chans: NDArray[np.int64], origin: F64, shape: tuple[int, int, int], cell: float, n: int):
    idx = np.floor((points - origin) / cell).astype(np.int64)
    ok = np.all((idx >= 0) & (idx < np.array(shape)), axis=1)
    flat = np.ravel_multi_index((chans[ok], idx[ok, 0], idx[ok, 1], idx[ok, 2]), (n, *shape))
    g = np.bincount(flat, minlength=n * int(np.prod(shape))).reshape(n, *shape)
    return np.minimum(g, 1).astype(np.float64)


def _blur(g: NDArray[np.float64]) -> NDArray[np.float64]:
    """Separable [1, 2, 1] smoothing along x, y, z: one cell of tolerance."""
    out = g
    for ax in (1, 2, 3):
        out = 0.5 * out + 0.25 * (np.roll(out, 1, axis=ax) + np.roll(out, -1, axis=ax))
    return out


def search(
    source: F64,
    source_normals: F64,
    target: F64,
    target_normals: F64,
    yaws: F64,
    pivot: F64,
    max_shift_xy: float,
    max_shift_z: float,
    cell: float = 0.2,
    keep: int = 3,
    max_cells: int = 120,
) -> list[Peak]:
    """Best (yaw, shift) pairs aligning ``source`` (already placed by the prior) onto ``target``.

    Args:
        source: ``(N, 3)`` source points in the target frame under the prior.
        source_normals: their unit normals (same frame).
        target: ``(M, 3)`` target points; ``target_normals`` their normals.
        yaws: yaw offsets to try (rad), each a turn about the vertical through ``pivot``.
        pivot: the centre of those turns (the prior's source origin).
        max_shift_xy: largest horizontal shift searched (m), ``max_shift_z`` vertical.
        cell: grid cell (m).
        max_cells: the grid spans at most this many cells per axis. It covers where the bulk
            (5th to 95th percentile) of both clouds' wall points meets, so stray far returns
            (floor seen through a doorway 50 m away) stay out of the search.
        keep: how many peaks to return (best first, at most one per yaw).
    """
    n_ch = 4
    pad = np.array([max_shift_xy, max_shift_xy, max_shift_z]) + 2 * cell
    # Far stray returns (ground seen through a doorway 50 m away) would blow the grid up:
    # the grid spans the bulk of the target, and at most max_cells cells per axis.
    s_ch, t_ch = _channels(source_normals), _channels(target_normals)
    s_lo, s_hi = np.percentile(_walls_or_all(source, s_ch), [5.0, 95.0], axis=0)
    t_lo, t_hi = np.percentile(_walls_or_all(target, t_ch), [5.0, 95.0], axis=0)
    lo = np.maximum(s_lo, t_lo) - pad
    hi = np.minimum(s_hi, t_hi) + pad
    if np.any(hi <= lo):
        return []
    centre = (lo + hi) / 2.0
    half = np.minimum((hi - lo) / 2.0, max_cells * cell / 2.0)
    lo, hi = centre - half, centre + half
    shape_raw = np.ceil((hi - lo) / cell).astype(int) + 1
    shape = tuple(int(sfft.next_fast_len(int(s), real=True)) for s in shape_raw)
    t_grid = _blur(_grid(target, t_ch, lo, shape, cell, n_ch))
    t_fft = sfft.rfftn(t_grid, axes=(1, 2, 3), workers=-1)
    t_energy = np.sqrt((t_grid * t_grid).sum(axis=(1, 2, 3)))
    kx, ky, kz = (math.ceil(v / cell) for v in (max_shift_xy, max_shift_xy, max_shift_z))
    peaks: list[Peak] = []
    for yaw in yaws:
        r = yaw_matrix(float(yaw))
        pts = (source - pivot) @ r.T + pivot
        nrm = source_normals @ r.T
        s_grid = _grid(pts, _channels(nrm), lo, shape, cell, n_ch)
        s_energy = np.sqrt((s_grid * s_grid).sum(axis=(1, 2, 3)))
        s_fft = sfft.rfftn(s_grid, axes=(1, 2, 3), workers=-1)
        corr = sfft.irfftn(np.conj(s_fft) * t_fft, s=shape, axes=(1, 2, 3), workers=-1)
        used = (s_energy > 0) & (t_energy > 0)
        if not used.any():
            continue
        norm = np.where(used, 1.0 / np.maximum(s_energy * t_energy, 1e-12), 0.0)
        score = np.tensordot(norm, corr, axes=(0, 0)) / used.sum()
        window = score[np.ix_(_wrap(kx, shape[0]), _wrap(ky, shape[1]), _wrap(kz, shape[2]))]
        i, j, k = np.unravel_index(int(np.argmax(window)), window.shape)
        shift = np.array([i - kx, j - ky, k - kz], dtype=np.float64) * cell
        peaks.append(Peak(float(yaw), shift, float(window[i, j, k])))
    peaks.sort(key=lambda p: -p.score)
    return peaks[:keep]


def _walls_or_all(points: F64, chans: NDArray[np.int64]) -> F64:
    """The wall points (far stray returns are mostly floor), or all points when walls are few."""
    walls = points[chans > 0]
    return walls if len(walls) >= 20 else points


def _wrap(k: int, n: int) -> NDArray[np.int64]:
    """Indices -k..k of a circular axis of length n, in that order."""
    return np.mod(np.arange(-k, k + 1), n)


def peak_transform(prior: F64, peak: Peak, pivot: F64) -> F64:
    """The 4x4 transform of a peak: the prior, turned about ``pivot``, then shifted."""
    m = np.eye(4)
    m[:3, :3] = yaw_matrix(peak.yaw)
    m[:3, 3] = pivot - m[:3, :3] @ pivot + peak.shift
    return m @ prior
