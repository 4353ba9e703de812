"""Batched decoding of whole missions with the GAT policy, and POMO-style multi-start decoding.

:func:`run_batch` flies ``B`` missions of one size at once in torch, with the event
semantics of :class:`gcs.allocation.env.AllocationEnv` (epochs at arrivals, UAVs in flight
shown at the node they fly to, ties asked together, idle unless it would stall the
mission). Within an epoch the asking UAVs are decoded in index order from one forward
pass, each masking the tasks already chosen, so two UAVs never share a task. Training
(:mod:`gcs.allocation.training`) uses it with sampling and gradients; the runtime uses it
without.

:func:`multi_start` is the POMO decoding (Kwon et al., 2020, "POMO: Policy Optimization
with Multiple Optima"): one deterministic greedy rollout per start, all batched so that
each decision step is one forward pass over every rollout, and the best is kept. A start
is a forced first move (one asking UAV, one free task): the greedy policy loses most of
its makespan at the first epoch, where every UAV is placed at once, so forcing it explores
exactly where greedy decoding commits. Instance augmentations multiply the rollouts:

- permutations of the UAVs (the rows of the distance matrix): they change the decoding
  order within an epoch, hence which asker gets a contested task;
- reflections and rotations of the hall's coordinates, POMO's x8 augmentation, are *not*
  used: the network sees only shortest-path distances (:mod:`gcs.allocation.features`),
  which they leave unchanged, so they would repeat the same rollouts.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from gcs.allocation.features import EpochBatch
from gcs.allocation.model import NEG, GATAllocatorNet, idle_blocked

_TIE = 1e-6


@dataclass
class BatchResult:
    """Per-episode outcome (scaled units unless noted).

    Attributes:
        makespan: ``(B,)`` largest distance flown by one UAV (offsets included).
        total: ``(B,)`` distance flown by all UAVs (offsets included).
        log_prob: ``(B,)`` sum of log-probabilities of the decoded actions.
        entropy: ``(B,)`` summed entropy of the asking UAVs' distributions.
        steps: ``(B,)`` moves between nodes of the busiest UAV (the paper's "steps", as in
            :class:`gcs.allocation.training.rollout.RolloutResult`).
        order: ``(B, M)`` when each task was given out (a running count; -1 never).
        owner: ``(B, M)`` the UAV it was given to (-1 never).
        step_s: wall time of every decision step (one forward pass and its decoding).
        complete: ``(B,)`` every task was visited within the horizon.
        epochs: ``(B,)`` decision epochs of each mission (the environment steps it took).
    """

    makespan: torch.Tensor
    total: torch.Tensor
    log_prob: torch.Tensor
    entropy: torch.Tensor
    steps: torch.Tensor
    order: torch.Tensor
    owner: torch.Tensor
    step_s: list[float] = field(default_factory=list)
    complete: torch.Tensor | None = None
    epochs: torch.Tensor | None = None


def routes_of(order: np.ndarray, owner: np.ndarray, n_uavs: int) -> list[list[int]]:
    """Routes from the per-task assignment counter and owner of one episode."""
    out: list[list[int]] = [[] for _ in range(n_uavs)]
    for k in np.argsort(order, kind="stable"):
        if owner[k] >= 0:
            out[int(owner[k])].append(int(k))
    return out


class DeadlineError(RuntimeError):
    """The ``time.perf_counter()`` deadline passed before the missions were flown."""


def run_batch(
    net: GATAllocatorNet,
    dist: torch.Tensor,
    n_uavs: int,
    *,
    sample: bool = True,
    generator: torch.Generator | None = None,
    temperature: float = 1.0,
    offsets: torch.Tensor | None = None,
    forced: tuple[torch.Tensor, torch.Tensor] | None = None,
    in_flight: tuple[torch.Tensor, torch.Tensor] | None = None,
    deadline: float | None = None,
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
        offsets: ``(B, N)`` scaled distance each UAV has already flown (default zeros), as
            :meth:`gcs.allocation.env.AllocationEnv.reset`'s ``offsets``.
        forced: ``(uav, task)`` index tensors of shape ``(B,)``: at the first epoch UAV
            ``uav[b]`` takes task ``task[b]`` (-1: no forced move in that episode); the
            multi-start decoding's starts.
        in_flight: ``(held, busy)``: ``(B, M)`` the UAV flying to each task (-1 none) and
            ``(B, N)`` the scaled time until each UAV is free: a mission that starts
            mid-way, with those UAVs arriving at their tasks later (their legs already
            in ``offsets``) and only the others asking at the first epoch.
        deadline: a ``time.perf_counter()`` instant checked before every decision step.

    Raises:
        DeadlineError: when ``deadline`` passes first.
    """
    b, p, _ = dist.shape
    n, m = n_uavs, p - n_uavs
    ar = torch.arange(b)
    pos = torch.arange(n).repeat(b, 1)
    target = torch.full((b, n), -1, dtype=torch.long)
    clock = torch.zeros(b, n)
    travelled = torch.zeros(b, n) if offsets is None else offsets.clone().float()
    moves = torch.zeros(b, n, dtype=torch.long)
    visited = torch.zeros(b, m, dtype=torch.bool)
    held = torch.full((b, m), -1, dtype=torch.long)
    needs = torch.ones(b, n, dtype=torch.bool)
    order = torch.full((b, m), -1, dtype=torch.long)
    owner = torch.full((b, m), -1, dtype=torch.long)
    log_prob = torch.zeros(b)
    entropy = torch.zeros(b)
    now = torch.zeros(b)
    live = torch.ones(b, dtype=torch.bool)
    task_idx = torch.arange(n, p)
    if in_flight is not None:
        held = in_flight[0].clone().long()
        hb, hk = (held >= 0).nonzero(as_tuple=True)
        target[hb, held[hb, hk]] = hk
        clock = torch.where(target >= 0, in_flight[1].float(), clock)
        needs = target < 0
    step_s: list[float] = []
    epochs = torch.zeros(b, dtype=torch.long)
    count = 0
    for epoch in range(4 * p):
        if not live.any():
            break
        if deadline is not None and time.perf_counter() > deadline:
            raise DeadlineError(f"decoding {b} missions of {n}x{m}: deadline passed after {epoch} decision steps")
        t0 = time.perf_counter()
        rows = torch.where(target < 0, pos, n + target.clamp(min=0))
        idx = torch.cat([rows, task_idx.repeat(b, 1)], dim=1)
        d_ep = torch.gather(dist, 1, idx[:, :, None].expand(-1, -1, p))
        d_ep = torch.gather(d_ep, 2, idx[:, None, :].expand(-1, p, -1))
        ask = needs & live[:, None]
        epochs += live.long()
        ep = EpochBatch(d_ep, visited.clone(), held.clone(), ask, travelled.clone())
        logits = net.logits(ep, asking_only=True)
        if temperature != 1.0:
            logits = logits / temperature
        taken = torch.zeros(b, m + 1, dtype=torch.bool)
        force_u = force_k = None
        if forced is not None and epoch == 0:
            force_u, force_k = forced
            on = force_k >= 0
            # reserve the forced task so that an earlier asker in decoding order cannot take it
            taken[ar[on], force_k[on] + 1] = True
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
            policy = rows_u
            if force_u is not None:
                mine = (force_u == u) & (force_k >= 0) & rows_u
                choice = torch.where(mine, force_k + 1, choice)
                policy = rows_u & ~mine  # a forced start is not the policy's choice: no log-prob
            lp = logp[ar, choice]
            log_prob = log_prob + torch.where(policy, lp, torch.zeros(()))
            ent = -(logp.exp() * logp.clamp(min=-30)).sum(dim=-1)
            entropy = entropy + torch.where(policy, ent, torch.zeros(()))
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
            order[ar[pick], k[pick]] = count
            owner[ar[pick], k[pick]] = u
            count += 1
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
        step_s.append(time.perf_counter() - t0)
    return BatchResult(
        travelled.max(dim=1).values,
        travelled.sum(dim=1),
        log_prob,
        entropy,
        moves.max(dim=1).values,
        order,
        owner,
        step_s,
        visited.all(dim=1),
        epochs,
    )


