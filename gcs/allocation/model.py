"""The GAT allocation network: a graph encoder and a per-UAV task scorer.

- Preprocessing: linear layer from the node features to 64, BatchNorm, LeakyReLU.
- Encoder: two stacked ``torch_geometric`` ``GATConv`` layers, five heads each (16 wide,
  concatenated to 80), with the scaled shortest-path distances as ``edge_attr`` and
  GATConv's residual projection. The graph is complete (every pair, self-loops
  included), so :func:`dense_gat` evaluates each layer's exact formula on ``(B, P, P)``
  tensors from the ``GATConv`` module's own parameters instead of its scatter over
  ``B * P * P`` edges: the same network and weights, several times faster on the CPU,
  which batched multi-start decoding needs (:mod:`gcs.allocation.decoding`).
- Actor: an MLP scores every (UAV, task) pair from the two embeddings, the graph mean and
  the pair features, plus an idle score per UAV (the paper's task ``k = 0``: wait while
  peers finish); a masked ``(M+1)``-way softmax per UAV gives the joint action of all
  UAVs from one forward pass. Completed tasks and tasks a peer holds are masked; idle is
  masked only where it would stall the mission (:func:`idle_blocked`).

The twin Q heads of the TD3 trainer were dropped with it (``weights/README.md``).
"""

from __future__ import annotations

import torch
from torch import nn
from torch_geometric.nn import GATConv

from gcs.allocation.features import (
    EDGE_DIM,
    FEATURE_SET,
    NODE_DIM,
    PAIR_DIM,
    EpochBatch,
    node_features,
    pair_features,
)

NEG = -1e9


def idle_blocked(needs: torch.Tensor, held: torch.Tensor, u: int, assigned: torch.Tensor) -> torch.Tensor:
    """``(B,)`` True where UAV ``u`` may not idle: it is the last asker of the epoch, no
    UAV is in flight (holds a task) and no earlier asker took a task, so idling would
    stall the mission.

    Args:
        needs: ``(B, N)`` UAVs asking this epoch.
        held: ``(B, M)`` index of the UAV holding each task, ``-1`` when free.
        u: the UAV being decoded (askers are decoded in index order).
        assigned: ``(B,)`` an earlier asker of this epoch took a task.
    """
    n = needs.shape[1]
    holds = (held[:, None, :] == torch.arange(n)[None, :, None]).any(dim=2)
    in_flight = (holds & ~needs).any(dim=1)
    later = needs[:, u + 1 :].any(dim=1)
    return ~in_flight & ~assigned & ~later


def dense_gat(conv: GATConv, x: torch.Tensor, dist: torch.Tensor) -> torch.Tensor:
    """``conv(x, full_edges, dist)`` on complete graphs, as dense tensor algebra.

    ``GATConv`` with a 1-wide ``edge_attr``, concatenated heads, a residual projection and
    no added self-loops computes, for target ``i`` and source ``j`` of one graph,
    ``alpha_ij = softmax_j(leaky_relu(a_src . W x_j + a_dst . W x_i + a_edge . W_e d_ji))``
    and ``out_i = sum_j alpha_ij W x_j + R x_i + bias``; here over all ``j`` at once
    (``torch_geometric`` >= 2.6 semantics, checked against it in the tests).

    Args:
        conv: the layer whose parameters are used.
        x: ``(B, P, F)`` node features.
        dist: ``(B, P, P)`` the edge feature of ``j -> i`` at ``[:, j, i]``.
    """
    b, p, _ = x.shape
    h, c = conv.heads, conv.out_channels
    xs = conv.lin(x).view(b, p, h, c)
    a_src = (xs * conv.att_src).sum(-1)  # (B, P, H)
    a_dst = (xs * conv.att_dst).sum(-1)
    w_edge = (conv.lin_edge.weight.view(h, c) * conv.att_edge.view(h, c)).sum(-1)  # (H,)
    # alpha[b, h, i, j]
    alpha = (
        a_src.permute(0, 2, 1)[:, :, None, :]
        + a_dst.permute(0, 2, 1)[:, :, :, None]
        + dist.transpose(1, 2)[:, None, :, :] * w_edge[None, :, None, None]
    )
    alpha = torch.softmax(torch.nn.functional.leaky_relu(alpha, conv.negative_slope), dim=-1)
    out = torch.matmul(alpha, xs.permute(0, 2, 1, 3))  # (B, H, P, C)
    out = out.permute(0, 2, 1, 3).reshape(b, p, h * c)
    return out + conv.res(x) + conv.bias


