"""GAT masking: completed and peer-held tasks get zero probability; no task twice."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gcs.allocation.base import IDLE, AllocationState
from gcs.allocation.features import instance_scale
from gcs.allocation.gat_allocator import GATAllocator
from gcs.allocation.model import GATAllocatorNet
from gcs.allocation.training.batch_env import run_batch
from gcs.allocation.training.rollout import rollout
from tests.gcs.allocation.strategies import random_instance


def _net(seed: int = 0, **kw) -> GATAllocatorNet:
    torch.manual_seed(seed)
    return GATAllocatorNet(**kw).eval()


def test_completed_and_held_tasks_are_masked() -> None:
    inst = random_instance(1, 3, 8)
    visited = np.array([True, False, True, False, False, False, False, False])
    held = np.full(8, IDLE, dtype=np.int64)
    held[3] = 2
    state = AllocationState(inst.dist, visited, held, np.array([True, True, False]))
    probs = GATAllocator(_net()).probabilities(state)
    assert probs.shape == (3, 9)
    assert np.allclose(probs[:, 1 + 0], 0) and np.allclose(probs[:, 1 + 2], 0) and np.allclose(probs[:, 1 + 3], 0)
    np.testing.assert_allclose(probs.sum(axis=1), 1.0, rtol=1e-5)
    for _ in range(5):
        a = GATAllocator(_net(), sample=True, seed=_).allocate(state)
        assert a[2] == IDLE and not {0, 2, 3} & set(a.tolist())


def test_idle_only_when_nothing_is_free() -> None:
    inst = random_instance(2, 2, 3)
    held = np.array([1, IDLE, IDLE])
    state = AllocationState(inst.dist, np.array([False, True, True]), held, np.array([True, False]))
    alloc = GATAllocator(_net())
    assert np.allclose(alloc.probabilities(state)[0], [1, 0, 0, 0])
    assert alloc.allocate(state).tolist() == [IDLE, IDLE]


class _LovesIdle(GATAllocatorNet):
    """A network that would always rather wait."""

    def logits(self, ep, h=None, asking_only=False):
        out = super().logits(ep, h)
        out[..., 0] = torch.where(out[..., 0] > -1e8, out[..., 0] + 50.0, out[..., 0])
        return out


def test_idle_never_stalls_the_mission() -> None:
    inst = random_instance(4, 3, 7)
    state = AllocationState(inst.dist, np.zeros(7, bool), np.full(7, IDLE), np.ones(3, bool))
    torch.manual_seed(0)
    net = _LovesIdle().eval()
    a = GATAllocator(net).allocate(state)
    assert a.tolist()[:2] == [IDLE, IDLE] and a[2] != IDLE  # the last asker must fly
    waiting_peer = AllocationState(inst.dist, np.zeros(7, bool), np.full(7, IDLE), np.array([False, True, False]))
    assert GATAllocator(net).allocate(waiting_peer)[1] != IDLE  # peers that hold nothing are not in flight
    held = np.full(7, IDLE, dtype=np.int64)
    held[0] = 0
    peer_flying = AllocationState(inst.dist, np.zeros(7, bool), held, np.array([False, True, False]))
    assert GATAllocator(net).allocate(peer_flying)[1] == IDLE
    res = rollout(GATAllocator(net), inst)
    assert sorted(k for r in res.routes for k in r) == list(range(7))
    d = torch.as_tensor(inst.dist / instance_scale(inst.dist, 3), dtype=torch.float32)[None]
    with torch.no_grad():
        out = run_batch(net, d, 3, sample=False)
    assert float(out.makespan[0]) * instance_scale(inst.dist, 3) == pytest.approx(res.makespan, rel=1e-4)


class _SameFavourite(GATAllocatorNet):
    """A network whose logits make every UAV want task 0 most."""

    def logits(self, ep, h=None, asking_only=False):
        out = super().logits(ep, h)
        bonus = torch.zeros_like(out)
        bonus[..., 1] = 50.0
        bonus[..., 0] = -50.0
        return torch.where(out > -1e8, out + bonus, out)


def test_two_uavs_never_share_a_task_even_when_both_prefer_it() -> None:
    inst = random_instance(3, 4, 6)
    torch.manual_seed(0)
    for sample in (False, True):
        alloc = GATAllocator(_SameFavourite().eval(), sample=sample, seed=0)
        state = AllocationState(inst.dist, np.zeros(6, bool), np.full(6, IDLE), np.ones(4, bool))
        a = alloc.allocate(state)
        assert a[0] == 0 and len(set(a.tolist())) == 4
        res = rollout(GATAllocator(_SameFavourite().eval(), sample=sample, seed=0), inst)
        assert sorted(k for r in res.routes for k in r) == list(range(6))
    d = torch.as_tensor(inst.dist / instance_scale(inst.dist, 4), dtype=torch.float32)[None].repeat(8, 1, 1)
    out = run_batch(_SameFavourite().eval(), d, 4, sample=True)
    assert torch.isfinite(out.makespan).all()


def test_batched_training_env_matches_the_benchmark_rollout() -> None:
    net = _net(3)
    for seed, (n, m) in enumerate([(2, 7), (3, 9), (5, 12)]):
        inst = random_instance(seed, n, m)
        s = instance_scale(inst.dist, n)
        res = rollout(GATAllocator(net), inst)
        d = torch.as_tensor(inst.dist / s, dtype=torch.float32)[None]
        with torch.no_grad():
            batch = run_batch(net, d, n, sample=False)
        assert float(batch.makespan[0]) * s == np.float32(res.makespan) or abs(
            float(batch.makespan[0]) * s - res.makespan
        ) < 1e-3 * max(1.0, res.makespan)
        assert int(batch.steps[0]) == res.steps
