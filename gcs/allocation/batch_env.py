"""Batched, differentiable-policy version of :func:`gcs.allocation.rollout.rollout`.

Runs ``B`` missions of the same size at once in torch, with the same event semantics as
the numpy simulator (epochs at arrivals, UAVs in flight shown at the node they fly to,
ties asked together, idle unless it would stall the mission), so that training optimises exactly
what the benchmark measures. Within an epoch the UAVs that ask are decoded in index
order from one forward pass, each masking the tasks already chosen, so two UAVs never
share a task.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from gcs.allocation.features import EpochBatch
from gcs.allocation.model import NEG, GATAllocatorNet, idle_blocked

_TIE = 1e-6

Teacher = Callable[[int, EpochBatch], np.ndarray]
"""Returns, for episode ``i`` of the batch, the teacher's task per UAV (``-1``: none)."""


@dataclass
class BatchResult:
    """Per-episode outcome (scaled units unless noted).

    Attributes:
        makespan: ``(B,)`` largest distance flown by one UAV.
        total: ``(B,)`` distance flown by all UAVs.
        log_prob: ``(B,)`` sum of log-probabilities of the decoded actions.
        entropy: ``(B,)`` summed entropy of the asking UAVs' distributions.
        imitation: mean cross-entropy to the teacher's choices (0 without a teacher).
        steps: ``(B,)`` moves between nodes of the busiest UAV (the paper's "steps", as in
            :class:`gcs.allocation.rollout.RolloutResult`).
    """

    makespan: torch.Tensor
    total: torch.Tensor
    log_prob: torch.Tensor
    entropy: torch.Tensor
    imitation: torch.Tensor
    steps: torch.Tensor


