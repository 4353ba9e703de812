"""Imitation data: teacher-driven missions with injected mistakes, and the imitation loss.

:func:`collect` flies missions in :class:`~gcs.allocation.env.AllocationEnv` following the
:class:`~gcs.allocation.training.teacher.PlanTeacher`, except that with probability ``noise`` an
asking UAV takes a random one of its few nearest free tasks instead; the teacher then
re-plans from the state that mistake produced, so the data covers recoveries (DART-style
noise injection, far cheaper than running the network in the loop). Every epoch yields
one sample: the state and the teacher's task for each asking UAV (``-1``: idle, i.e. the
teacher's plan has nothing left for that UAV and its peers will finish).

With a ``student`` (DAgger proper), the student's own greedy decisions are flown instead
(the teacher's with probability ``beta`` at each epoch) and every state it reaches is
labelled by the teacher, which re-plans from there: the data then covers the states the
student's own mistakes lead to, which is where a greedy-decoded policy loses its makespan.

:func:`imitation_loss` is the cross-entropy of the network's per-UAV softmax to those
labels (idle included), with the tasks of lower-index askers masked and the stall rule
applied as at decoding time.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from gcs.allocation.base import IDLE, AllocationState
from gcs.allocation.env import AllocationEnv, EnvConfig
from gcs.allocation.features import EpochBatch, from_state
from gcs.allocation.instance import AllocationInstance
from gcs.allocation.model import NEG, GATAllocatorNet, idle_blocked
from gcs.allocation.training.teacher import PlanTeacher


@dataclass
class Sample:
    """One labelled decision epoch (scaled units)."""

    epoch: EpochBatch
    labels: np.ndarray


Student = Callable[[AllocationState], np.ndarray]
"""The student's assignment for a state (scaled units), as :meth:`GATAllocator.allocate`."""


def student_of(net: GATAllocatorNet) -> Student:
    """Greedy decisions of ``net`` (evaluated in eval mode, training mode restored)."""
    from gcs.allocation.gat_allocator import GATAllocator

    def act(state: AllocationState) -> np.ndarray:
        was = net.training
        alloc = GATAllocator(net)
        alloc._scale = 1.0
        try:
            return alloc.allocate(state)
        finally:
            net.train(was)

    return act


def collect(
    dist: np.ndarray,
    n_uavs: int,
    teacher: PlanTeacher,
    rng: np.random.Generator,
    noise: float,
    student: Student | None = None,
    beta: float = 0.0,
) -> list[Sample]:
    """Samples of one mission on scaled distances ``dist``.

    Args:
        dist: scaled distances, starts first.
        n_uavs: ``N``.
        teacher: the labeller (re-plans whenever the flown actions leave its plan).
        rng: random source.
        noise: probability that an asking UAV takes one of its three nearest free tasks
            instead of the executed action.
        student: when given, its decisions are flown (DAgger), else the teacher's.
        beta: with a student, probability per epoch of flying the teacher's decision.
    """
    env, state = _start(dist, n_uavs, teacher)
    out: list[Sample] = []
    done = False
    while not done:
        labels = teacher.label(0, state)
        if state.needs.any():
            out.append(Sample(from_state(state, 1.0), labels.copy()))
        action = np.where(state.needs & (labels >= 0), labels, IDLE)
        if student is not None and state.needs.any() and rng.random() >= beta:
            action = np.asarray(student(state), dtype=np.int64)
        free = state.available()
        for u in np.flatnonzero(state.needs):
            if action[u] == IDLE or rng.random() >= noise:
                continue
            others = set(action[state.needs].tolist()) - {action[u]}
            cand = [k for k in np.argsort(state.dist[u, n_uavs:]) if free[k] and k not in others][:3]
            if cand:
                action[u] = int(rng.choice(cand))
        state, _, done, _ = env.step(action)
    return out


def first_epoch(dist: np.ndarray, n_uavs: int, teacher: PlanTeacher) -> Sample:
    """The labelled first decision epoch of a mission on ``dist`` (every UAV asks).

    The first epoch places every UAV at once and decides the split of the hall between
    them; one mission yields one such sample among tens of later ones, while most of the
    greedy policy's makespan loss is made there (weights README), so training adds extra
    ones at the price of a single teacher plan each.
    """
    _, state = _start(dist, n_uavs, teacher)
    return Sample(from_state(state, 1.0), teacher.label(0, state).copy())


def _start(dist: np.ndarray, n_uavs: int, teacher: PlanTeacher) -> tuple[AllocationEnv, AllocationState]:
    """A fresh mission on ``dist`` and its first state, with the teacher's plan cleared."""
    env = AllocationEnv(AllocationInstance(dist.astype(np.float64), n_uavs), EnvConfig())
    teacher.start(1)
    return env, env.reset()


def stack(samples: list[Sample]) -> tuple[EpochBatch, torch.Tensor]:
    """One batch (all samples of the same size) and its ``(B, N)`` labels."""
    fields = ("dist", "visited", "held", "needs", "travelled")
    ep = EpochBatch(*(torch.cat([getattr(s.epoch, f) for s in samples]) for f in fields))
    labels = torch.as_tensor(np.stack([s.labels for s in samples]), dtype=torch.long)
    return ep, labels


def imitation_loss(net: GATAllocatorNet, ep: EpochBatch, labels: torch.Tensor) -> tuple[torch.Tensor, float]:
    """Mean cross-entropy to the teacher's task over labelled (epoch, UAV) pairs, and the
    top-1 agreement with the labels."""
    logits = net.logits(ep)
    b, n, k = logits.shape
    taken = torch.zeros(b, k, dtype=torch.bool)
    assigned = torch.zeros(b, dtype=torch.bool)
    losses, hits = [], []
    for u in range(n):
        lab = labels[:, u]
        ok = ep.needs[:, u]
        lg = logits[:, u].masked_fill(taken, NEG)
        none_left = (lg[:, 1:] <= NEG / 2).all(dim=1, keepdim=True)
        block = idle_blocked(ep.needs, ep.held, u, assigned)[:, None] & ~none_left
        idle_col = torch.where(none_left, torch.zeros_like(lg[:, :1]), lg[:, :1]).masked_fill(block, NEG)
        lg = torch.cat([idle_col, lg[:, 1:]], dim=1)
        ok = ok & (torch.gather(lg, 1, (lab + 1).clamp(min=0)[:, None]).squeeze(1) > NEG / 2)
        if ok.any():
            logp = torch.log_softmax(lg[ok], dim=-1)
            target = lab[ok] + 1
            losses.append(-logp.gather(1, target[:, None]).squeeze(1))
            hits.append((logp.argmax(dim=-1) == target).float())
        task = ep.needs[:, u] & (lab >= 0)
        onehot = torch.nn.functional.one_hot((lab + 1).clamp(min=0), k).bool() & task[:, None]
        taken = taken | onehot
        assigned = assigned | task
    if not losses:
        return torch.zeros((), requires_grad=True), 0.0
    return torch.cat(losses).mean(), float(torch.cat(hits).mean())
