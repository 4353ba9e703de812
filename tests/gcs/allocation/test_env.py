"""The allocation environment's reward follows r = dC - lambda_d dD - lambda_c C."""

from __future__ import annotations

import numpy as np
import pytest

from gcs.allocation.base import IDLE
from gcs.allocation.env import AllocationEnv, EnvConfig, InvalidAssignmentError
from gcs.allocation.instance import AllocationInstance


def _line() -> AllocationInstance:
    """UAVs at x=0 and x=10; tasks at x=1, 4, 9 (distances |x - y|)."""
    xs = np.array([0.0, 10.0, 1.0, 4.0, 9.0])
    return AllocationInstance(np.abs(xs[:, None] - xs[None, :]), 2, "line")


def test_reward_formula_with_extra_distance() -> None:
    cfg = EnvConfig(lambda_d=0.3, lambda_c=2.0)
    env = AllocationEnv(_line(), cfg)
    state = env.reset()
    assert state.needs.all()
    # UAV0 flies to x=4 (greedy would take x=1: 3 m extra), UAV1 to x=9 (its nearest).
    state, r, done, info = env.step(np.array([1, 2]))
    assert info.completed == 1 and info.extra_distance == pytest.approx(3.0) and not info.collision
    assert r == pytest.approx(1 - 0.3 * 3.0)
    assert not done and state.needs.tolist() == [False, True]
    # UAV1 at x=9 takes x=1 (8 m), the only free task: no extra distance.
    state, r, done, info = env.step(np.array([IDLE, 0]))
    assert info.completed == 1 and info.extra_distance == 0.0
    assert r == pytest.approx(1.0)
    state, r, done, info = env.step(np.array([IDLE, IDLE]))
    assert done and info.completed == 1 and r == pytest.approx(1.0)
    assert env.travelled.tolist() == [4.0, 9.0]


def test_conflict_is_penalised_and_held_idle() -> None:
    env = AllocationEnv(_line(), EnvConfig(lambda_d=0.1, lambda_c=2.0))
    env.reset()
    _, r, _, info = env.step(np.array([0, 0]))
    assert info.collision
    # UAV0 takes x=1 (its nearest, reached after 1 m); UAV1's duplicate is dropped.
    assert env.target[1] == IDLE or env.routes[1] == []
    assert r == pytest.approx(info.completed - 0.1 * info.extra_distance - 2.0)


def test_strict_mode_raises_on_duplicates() -> None:
    env = AllocationEnv(_line(), EnvConfig(strict=True))
    env.reset()
    with pytest.raises(InvalidAssignmentError, match="two UAVs"):
        env.step(np.array([2, 2]))


def test_horizon_truncates() -> None:
    env = AllocationEnv(_line(), EnvConfig(horizon=1))
    env.reset()
    _, _, done, info = env.step(np.array([0, IDLE]))
    assert done and info.truncated