def run_batch(
    net: GATAllocatorNet,
    dist: torch.Tensor,
    n_uavs: int,
    *,
    sample: bool = True,
    teacher: Teacher | None = None,
    follow_teacher: float = 0.0,
    generator: torch.Generator | None = None,
    temperature: float = 1.0,
    record: list[torch.Tensor] | None = None,
    forced: list[torch.Tensor] | None = None,
    sample_epoch: int | None = None,
) -> BatchResult:
    """Fly ``B`` missions with the policy.

    Args:
        net: the policy.
        dist: ``(B, P, P)`` scaled distances, starts first.
        n_uavs: ``N``.
        sample: sample actions (else argmax).
        teacher: optional labeller for imitation (DAgger: states come from the policy).
        follow_teacher: probability of executing the teacher's action instead (mixing).
        generator: random source for sampling.
        temperature: softmax temperature of sampling (``log_prob`` is of the tempered
            distribution); 1 in training.
        record: when given, one ``(B, N)`` tensor per epoch is appended: the column each
            UAV chose (0 idle, ``k + 1`` task ``k``), ``-1`` for UAVs that did not ask.
        forced: per-epoch choices in ``record``'s format to execute instead of the
            policy's (replaying a recorded mission, which the event semantics reproduce
            exactly); ``imitation`` is then their mean cross-entropy (self-imitation).
        sample_epoch: when given (with ``sample``), only that epoch is sampled and every
            other one is decoded greedily: the missions follow the greedy one up to that
            epoch, try another decision there and finish greedily (rollout improvement).
    """
    b, p, _ = dist.shape
    n, m = n_uavs, p - n_uavs
    ar = torch.arange(b)
    pos = torch.arange(n).repeat(b, 1)
    target = torch.full((b, n), -1, dtype=torch.long)
    clock = torch.zeros(b, n)
    travelled = torch.zeros(b, n)
    moves = torch.zeros(b, n, dtype=torch.long)
    visited = torch.zeros(b, m, dtype=torch.bool)
    held = torch.full((b, m), -1, dtype=torch.long)
    needs = torch.ones(b, n, dtype=torch.bool)
    log_prob = torch.zeros(b)
    entropy = torch.zeros(b)
    imit_sum, imit_count = torch.zeros(()), 0
    now = torch.zeros(b)
    live = torch.ones(b, dtype=torch.bool)
    task_idx = torch.arange(n, p)
    if teacher is not None and hasattr(teacher, "start"):
        teacher.start(b)
    for epoch in range(4 * p):
        if not live.any() or (forced is not None and epoch >= len(forced)):
            break
        rows = torch.where(target < 0, pos, n + target.clamp(min=0))
        idx = torch.cat([rows, task_idx.repeat(b, 1)], dim=1)
        d_ep = torch.gather(dist, 1, idx[:, :, None].expand(-1, -1, p))
        d_ep = torch.gather(d_ep, 2, idx[:, None, :].expand(-1, p, -1))
        ask = needs & live[:, None]
        ep = EpochBatch(d_ep, visited.clone(), held.clone(), ask, travelled.clone())
        logits = net.logits(ep)
        if temperature != 1.0:
            logits = logits / temperature
        labels = None
        if teacher is not None:
            labels = np.stack([teacher(i, ep) if live[i] else np.full(n, -1) for i in range(b)])
        taken = torch.zeros(b, m + 1, dtype=torch.bool)
        assigned = torch.zeros(b, dtype=torch.bool)
        chosen = torch.full((b, n), -1, dtype=torch.long)
        for u in range(n):
            rows_u = ask[:, u]
            if not rows_u.any():
                continue
            lg = logits[:, u].masked_fill(taken, NEG)
            none_left = (lg[:, 1:] <= NEG / 2).all(dim=1, keepdim=True)
            block = idle_blocked(ask, held, u, assigned)[:, None] & ~none_left
            idle_col = torch.where(none_left, torch.zeros_like(lg[:, :1]), lg[:, :1])
            idle_col = idle_col.masked_fill(block, NEG)
            lg = torch.cat([idle_col, lg[:, 1:]], dim=1)
            logp = torch.log_softmax(lg, dim=-1)
            if sample and (sample_epoch is None or epoch == sample_epoch):
                choice = torch.multinomial(logp.exp().detach(), 1, generator=generator).squeeze(1)
            else:
                choice = logp.argmax(dim=-1)
            if labels is not None:
                lab = torch.as_tensor(labels[:, u], dtype=torch.long) + 1
                ok = rows_u & (lab > 0)
                ok &= torch.gather(lg, 1, lab.clamp(min=0)[:, None]).squeeze(1) > NEG / 2
                if ok.any():
                    imit_sum = imit_sum - logp[ok, lab[ok]].sum()
                    imit_count += int(ok.sum())
                    if follow_teacher > 0:
                        swap = ok & (torch.rand(b, generator=generator) < follow_teacher)
                        choice = torch.where(swap, lab, choice)
            if forced is not None:
                want = forced[epoch][:, u]
                ok = rows_u & (want >= 0)
                if ok.any():
                    imit_sum = imit_sum - logp[ok, want[ok]].sum()
                    imit_count += int(ok.sum())
                choice = torch.where(ok, want, choice)
            chosen[:, u] = torch.where(rows_u, choice, chosen[:, u])
            lp = logp[ar, choice]
            log_prob = log_prob + torch.where(rows_u, lp, torch.zeros(()))
            ent = -(logp.exp() * logp.clamp(min=-30)).sum(dim=-1)
            entropy = entropy + torch.where(rows_u, ent, torch.zeros(()))
            pick = rows_u & (choice > 0)
            assigned = assigned | pick
            k = (choice - 1).clamp(min=0)
            taken = taken | (torch.nn.functional.one_hot(choice, m + 1).bool() & pick[:, None])
            leg = dist[ar, pos[:, u], n + k]
            travelled[:, u] = torch.where(pick, travelled[:, u] + leg, travelled[:, u])
            moves[:, u] += pick.long()
            clock[:, u] = torch.where(pick, now + leg, clock[:, u])
            target[:, u] = torch.where(pick, k, target[:, u])
            held[ar[pick], k[pick]] = u
        if record is not None:
            record.append(chosen)
        busy = target >= 0
        now = torch.where(busy, clock, torch.full_like(clock, float("inf"))).min(dim=1).values
        now = torch.where(torch.isfinite(now), now, torch.zeros_like(now))
        arrive = busy & (clock <= now[:, None] + _TIE) & live[:, None]
        needs = arrive | ~busy
        bi, ui = arrive.nonzero(as_tuple=True)
        kk = target[bi, ui]
        visited[bi, kk] = True
        held[bi, kk] = -1
        pos[bi, ui] = n + kk
        target[bi, ui] = -1
        live = ~visited.all(dim=1)
    imitation = imit_sum / max(imit_count, 1)
    return BatchResult(
        travelled.max(dim=1).values, travelled.sum(dim=1), log_prob, entropy, imitation, moves.max(dim=1).values
    )
