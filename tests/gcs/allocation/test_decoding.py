"""Batched and multi-start decoding: the dense GAT layer, the starts, augmentation, the allocator."""

from __future__ import annotations

import time

import numpy as np
import pytest
import torch

from gcs.allocation.decoding import DeadlineError, multi_start, run_batch, starts, uav_permutations
from gcs.allocation.features import EpochBatch, graph_edges, instance_scale
from gcs.allocation.gat_allocator import GATAllocator
from gcs.allocation.instance import AllocationInstance, generated
from gcs.allocation.model import GATAllocatorNet, dense_gat
from gcs.allocation.registry import make_allocator
from gcs.allocation.training.rollout import rollout, route_costs


def _epoch(b: int, n: int, m: int, seed: int = 0) -> EpochBatch:
    g = torch.Generator().manual_seed(seed)
    p = n + m
    dist = torch.rand(b, p, p, generator=g) * 3  # asymmetric on purpose: checks the edge direction
    visited = torch.rand(b, m, generator=g) < 0.2
    needs = torch.rand(b, n, generator=g) < 0.6
    needs[:, 0] = True
    return EpochBatch(dist, visited, torch.full((b, m), -1), needs, torch.rand(b, n, generator=g))


def test_dense_gat_is_gatconv_on_the_complete_graph() -> None:
    torch.manual_seed(1)
    net = GATAllocatorNet().eval()
    ep = _epoch(3, 3, 7)
    x = torch.randn(3, 10, 64)
    ei, ea = graph_edges(ep)
    ref = net.gat1(x.reshape(30, 64), ei, ea).reshape(3, 10, -1)
    assert torch.allclose(dense_gat(net.gat1, x, ep.dist), ref, atol=1e-5)


def test_asking_only_logits_match_on_the_askers() -> None:
    torch.manual_seed(2)
    net = GATAllocatorNet().eval()
    ep = _epoch(4, 4, 9, seed=3)
    full, part = net.logits(ep), net.logits(ep, asking_only=True)
    ask = ep.needs
    assert torch.allclose(full[ask], part[ask], atol=1e-5)
    assert (part[~ask][:, 1:] <= -1e8).all()  # the rows decoding never reads: every task masked


def _instance(n: int, m: int, seed: int) -> AllocationInstance:
    return generated(seed, n, m)


def test_multi_start_plan_is_the_best_forced_rollout() -> None:
    gat = GATAllocator.load()
    inst = _instance(3, 9, 31)
    s = instance_scale(inst.dist, 3)
    plan = multi_start(gat.net, inst.dist, 3, s)
    assert plan.rollouts == 10  # 9 first tasks and the unforced greedy rollout
    assert sorted(k for r in plan.routes for k in r) == list(range(9))
    costs = route_costs(inst, plan.routes)
    assert costs.max() == pytest.approx(plan.makespan, rel=1e-5)
    # every start flown alone: the plan is the cheapest of them
    d = torch.as_tensor(inst.dist / s, dtype=torch.float32)[None]
    single = []
    for k in range(9):
        forced = (torch.tensor([0]), torch.tensor([k]))
        res = run_batch(gat.net, d, 3, sample=False, forced=forced)
        single.append(float(res.makespan[0]) * s)
        assert int(res.owner[0, k]) == 0 and int(res.order[0, k]) == 0  # UAV 0 took task k first
    greedy = run_batch(gat.net, d, 3, sample=False)
    single.append(float(greedy.makespan[0]) * s)
    assert plan.makespan == pytest.approx(min(single), rel=1e-5)


def test_pairs_and_uav_orders_map_back_to_the_callers_uavs() -> None:
    gat = GATAllocator.load()
    inst = _instance(3, 8, 32)
    s = instance_scale(inst.dist, 3)
    offsets = np.array([0.0, 2.0, 5.0])
    plan = multi_start(gat.net, inst.dist, 3, s, offsets=offsets, augment=6, mode="pairs")
    assert plan.rollouts == 6 * (3 * 8 + 1)
    costs = route_costs(inst, plan.routes) + offsets
    assert costs.max() == pytest.approx(plan.makespan, rel=1e-5)
    base = multi_start(gat.net, inst.dist, 3, s, offsets=offsets, mode="pairs")
    assert plan.makespan <= base.makespan + 1e-6  # the identity order is one of the six
    only = multi_start(gat.net, inst.dist, 3, s, offsets=offsets, mode="pairs", askers=np.array([0, 1, 0], bool))
    assert only.rollouts == 8 + 1  # one asker: its 8 first moves, and no forced move
    assert uav_permutations(3, 8) == [(0, 1, 2), (1, 2, 0), (2, 0, 1), (0, 2, 1), (1, 0, 2), (2, 1, 0)]


