"""Replay buffer: ring wrap-around, quantisation, sampling, save/load."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agents.guidance.training.replay import ReplayBuffer


def _batch(n: int, v: float) -> tuple[dict, np.ndarray, np.ndarray, dict, np.ndarray, np.ndarray]:
    obs = {
        "depth": np.full((n, 1, 24, 32), v, np.float32),
        "scan": np.full((n, 72), v, np.float32),
        "state": np.full((n, 8), v, np.float32),
    }
    nxt = {k: x + 0.1 for k, x in obs.items()}
    return (
        obs,
        np.full((n, 3), v, np.float32),
        np.full(n, v, np.float32),
        nxt,
        np.zeros(n, np.float32),
        np.zeros((n, 3)),
    )


def test_ring_wraps_and_keeps_the_newest() -> None:
    buf = ReplayBuffer(10, (24, 32))
    buf.add(*_batch(6, 0.2))
    buf.add(*_batch(6, 0.6))
    assert len(buf) == 10
    assert buf.pos == 2
    assert np.isclose(buf.reward, 0.6).sum() == 6
    assert np.isclose(buf.reward, 0.2).sum() == 4


def test_sample_dequantises_depth_to_within_half_a_level() -> None:
    buf = ReplayBuffer(50, (24, 32))
    buf.add(*_batch(20, 0.37))
    b = buf.sample(8, np.random.default_rng(0))
    assert b.obs.depth.shape == (8, 1, 24, 32)
    assert float((b.obs.depth - 0.37).abs().max()) <= 0.5 / 255 + 1e-6
    assert float((b.next_obs.state - 0.47).abs().max()) < 1e-6


def test_empty_and_bad_capacity_are_refused() -> None:
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(0, (24, 32))
    with pytest.raises(ValueError, match="empty"):
        ReplayBuffer(4, (24, 32)).sample(2, np.random.default_rng(0))


def test_save_and_load(tmp_path: Path) -> None:
    buf = ReplayBuffer(16, (24, 32))
    buf.add(*_batch(5, 0.5))
    buf.save(tmp_path / "b.npz")
    other = ReplayBuffer(16, (24, 32))
    other.load(tmp_path / "b.npz")
    assert len(other) == 5
    assert np.array_equal(other.depth[:5], buf.depth[:5])
