"""The shared mission simulator: epochs at arrivals, open-path makespan, rule checks."""

from __future__ import annotations

import numpy as np
import pytest

from gcs.allocation.base import IDLE, AllocationState
from gcs.allocation.greedy import GreedyAllocator
from gcs.allocation.instance import AllocationInstance
from gcs.allocation.training.rollout import InvalidAssignmentError, check_assignment, rollout, route_costs


def _line_instance() -> AllocationInstance:
    """Two UAVs at x=0 and x=10, tasks at x=1, 2, 9 on a line (distances are |x - y|)."""
    xs = np.array([0.0, 10.0, 1.0, 2.0, 9.0])
    return AllocationInstance(np.abs(xs[:, None] - xs[None, :]), 2, "line")


def test_greedy_rollout_on_a_line() -> None:
    res = rollout(GreedyAllocator(), _line_instance())
    assert res.routes == [[0, 1], [2]]
    assert res.per_uav.tolist() == [2.0, 1.0]
    assert res.makespan == 2.0 and res.total_distance == 3.0
    assert res.steps == 2 and res.moves == 3
    assert len(res.latencies_s) == res.epochs


def test_route_costs_match_rollout() -> None:
    inst = _line_instance()
    res = rollout(GreedyAllocator(), inst)
    np.testing.assert_allclose(route_costs(inst, res.routes), res.per_uav)


class _Duplicate:
    name = "dup"

    def reset(self) -> None:
        pass

    def allocate(self, state: AllocationState) -> np.ndarray:
        return np.zeros(state.n_uavs, dtype=np.int64)


class _Lazy:
    name = "lazy"

    def reset(self) -> None:
        pass

    def allocate(self, state: AllocationState) -> np.ndarray:
        return np.full(state.n_uavs, IDLE, dtype=np.int64)


def test_rollout_rejects_duplicates_and_stalls() -> None:
    with pytest.raises(InvalidAssignmentError, match="two UAVs"):
        rollout(_Duplicate(), _line_instance())
    with pytest.raises(InvalidAssignmentError, match="idle"):
        rollout(_Lazy(), _line_instance())


def test_check_assignment_rejects_held_task() -> None:
    inst = _line_instance()
    state = AllocationState(
        inst.dist, np.array([False, False, False]), np.array([1, IDLE, IDLE]), np.array([True, False])
    )
    with pytest.raises(InvalidAssignmentError, match="held"):
        check_assignment(state, np.array([0, IDLE]))
    check_assignment(state, np.array([1, 0]))