def test_bad_options_and_deadline_raise() -> None:
    gat = GATAllocator.load()
    inst = _instance(2, 6, 33)
    with pytest.raises(ValueError, match="multi-start mode 'first'"):
        starts(2, 6, "first")
    with pytest.raises(ValueError, match="augment must be at least 1"):
        multi_start(gat.net, inst.dist, 2, 1.0, augment=0)
    with pytest.raises(DeadlineError, match="deadline passed"):
        multi_start(gat.net, inst.dist, 2, 1.0, deadline=time.perf_counter() - 1.0)


@pytest.mark.parametrize("name", ["gat-ms", "gat-ms-aug"])
def test_multi_start_allocator_flies_its_plan_and_beats_one_rollout(name: str) -> None:
    greedy = make_allocator("gat")
    ms = make_allocator(name)
    wins = 0
    for seed in range(40, 46):
        inst = _instance(2, 10, seed)
        one = rollout(greedy, inst)
        many = rollout(ms, inst)  # strict mode: every planned move is legal
        assert ms.plans_s and len(ms.plan_steps_s) >= many.epochs - 1
        assert many.makespan == pytest.approx(route_costs(inst, many.routes).max())
        wins += many.makespan < one.makespan - 1e-6
        assert many.makespan <= one.makespan + 1e-6, seed
    assert wins >= 1


def test_multi_start_allocator_replans_when_the_tasks_change() -> None:
    from gcs.allocation.base import IDLE, AllocationState

    inst = _instance(2, 6, 34)
    alloc = make_allocator("gat-ms")
    alloc.reset()
    m = inst.n_tasks
    state = AllocationState(inst.dist, np.zeros(m, bool), np.full(m, IDLE), np.ones(2, bool))
    first = alloc.allocate(state)
    assert len(alloc.plans_s) == 1 and (first >= 0).all()
    # the operator completed two other tasks meanwhile: the plan no longer matches, so it replans
    visited = np.zeros(m, bool)
    others = [k for k in range(m) if k not in first][:2]
    visited[others] = True
    visited[first] = True
    again = AllocationState(inst.dist, visited, np.full(m, IDLE), np.ones(2, bool))
    second = alloc.allocate(again)
    assert len(alloc.plans_s) == 2
    assert all(k == IDLE or not visited[k] for k in second)


def test_a_mid_mission_plan_lets_the_uavs_in_flight_arrive_first() -> None:
    gat = GATAllocator.load()
    inst = _instance(2, 6, 35)
    # UAV 1 flies to task 0: its row is that task's node and the leg is in its offset
    idx = np.array([0, 2, 2, 3, 4, 5, 6, 7])
    dist = inst.dist[np.ix_(idx, idx)]
    offsets = np.array([0.0, inst.dist[1, 2]])
    held = np.array([1, -1, -1, -1, -1, -1])
    s = instance_scale(inst.dist, 2)
    plan = multi_start(
        gat.net, dist, 2, s, offsets=offsets, askers=np.array([True, False]), held=held, busy=np.array([0.0, 2.0])
    )
    assert sorted(k for r in plan.routes for k in r) == [1, 2, 3, 4, 5]  # task 0 is UAV 1's already
    assert plan.rollouts == 5 + 1  # UAV 0's five free first moves and the unforced rollout
    costs = route_costs(AllocationInstance(dist, 2), plan.routes) + offsets
    assert costs.max() == pytest.approx(plan.makespan, rel=1e-5)


def test_replanning_at_every_epoch_keeps_the_paper_claim_on_the_demo_layout() -> None:
    from coopsar.scenario import load_scenario, shipped_scenario
    from gcs.allocation.instance import from_scenario

    inst = from_scenario(load_scenario(shipped_scenario("demo")))
    classical = min(rollout(make_allocator(b), inst).makespan for b in ("greedy", "auction", "matching"))
    replan = rollout(make_allocator("gat-ms-replan"), inst)
    assert replan.makespan <= classical + 1e-6
    assert replan.makespan <= rollout(make_allocator("gat-ms"), inst).makespan + 1e-6
