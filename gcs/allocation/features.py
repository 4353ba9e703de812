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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from gcs.allocation.base import IDLE, AllocationState

NODE_DIM = 6
PAIR_DIM = 4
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
    return torch.cat([uav, task], dim=1)


def pair_features(ep: EpochBatch) -> torch.Tensor:
    """``(B, N, M, PAIR_DIM)`` features of every (UAV, task) pair."""
    n = ep.n_uavs
    d = ep.dist[:, :n, n:]
    base = ep.travelled.min(dim=1, keepdim=True).values
    arrival = ep.travelled[:, :, None] + d - base[:, :, None]
    if n > 1:
        eye = torch.eye(n, dtype=torch.bool)[None, :, :, None]
        others = arrival[:, None, :, :].expand(-1, n, -1, -1).masked_fill(eye, _BIG)
        peer_best = others.min(dim=2).values
    else:
        peer_best = arrival
    comp = (arrival - peer_best).clamp(-5.0, 5.0)
    free = ep.available()
    tt = ep.dist[:, n:, n:].masked_fill(~free[:, None, :], _BIG)
    tt = tt + torch.eye(ep.n_tasks)[None] * _BIG
    iso = tt.min(dim=2).values.clamp(max=5.0)
    iso = iso[:, None, :].expand(-1, n, -1)
    return torch.stack([d, arrival, comp, iso], dim=-1)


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
