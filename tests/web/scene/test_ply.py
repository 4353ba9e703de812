"""PLY export round-trips points and colours."""

from __future__ import annotations

import numpy as np
import pytest

from web.scene.colors import height_colors
from web.scene.ply import ply_bytes, read_ply


def test_round_trip_with_colours() -> None:
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(1000, 3)).astype(np.float32)
    cols = height_colors(pts[:, 2])
    back, back_cols = read_ply(ply_bytes(pts, cols))
    assert np.array_equal(back, pts)
    assert back_cols is not None and np.array_equal(back_cols, cols)
    assert read_ply(ply_bytes(pts))[1] is None


def test_mismatched_colours_and_bad_files_are_refused() -> None:
    with pytest.raises(ValueError, match="colours for"):
        ply_bytes(np.zeros((3, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="not a PLY"):
        read_ply(b"hello")


def test_height_colours_run_low_to_high() -> None:
    cols = height_colors(np.array([0.0, 1.0, 2.0]), 0.0, 2.0).astype(int)
    assert cols.shape == (3, 3)
    assert cols[0, 2] > cols[0, 0] and cols[2, 0] > cols[2, 2]
