"""Batched, differentiable-policy version of :func:`gcs.allocation.training.rollout.rollout`.

Runs ``B`` missions of the same size at once in torch, with the same event semantics as
the numpy simulator (epochs at arrivals, UAVs in flight shown at the node they fly to,
ties asked together, idle unless it would stall the mission), so that training optimises exactly
what the benchmark measures. Within an epoch the UAVs that ask are decoded in index
order from one forward pass, each masking the tasks already chosen, so two UAVs never
share a task.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from gcs.allocation.features import EpochBatch
from gcs.allocation.model import NEG, GATAllocatorNet, idle_blocked

_TIE = 1e-6


@dataclass
class BatchResult:
    """Per-episode outcome (scaled units unless noted).

    Attributes:
        makespan: ``(B,)`` largest distance flown by one UAV.
        total: ``(B,)`` distance flown by all UAVs.
        log_prob: ``(B,)`` sum of log-probabilities of the decoded actions.
        entropy: ``(B,)`` summed entropy of the asking UAVs' distributions.
        steps: ``(B,)`` moves between nodes of the busiest UAV (the paper's "steps", as in
            :class:`gcs.allocation.training.rollout.RolloutResult`).
    """

    makespan: torch.Tensor
    total: torch.Tensor
    log_prob: torch.Tensor
    entropy: torch.Tensor
    steps: torch.Tensor


def run_batch(
    net: GATAllocatorNet,
    dist: torch.Tensor,
    n_uavs: int,
    *,
    sample: bool = True,
    generator: torch.Generator | None = None,
    temperature: float = 1.0,
) -> BatchResult:
    """Fly ``B`` missions with the policy.

    Args:
        net: the policy.
        dist: ``(B, P, P)`` scaled distances, starts first.
        n_uavs: ``N``.
        sample: sample actions (else argmax).
        generator: random source for sampling.
        temperature: softmax temperature of sampling (``log_prob`` is of the tempered
            distribution); 1 in training.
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
    now = torch.zeros(b)
    live = torch.ones(b, dtype=torch.bool)
    task_idx = torch.arange(n, p)
    for _ in range(4 * p):
        if not live.any():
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
        taken = torch.zeros(b, m + 1, dtype=torch.bool)
        assigned = torch.zeros(b, dtype=torch.bool)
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
            if sample:
                choice = torch.multinomial(logp.exp().detach(), 1, generator=generator).squeeze(1)
            else:
                choice = logp.argmax(dim=-1)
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
    return BatchResult(travelled.max(dim=1).values, travelled.sum(dim=1), log_prob, entropy, moves.max(dim=1).values)
