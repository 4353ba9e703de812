"""Graph features of a decision epoch, batched, shared by training and inference.

Node features (paper's ``[visited, self, peer]`` extended with the facts a makespan
objective needs):

``[visited, asking (the "self" UAV), held-by/occupied-by-peer, is_uav, relative
distance flown, share of tasks left]``

Edge features: the shortest-path distance ``d_ij`` divided by the instance scale, on the
fully connected graph with self-loops (distance 0). Pair features of every (UAV, task), fed to the scoring MLP with the
two embeddings: ``[d_nk, arrival_nk, arrival_nk - best peer arrival at k, distance from k
to its nearest other free task]`` (all in scale units, arrival = distance flown + d_nk).
The scale is the mean start-to-task distance of the instance, so one model serves halls of
any size.

Feature set 2 (``version=2``, :data:`NODE_DIMS` / :data:`PAIR_DIMS`) adds the facts a
partition of the tasks between the UAVs hinges on, all cheap to compute per epoch:

- task nodes: the earliest arrival of any UAV, the distance to the nearest other free
  task, the mean distance to the free tasks (how central the task is);
- UAV nodes: the share of free tasks it reaches first (its "territory"), the distance to
  its nearest free task;
- pairs: the task's distance rank among the UAV's free tasks (divided by their count),
  the regret ``d_nk`` minus the UAV's nearest free distance, and whether this UAV is the
  one that reaches the task first.

Feature set 3 (``version=3``) keeps set 2's node and pair features and changes the
edges, so attention can be a non-monotonic function of distance and ignores finished work:

- edge features: the scaled distance and four Gaussian radial basis functions of it
  (centres 0, 0.5, 1 and 2, width 0.5); ``GATConv`` adds a *linear* edge term to its
  attention logits, so a single distance channel can only make a head prefer near nodes or
  far ones, while the basis lets a head attend to "the next ring" of tasks;
- visited tasks send no messages (their out-edges are dropped, self-loops kept), so late in
  a mission the attention softmax is spread over the free tasks and the UAVs only.

Version 1 (the first shipped weights) is kept so old weight files still load.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from gcs.allocation.base import IDLE, AllocationState

NODE_DIM = 6
PAIR_DIM = 4
NODE_DIMS = {1: NODE_DIM, 2: NODE_DIM + 3, 3: NODE_DIM + 3}
"""Node feature width per feature-set version."""
PAIR_DIMS = {1: PAIR_DIM, 2: PAIR_DIM + 3, 3: PAIR_DIM + 3}
"""Pair feature width per feature-set version."""
EDGE_DIMS = {1: 1, 2: 1, 3: 5}
"""Edge feature width per feature-set version."""
_RBF_CENTRES = (0.0, 0.5, 1.0, 2.0)
_RBF_WIDTH = 0.5
_BIG = 1e3


@dataclass
class EpochBatch:
    """Tensors of ``B`` decision epochs of graphs with ``N`` UAVs and ``M`` tasks.

    Attributes:
        dist: ``(B, P, P)`` scaled distances (``P = N + M``).
        visited: ``(B, M)`` bool.
        held: ``(B, M)`` long, index of the holding UAV or ``-1``.
        needs: ``(B, N)`` bool.
        travelled: ``(B, N)`` scaled distance flown.
    """

    dist: torch.Tensor
    visited: torch.Tensor
    held: torch.Tensor
    needs: torch.Tensor
    travelled: torch.Tensor

    @property
    def n_uavs(self) -> int:
        return self.needs.shape[1]

    @property
    def n_tasks(self) -> int:
        return self.visited.shape[1]

    def available(self) -> torch.Tensor:
        return ~self.visited & (self.held < 0)


def instance_scale(dist: np.ndarray, n_uavs: int) -> float:
    """Mean start-to-task distance: the unit of every feature."""
    return float(max(np.mean(dist[:n_uavs, n_uavs:]), 1e-6))


def from_state(state: AllocationState, scale: float | None = None) -> EpochBatch:
    """A batch of one from an :class:`AllocationState`."""
    n = state.n_uavs
    s = scale if scale is not None else instance_scale(state.dist, n)
    held = np.where(state.held == IDLE, -1, state.held)
    return EpochBatch(
        torch.as_tensor(state.dist / s, dtype=torch.float32)[None],
        torch.as_tensor(state.visited, dtype=torch.bool)[None],
        torch.as_tensor(held, dtype=torch.long)[None],
        torch.as_tensor(state.needs, dtype=torch.bool)[None],
        torch.as_tensor(state.travelled / s, dtype=torch.float32)[None],
    )


def _arrival(ep: EpochBatch) -> torch.Tensor:
    """``(B, N, M)`` distance flown (relative to the least-flown UAV) on reaching each task."""
    n = ep.n_uavs
    base = ep.travelled.min(dim=1, keepdim=True).values
    return ep.travelled[:, :, None] + ep.dist[:, :n, n:] - base[:, :, None]


def _nearest_other_free(ep: EpochBatch) -> torch.Tensor:
    """``(B, M)`` distance from each task to its nearest other free task (capped at 5)."""
    n = ep.n_uavs
    free = ep.available()
    tt = ep.dist[:, n:, n:].masked_fill(~free[:, None, :], _BIG)
    tt = tt + torch.eye(ep.n_tasks)[None] * _BIG
    return tt.min(dim=2).values.clamp(max=5.0)


def node_features(ep: EpochBatch, version: int = 1) -> torch.Tensor:
    """``(B, P, NODE_DIMS[version])`` node features."""
    b, n, m = ep.needs.shape[0], ep.n_uavs, ep.n_tasks
    rel = ep.travelled - ep.travelled.min(dim=1, keepdim=True).values
    left = (~ep.visited).float().mean(dim=1, keepdim=True)
    uav = torch.stack(
        [
            torch.zeros(b, n),
            ep.needs.float(),
            (~ep.needs).float(),
            torch.ones(b, n),
            rel,
            left.expand(b, n),
        ],
        dim=-1,
    )
    task = torch.stack(
        [
            ep.visited.float(),
            torch.zeros(b, m),
            (ep.held >= 0).float(),
            torch.zeros(b, m),
            torch.zeros(b, m),
            left.expand(b, m),
        ],
        dim=-1,
    )
    if version >= 2:
        free = ep.available()
        fm = free.float()
        count = fm.sum(dim=1, keepdim=True).clamp(min=1.0)
        arrival = _arrival(ep)
        first = arrival.masked_fill(~free[:, None, :], _BIG).min(dim=1).values.clamp(max=5.0)
        mean_free = (ep.dist[:, n:, n:] * fm[:, None, :]).sum(dim=2) / count
        owner = torch.nn.functional.one_hot(arrival.argmin(dim=1), n).float() * fm[:, :, None]
        share = owner.sum(dim=1) / count
        near = ep.dist[:, :n, n:].masked_fill(~free[:, None, :], _BIG).min(dim=2).values.clamp(max=5.0)
        uav = torch.cat([uav, torch.stack([share, near, torch.zeros(b, n)], dim=-1)], dim=-1)
        extra = torch.stack([first, _nearest_other_free(ep), mean_free.clamp(max=5.0)], dim=-1)
        task = torch.cat([task, extra], dim=-1)
    return torch.cat([uav, task], dim=1)


def pair_features(ep: EpochBatch, version: int = 1) -> torch.Tensor:
    """``(B, N, M, PAIR_DIMS[version])`` features of every (UAV, task) pair."""
    n = ep.n_uavs
    d = ep.dist[:, :n, n:]
    arrival = _arrival(ep)
    if n > 1:
        eye = torch.eye(n, dtype=torch.bool)[None, :, :, None]
        others = arrival[:, None, :, :].expand(-1, n, -1, -1).masked_fill(eye, _BIG)
        peer_best = others.min(dim=2).values
    else:
        peer_best = arrival
    comp = (arrival - peer_best).clamp(-5.0, 5.0)
    iso = _nearest_other_free(ep)[:, None, :].expand(-1, n, -1)
    parts = [d, arrival, comp, iso]
    if version >= 2:
        free = ep.available()[:, None, :].expand(-1, n, -1)
        dm = d.masked_fill(~free, _BIG)
        count = free.float().sum(dim=2, keepdim=True).clamp(min=1.0)
        rank = dm.argsort(dim=2).argsort(dim=2).float() / count
        near = dm.min(dim=2, keepdim=True).values
        regret = (d - near).clamp(-5.0, 5.0)
        am = arrival.masked_fill(~free, _BIG)
        mine = (am <= am.min(dim=1, keepdim=True).values + 1e-6).float()
        parts += [rank.clamp(max=1.0), regret, mine]
    return torch.stack(parts, dim=-1)


_EDGE_CACHE: dict[tuple[int, int], torch.Tensor] = {}


def full_edges(b: int, p: int) -> torch.Tensor:
    """``(2, B*P*P)`` edge index of ``B`` fully connected graphs of ``P`` nodes.

    Self-loops are included explicitly (their distance is 0), so ``GATConv`` need not add
    them (and average edge features for them) at every call.
    """
    key = (b, p)
    if key not in _EDGE_CACHE:
        src, dst = torch.meshgrid(torch.arange(p), torch.arange(p), indexing="ij")
        one = torch.stack([src.reshape(-1), dst.reshape(-1)])
        offs = (torch.arange(b) * p).repeat_interleave(one.shape[1])
        _EDGE_CACHE[key] = one.repeat(1, b) + offs
        if len(_EDGE_CACHE) > 64:
            _EDGE_CACHE.pop(next(iter(_EDGE_CACHE)))
    return _EDGE_CACHE[key]


def edge_attr(ep: EpochBatch) -> torch.Tensor:
    """``(B*P*P, 1)`` scaled distances in :func:`full_edges` order."""
    return ep.dist.reshape(-1, 1)


def graph_edges(ep: EpochBatch, version: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    """Edge index ``(2, E)`` and edge features ``(E, EDGE_DIMS[version])`` of a batch.

    Sets 1 and 2: the fully connected graph with the scaled distance. Set 3: the distance
    and its radial basis expansion, without the out-edges of visited tasks.
    """
    b, p = ep.dist.shape[:2]
    ei = full_edges(b, p)
    if version < 3:
        return ei, edge_attr(ep)
    d = ep.dist.reshape(-1, 1)
    centres = torch.tensor(_RBF_CENTRES)[None, :]
    ea = torch.cat([d, torch.exp(-(((d - centres) / _RBF_WIDTH) ** 2))], dim=1)
    n = ep.n_uavs
    silent = torch.cat([torch.zeros(b, n, dtype=torch.bool), ep.visited], dim=1).reshape(-1)
    keep = ~silent[ei[0]] | (ei[0] == ei[1])
    return ei[:, keep], ea[keep]
