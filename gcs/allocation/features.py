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

The shipped feature set (:data:`FEATURE_SET` = 2, recorded as ``arch["features"]`` in the
weights file) adds the facts a partition of the tasks between the UAVs hinges on, all
cheap to compute per epoch:

- task nodes: the earliest arrival of any UAV, the distance to the nearest other free
  task, the mean distance to the free tasks (how central the task is);
- UAV nodes: the share of free tasks it reaches first (its "territory"), the distance to
  its nearest free task;
- pairs: the task's distance rank among the UAV's free tasks (divided by their count),
  the regret ``d_nk`` minus the UAV's nearest free distance, and whether this UAV is the
  one that reaches the task first.

Sets 1 (the base features only) and 3 (radial-basis edge features, visited tasks
silenced) were measured and dropped; their record is in ``weights/README.md``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from gcs.allocation.base import IDLE, AllocationState

FEATURE_SET = 2
"""The feature set of the shipped weights (``arch["features"]``), the only one built."""
BASE_NODE_DIM = 6
"""Width of the base node features (before the partition features)."""
BASE_PAIR_DIM = 4
"""Width of the base pair features (before the partition features)."""
NODE_DIM = BASE_NODE_DIM + 3
"""Node feature width."""
PAIR_DIM = BASE_PAIR_DIM + 3
"""Pair feature width."""
EDGE_DIM = 1
"""Edge feature width: the scaled distance."""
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


def node_features(ep: EpochBatch) -> torch.Tensor:
    """``(B, P, NODE_DIM)`` node features."""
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


def pair_features(ep: EpochBatch) -> torch.Tensor:
    """``(B, N, M, PAIR_DIM)`` features of every (UAV, task) pair."""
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


def graph_edges(ep: EpochBatch) -> tuple[torch.Tensor, torch.Tensor]:
    """Edge index ``(2, E)`` and edge features ``(E, EDGE_DIM)`` of a batch: the fully
    connected graph with self-loops and the scaled distance."""
    b, p = ep.dist.shape[:2]
    return full_edges(b, p), edge_attr(ep)
