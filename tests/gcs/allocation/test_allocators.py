"""Every method always gives a legal assignment, on whole missions and odd mid-mission states."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs.allocation.base import IDLE, AllocationState, assignment_matrix
from gcs.allocation.gat_allocator import GATAllocator
from gcs.allocation.instance import AllocationInstance
from gcs.allocation.model import GATAllocatorNet
from gcs.allocation.registry import make_allocator, names
from gcs.allocation.training.rollout import check_assignment, rollout, route_costs
from tests.gcs.allocation.strategies import instances, random_instance

CLASSICAL = ("greedy", "auction", "matching", "reference")


def _gat(sample: bool = False) -> GATAllocator:
    import torch

    torch.manual_seed(0)
    return GATAllocator(GATAllocatorNet(), sample=sample, seed=1)


def _all_methods() -> list:
    import torch

    torch.manual_seed(0)
    cold = GATAllocator(GATAllocatorNet(), sample=True, seed=2, temperature=0.5)
    return [make_allocator(n) for n in CLASSICAL] + [_gat(), _gat(sample=True), cold]


def test_registry_names_and_errors() -> None:
    assert names()[0] == "auto"
    assert set(CLASSICAL) <= set(names())
    with pytest.raises(ValueError, match="unknown allocator 'nope'"):
        make_allocator("nope")
    with pytest.raises(FileNotFoundError, match="GAT weights not found"):
        make_allocator("gat", weights="/nonexistent/gat.pt")


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(inst=instances(max_uavs=4, max_tasks=8))
def test_every_method_completes_every_mission(inst: AllocationInstance) -> None:
    for alloc in _all_methods():
        res = rollout(alloc, inst)  # strict: raises on any illegal assignment
        visited = sorted(k for r in res.routes for k in r)
        assert visited == list(range(inst.n_tasks)), alloc.name
        np.testing.assert_allclose(route_costs(inst, res.routes), res.per_uav)
        assert res.makespan == pytest.approx(res.per_uav.max())


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(inst=instances(max_uavs=5, max_tasks=10), data=st.data())
def test_every_method_is_legal_on_random_states(inst: AllocationInstance, data: st.DataObject) -> None:
    n, m = inst.n_uavs, inst.n_tasks
    visited = np.array(data.draw(st.lists(st.booleans(), min_size=m, max_size=m)))
    holders = data.draw(st.permutations(range(n)))
    held = np.full(m, IDLE, dtype=np.int64)
    open_tasks = np.flatnonzero(~visited)
    busy = data.draw(st.integers(0, min(n, len(open_tasks))))
    for u, k in zip(holders[:busy], open_tasks[:busy], strict=False):
        held[k] = u
    needs = np.ones(n, dtype=bool)
    needs[list(holders[:busy])] = False
    travelled = np.array(data.draw(st.lists(st.floats(0, 50), min_size=n, max_size=n)))
    state = AllocationState(inst.dist, visited, held, needs, travelled)
    for alloc in _all_methods():
        alloc.reset()
        a = alloc.allocate(state)
        check_assignment(state, a)
        mat = assignment_matrix(a, m)
        assert (mat.sum(axis=1) == 1).all()
        assert (mat[:, 1:].sum(axis=0) <= 1).all()
        if not needs.all() or a[needs].tolist() != [IDLE] * int(needs.sum()) or not state.available().any():
            pass
        else:
            raise AssertionError(f"{alloc.name} stalled: every UAV asked and none got a task")
        if state.available().sum() >= needs.sum() and alloc.name in ("greedy", "matching"):
            assert (a[needs] != IDLE).all(), alloc.name


def test_greedy_takes_nearest() -> None:
    inst = random_instance(3, 2, 6)
    state = AllocationState(inst.dist, np.zeros(6, bool), np.full(6, IDLE), np.array([True, False]))
    a = make_allocator("greedy").allocate(state)
    assert a[0] == int(np.argmin(inst.dist[0, 2:])) and a[1] == IDLE


@pytest.mark.parametrize("n_tasks", [9, 30])
def test_gat_with_one_uav_flies_a_short_open_path(n_tasks: int) -> None:
    """A lone UAV gets every task in a planned order: exact up to 13 free tasks, never worse than nearest-first."""
    inst = random_instance(n_tasks, 1, n_tasks)
    gat = rollout(make_allocator("gat"), inst)
    greedy = rollout(make_allocator("greedy"), inst)
    assert sorted(t for r in gat.routes for t in r) == list(range(n_tasks))
    assert gat.makespan <= greedy.makespan + 1e-9
    if n_tasks <= 13:
        ref = rollout(make_allocator("reference"), inst)
        assert gat.makespan == pytest.approx(ref.makespan)


def test_gat_weights_of_a_dropped_feature_set_are_refused_by_name(tmp_path) -> None:
    import torch

    net = GATAllocatorNet()
    bare, old = tmp_path / "bare.pt", tmp_path / "set3.pt"
    torch.save({"net": net.state_dict()}, bare)
    torch.save({"net": net.state_dict(), "arch": {"features": 3, "head_dim": 16}}, old)
    with pytest.raises(ValueError, match="no architecture record"):
        GATAllocator.load(bare)
    with pytest.raises(ValueError, match="feature set 3 is not built"):
        GATAllocator.load(old)
    assert GATAllocator.load().net.features == 2  # the shipped file loads
