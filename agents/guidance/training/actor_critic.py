"""The training side of the guidance networks: twin critics and the actor-critic over one encoder.

The onboard agent flies :class:`agents.guidance.networks.Actor` (encoder + actor head); TD3
trains :class:`GuidanceNet`, the same encoder and actor head plus two critic heads, whose
``encoder.*`` and ``actor.*`` parameters are what :func:`agents.guidance.training.td3.export_actor`
ships. Shared encoder (documented deviation, measured by ``coopsar bench policy``): the
critic heads read the encoder's features; the encoder is trained by behaviour cloning and by
the critic loss, and the actor's policy-gradient step does not move it (its features are
detached), as in DrQ/SAC-AE.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from agents.guidance.networks import ACTION_DIM, FEATURES, ActorHead, Encoder, NetworkConfig, fusion


class CriticHead(nn.Module):
    """Fusion stack with the action concatenated: 384 + 3 -> five LeakyReLU layers -> Q."""

    def __init__(self, cfg: NetworkConfig, in_dim: int = 3 * FEATURES) -> None:
        super().__init__()
        self.body = fusion(in_dim + ACTION_DIM, cfg)
        self.out = nn.Linear(cfg.fusion_width, 1)

    def forward(self, features: Tensor, action: Tensor) -> Tensor:
        return self.out(self.body(torch.cat([features, action], dim=-1))).squeeze(-1)


@dataclass
class Obs:
    """A batch of observations as tensors: depth ``(B,1,H,W)``, scan ``(B,72)``, state ``(B,8)``."""

    depth: Tensor
    scan: Tensor
    state: Tensor

    def __len__(self) -> int:
        return int(self.state.shape[0])


class GuidanceNet(nn.Module):
    """Actor and twin critics over one shared encoder.

    ``act`` is the deployable actor (encoder + actor head); ``q`` gives both critics' values.
    """

    def __init__(self, cfg: NetworkConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg = cfg or NetworkConfig()
        self.encoder = Encoder(cfg)
        self.actor = ActorHead(cfg)
        self.q1 = CriticHead(cfg)
        self.q2 = CriticHead(cfg)

    def features(self, obs: Obs) -> Tensor:
        return self.encoder(obs.depth, obs.scan, obs.state)

    def act(self, obs: Obs) -> Tensor:
        return self.actor(self.features(obs))

    def q(self, features: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        return self.q1(features, action), self.q2(features, action)

    def actor_parameters(self) -> list[nn.Parameter]:
        """Parameters the deployed policy needs (encoder + actor head)."""
        return [*self.encoder.parameters(), *self.actor.parameters()]