# ------------------------------------------------------------------------ multi-start


def uav_permutations(n_uavs: int, count: int) -> list[tuple[int, ...]]:
    """The identity and up to ``count - 1`` more UAV orders: every rotation first (each UAV
    decoded first once), then the other permutations in lexicographic order."""
    rots = [tuple((i + r) % n_uavs for i in range(n_uavs)) for r in range(n_uavs)]
    rest = [q for q in itertools.permutations(range(n_uavs)) if q not in rots]
    return (rots + rest)[: max(1, count)]


def starts(
    n_uavs: int, n_tasks: int, mode: str = "tasks", uavs: list[int] | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Forced first moves ``(uav, task)``, one per start.

    ``tasks``: the first of ``uavs`` (default UAV 0, the first decoded) takes each task in
    turn (``M`` starts, POMO's one start per first node); ``pairs``: every (UAV of
    ``uavs``, task) pair (``len(uavs) x M`` starts; default every UAV). Both end with one
    unforced start (task -1): the plain greedy rollout, in which an asker may also wait,
    so the best start is never worse than one greedy rollout.

    Raises:
        ValueError: for another mode.
    """
    uavs = list(range(n_uavs)) if uavs is None else list(uavs)
    none = (torch.tensor([uavs[0]]), torch.tensor([-1]))
    if mode == "tasks":
        su, sk = torch.full((n_tasks,), uavs[0], dtype=torch.long), torch.arange(n_tasks)
        return torch.cat([su, none[0]]), torch.cat([sk, none[1]])
    if mode == "pairs":
        uu, kk = torch.meshgrid(torch.as_tensor(uavs), torch.arange(n_tasks), indexing="ij")
        return torch.cat([uu.reshape(-1), none[0]]), torch.cat([kk.reshape(-1), none[1]])
    raise ValueError(f"multi-start mode {mode!r}: choose 'tasks' or 'pairs'")


@dataclass
class MultiStartPlan:
    """The best of the multi-start rollouts, in the caller's UAV order.

    Attributes:
        routes: task indices each UAV visits, in order.
        makespan: its makespan (the caller's units: ``scale`` x scaled).
        total: its total distance (same units).
        rollouts: rollouts decoded (starts x augmentations).
        step_s: wall time of every batched decision step.
        wall_s: wall time of the whole decoding.
    """

    routes: list[list[int]]
    makespan: float
    total: float
    rollouts: int
    step_s: list[float]
    wall_s: float


@torch.no_grad()
def multi_start(
    net: GATAllocatorNet,
    dist: np.ndarray,
    n_uavs: int,
    scale: float,
    *,
    offsets: np.ndarray | None = None,
    augment: int = 1,
    mode: str = "tasks",
    askers: np.ndarray | None = None,
    held: np.ndarray | None = None,
    busy: np.ndarray | None = None,
    deadline: float | None = None,
) -> MultiStartPlan:
    """Greedy rollouts from every start (and ``augment`` UAV orders), one batch; the best.

    Args:
        net: the policy (call ``eval()`` first).
        dist: ``(N+M, N+M)`` costs, UAV rows first.
        n_uavs: ``N``.
        scale: the feature unit (:func:`gcs.allocation.features.instance_scale`).
        offsets: ``(N,)`` cost each UAV has already flown (counted in the makespan).
        augment: UAV orders (1: none; at most ``N!``).
        mode: starts, see :func:`starts`.
        askers: ``(N,)`` the UAVs asking now (default all): only they get forced first
            moves, as only their decisions are taken from the plan at once.
        held: ``(M,)`` the UAV flying to each task (-1: free), for a plan made mid-mission;
            those tasks are not in the routes.
        busy: ``(N,)`` time until each UAV flying to a ``held`` task arrives (caller's units).
        deadline: ``time.perf_counter()`` instant; :class:`DeadlineError` when it passes.

    Raises:
        ValueError: for a bad ``mode`` or ``augment`` below 1.
        DeadlineError: when ``deadline`` passes first.
    """
    if augment < 1:
        raise ValueError(f"augment must be at least 1 (UAV orders), got {augment}")
    t0 = time.perf_counter()
    n = n_uavs
    m = dist.shape[0] - n
    off = np.zeros(n) if offsets is None else np.asarray(offsets, dtype=np.float64)
    h_in = np.full(m, -1) if held is None else np.asarray(held, dtype=np.int64)
    if not (h_in < 0).any():  # nothing free to give out
        return MultiStartPlan([[] for _ in range(n)], float(off.max()), float(off.sum()), 0, [], 0.0)
    perms = uav_permutations(n, augment)
    asking = list(range(n)) if askers is None else [int(u) for u in np.flatnonzero(askers)] or list(range(n))
    ds, os_, fu, fk, hs, bs = [], [], [], [], [], []
    b_in = np.zeros(n) if busy is None else np.asarray(busy, dtype=np.float64)
    for perm in perms:
        # the forced UAVs, renamed into this order (row j of the permuted matrix is UAV perm[j])
        where = {u: j for j, u in enumerate(perm)}
        su, sk = starts(n, m, mode, sorted(where[u] for u in asking))
        open_ = (sk < 0) | torch.as_tensor(h_in < 0)[sk.clamp(min=0)]  # a task a UAV flies to is no start
        su, sk = su[open_], sk[open_]
        idx = np.concatenate([np.asarray(perm), np.arange(n, n + m)])
        ds.append(torch.as_tensor(dist[np.ix_(idx, idx)] / scale, dtype=torch.float32))
        os_.append(torch.as_tensor(off[list(perm)] / scale, dtype=torch.float32))
        hs.append(torch.as_tensor([where[int(u)] if u >= 0 else -1 for u in h_in], dtype=torch.long))
        bs.append(torch.as_tensor(b_in[list(perm)] / scale, dtype=torch.float32))
        fu.append(su)
        fk.append(sk)
    k = len(fu[0])
    d = torch.stack(ds).repeat_interleave(k, dim=0)
    o = torch.stack(os_).repeat_interleave(k, dim=0)
    flight = None
    if held is not None:
        flight = (torch.stack(hs).repeat_interleave(k, dim=0), torch.stack(bs).repeat_interleave(k, dim=0))
    forced = (torch.cat(fu), torch.cat(fk))
    res = run_batch(net, d, n, sample=False, offsets=o, forced=forced, in_flight=flight, deadline=deadline)
    mk = res.makespan.numpy().astype(np.float64)
    tot = res.total.numpy().astype(np.float64)
    mk = np.where(res.complete.numpy(), mk, np.inf)
    best = int(np.lexsort((tot, np.round(mk, 6)))[0])
    perm = perms[best // k]
    local = routes_of(res.order[best].numpy(), res.owner[best].numpy(), n)
    routes: list[list[int]] = [[] for _ in range(n)]
    for j, u in enumerate(perm):
        routes[u] = local[j]
    return MultiStartPlan(
        routes, float(mk[best] * scale), float(tot[best] * scale), len(mk), res.step_s, time.perf_counter() - t0
    )