class GATAllocatorNet(nn.Module):
    """Actor over the UAV-task graph.

    Args:
        hidden: embedding width (the paper's 64).
        heads: attention heads per GATConv layer (the paper's 5).
        head_dim: width of each head; the heads are concatenated (``heads * head_dim``).
        features: feature set, as recorded in a weights file's ``arch``; only
            :data:`~gcs.allocation.features.FEATURE_SET` is built.

    Raises:
        ValueError: for any other feature set (sets 1 and 3 were dropped).
    """

    def __init__(self, hidden: int = 64, heads: int = 5, head_dim: int = 16, features: int = FEATURE_SET) -> None:
        super().__init__()
        if features != FEATURE_SET:
            raise ValueError(
                f"feature set {features} is not built (only set {FEATURE_SET}, the shipped weights'; sets 1 and 3"
                " were dropped, see gcs/allocation/weights/README.md)"
            )
        self.features = features
        self.pre = nn.Linear(NODE_DIM, hidden)
        self.bn = nn.BatchNorm1d(hidden)
        self.act = nn.LeakyReLU(0.1)
        width = head_dim * heads
        edim = EDGE_DIM
        self.gat1 = GATConv(
            hidden, head_dim, heads=heads, concat=True, edge_dim=edim, residual=True, add_self_loops=False
        )
        self.gat2 = GATConv(
            width, head_dim, heads=heads, concat=True, edge_dim=edim, residual=True, add_self_loops=False
        )
        hidden = width
        # The scorer's first layer acts on [h_uav, h_task, h_graph, pair]; it is split
        # into one linear map per part so each embedding is projected once, not per pair.
        self.score_u = nn.Linear(hidden, 2 * hidden)
        self.score_t = nn.Linear(hidden, 2 * hidden, bias=False)
        self.score_g = nn.Linear(hidden, 2 * hidden, bias=False)
        self.score_p = nn.Linear(PAIR_DIM, 2 * hidden, bias=False)
        self.score = nn.Sequential(
            nn.LeakyReLU(0.1),
            nn.Linear(2 * hidden, hidden),
            nn.LeakyReLU(0.1),
            nn.Linear(hidden, 1),
        )
        self.idle = nn.Sequential(nn.Linear(2 * hidden + 3, hidden), nn.LeakyReLU(0.1), nn.Linear(hidden, 1))

    def encode(self, ep: EpochBatch) -> torch.Tensor:
        """``(B, P, hidden)`` node embeddings."""
        b, p = ep.dist.shape[:2]
        x = node_features(ep).reshape(b * p, -1)
        x = self.act(self.bn(self.pre(x))).reshape(b, p, -1)
        x = self.act(dense_gat(self.gat1, x, ep.dist))
        return self.act(dense_gat(self.gat2, x, ep.dist))

    def mask(self, ep: EpochBatch) -> torch.Tensor:
        """``(B, N, M+1)`` True where an action is allowed (column 0 is idle).

        Visited tasks and tasks a peer holds are masked. Idle is open here; decoding
        (:func:`idle_blocked`) closes it where it would stall the mission.
        """
        free = ep.available()
        idle_ok = torch.ones(free.shape[0], ep.n_uavs, 1, dtype=torch.bool)
        return torch.cat([idle_ok, free[:, None, :].expand(-1, ep.n_uavs, -1)], dim=-1)

    def logits(self, ep: EpochBatch, h: torch.Tensor | None = None, asking_only: bool = False) -> torch.Tensor:
        """``(B, N, M+1)`` masked logits; column 0 is idle, column ``k+1`` task ``k``.

        With ``asking_only`` the (UAV, task) scorer runs only on the rows of the UAVs that
        ask (``ep.needs``), the only rows decoding reads; the others' task columns are
        ``NEG``. After the first epoch usually one UAV asks, so the batched decoding skips
        most of the scorer's work.
        """
        h = self.encode(ep) if h is None else h
        n = ep.n_uavs
        hu, ht = h[:, :n], h[:, n:]
        g = h.mean(dim=1)
        pf = pair_features(ep)
        if asking_only:
            bi, ui = ep.needs.nonzero(as_tuple=True)
            first = (
                (self.score_u(hu[bi, ui]) + self.score_g(g)[bi])[:, None, :]
                + self.score_t(ht)[bi]
                + self.score_p(pf[bi, ui])
            )
            task_logit = torch.full((h.shape[0], n, ep.n_tasks), NEG, dtype=h.dtype)
            task_logit = task_logit.index_put((bi, ui), self.score(first).squeeze(-1))
        else:
            first = (
                (self.score_u(hu) + self.score_g(g)[:, None, :])[:, :, None, :]
                + self.score_t(ht)[:, None, :, :]
                + self.score_p(pf)
            )
            task_logit = self.score(first).squeeze(-1)
        free = ep.available()[:, None, :, None]
        best = pf[..., 1:3].masked_fill(~free, 5.0).min(dim=2).values.clamp(max=5.0)
        left = free.float().mean(dim=2).expand(-1, n, -1)
        idle_in = torch.cat([hu, g[:, None, :].expand(-1, n, -1), best, left], dim=-1)
        idle_logit = self.idle(idle_in)
        out = torch.cat([idle_logit, task_logit], dim=-1)
        return out.masked_fill(~self.mask(ep), NEG)
