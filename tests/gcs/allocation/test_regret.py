"""Exact first-move regrets of small two-UAV states, and the imitation loss that uses them."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.allocation.base import IDLE, AllocationState
from gcs.allocation.env import AllocationEnv, EnvConfig
from gcs.allocation.features import from_state, instance_scale
from gcs.allocation.greedy import GreedyAllocator
from gcs.allocation.imitation import Sample, imitation_loss, stack
from gcs.allocation.instance import AllocationInstance
from gcs.allocation.model import GATAllocatorNet
from gcs.allocation.reference import solve_exact
from gcs.allocation.regret import exact_regrets
from tests.gcs.allocation.strategies import random_instance


def _best_after(state: AllocationState, commits: dict[int, int]) -> float:
    """Optimal makespan once the given UAVs have committed to the given first tasks."""
    free = [int(k) for k in np.flatnonzero(state.available())]
    s2t = state.uav_to_task()[:, free].copy()
    t2t = state.task_to_task()[np.ix_(free, free)]
    off = state.travelled.copy()
    drop = []
    for u, k in commits.items():
        j = free.index(k)
        off[u] += s2t[u, j]
        s2t[u] = t2t[j]
        drop.append(j)
    keep = [i for i in range(len(free)) if i not in drop]
    if not keep:
        return float(off.max())
    return solve_exact(s2t[:, keep], t2t[np.ix_(keep, keep)], off).makespan


def _states(inst: AllocationInstance) -> list[tuple[AllocationState, np.ndarray]]:
    """Every epoch of a greedy mission, with the greedy assignment as labels."""
    env = AllocationEnv(inst, EnvConfig())
    state, done, greedy, out = env.reset(), False, GreedyAllocator(), []
    while not done:
        a = greedy.allocate(state)
        out.append((state, np.where(a == IDLE, -1, a)))
        state, _, done, _ = env.step(a)
    return out


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 10_000), n_tasks=st.integers(2, 7))
def test_regrets_match_brute_force(seed: int, n_tasks: int) -> None:
    for state, labels in _states(random_instance(seed, 2, n_tasks)):
        reg = exact_regrets(state, labels)
        if not state.available().any():
            assert reg is None
            continue
        commits: dict[int, int] = {}
        for u in np.flatnonzero(state.needs):
            values = {int(k): _best_after(state, {**commits, u: int(k)}) for k in np.flatnonzero(state.available())}
            values = {k: v for k, v in values.items() if k not in commits.values()}
            best = min(values.values())
            for k, v in values.items():
                assert reg[u, k] == pytest.approx(v / best - 1.0, abs=1e-9)
            assert np.nanmin(reg[u]) == pytest.approx(0.0, abs=1e-12)
            if labels[u] >= 0:
                commits[u] = int(labels[u])
        idle = ~state.needs
        assert np.isnan(reg[idle]).all()


def test_regrets_out_of_scope() -> None:
    three = AllocationEnv(random_instance(1, 3, 6), EnvConfig()).reset()
    assert exact_regrets(three, np.zeros(3, dtype=np.int64)) is None
    many = AllocationEnv(random_instance(2, 2, 14), EnvConfig()).reset()
    assert exact_regrets(many, np.zeros(2, dtype=np.int64)) is None


def test_regret_loss_lowers_the_expected_regret() -> None:
    inst = random_instance(3, 2, 8)
    scaled = AllocationInstance(inst.dist / instance_scale(inst.dist, 2), 2)
    samples = []
    for state, labels in _states(scaled):
        reg = exact_regrets(state, labels)
        if reg is not None:
            samples.append(Sample(from_state(state, 1.0), labels, reg))
    ep, labels, regrets = stack(samples)
    assert regrets is not None and torch.isfinite(regrets).any()
    torch.manual_seed(0)
    net = GATAllocatorNet(features=3).train()
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)

    def expected_regret() -> float:
        net.eval()
        with torch.no_grad():
            p = torch.softmax(net.logits(ep)[..., 1:], dim=-1)
        net.train()
        known = torch.isfinite(regrets)
        return float((p * torch.where(known, regrets, 0.0)).sum(-1)[known.any(-1)].mean())

    before = expected_regret()
    for _ in range(40):
        loss, _ = imitation_loss(net, ep, labels, regrets, temperature=0.02, regret_weight=10.0)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert torch.isfinite(loss)
    assert expected_regret() < 0.5 * before
