"""TD3 (Fujimoto et al. 2018) on the shared-encoder guidance networks.

The three TD3 ingredients the paper names: clipped double-Q targets (the minimum of two
target critics), delayed actor updates (every ``policy_delay``-th critic step) and target
policy smoothing (clipped Gaussian noise on the target action). Target networks follow by
Polyak averaging.

Two optional additions, both off in the paper's configuration and named where used:

* ``freeze_encoder``: after behaviour cloning the perception encoder is kept fixed, so an
  update computes the convolutions once per batch without gradients (fast on a CPU, and the
  BC features cannot be destroyed by early critic noise).
* ``bc_weight``: the TD3+BC actor regulariser (Fujimoto & Gu 2021):
  ``loss = -Q / mean|Q| + bc_weight * |a - a*|^2`` towards the APF reference action.
"""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import Tensor

from agents.guidance.networks import NetworkConfig
from agents.guidance.training.actor_critic import GuidanceNet, Obs
from agents.guidance.training.replay import Batch


@dataclass(frozen=True)
class TD3Config:
    """TD3 hyper-parameters.

    Attributes:
        gamma: discount per 0.1 s step (0.97: a horizon of about 3 s, a few metres of flight).
        tau: Polyak factor of the target networks.
        actor_lr: actor-head learning rate; critic_lr: critic heads (and encoder) learning rate.
        policy_noise: std of the target-policy smoothing noise; noise_clip: its clip.
        policy_delay: critic steps per actor step (the paper's TD3: 2).
        exploration_noise: std of the Gaussian exploration noise on rollout actions.
        batch_size: transitions per update.
        freeze_encoder: keep the perception encoder fixed (after BC warm start).
        bc_weight: TD3+BC regulariser weight towards ``a*`` (0 = plain TD3).
    """

    gamma: float = 0.97
    tau: float = 0.005
    actor_lr: float = 1e-4
    critic_lr: float = 3e-4
    policy_noise: float = 0.2
    noise_clip: float = 0.5
    policy_delay: int = 2
    exploration_noise: float = 0.1
    batch_size: int = 128
    freeze_encoder: bool = False
    bc_weight: float = 0.0

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class UpdateStats:
    """Losses of one update (``actor_loss`` is ``nan`` on critic-only steps)."""

    critic_loss: float
    actor_loss: float
    q_mean: float


class TD3:
    """TD3 learner over a :class:`GuidanceNet` (actor + twin critics, shared encoder)."""

    def __init__(self, net_cfg: NetworkConfig | None = None, cfg: TD3Config | None = None) -> None:
        self.cfg = cfg or TD3Config()
        self.net = GuidanceNet(net_cfg)
        self.target = copy.deepcopy(self.net)
        self.target.eval()
        for p in self.target.parameters():
            p.requires_grad_(False)
        self.actor_opt = torch.optim.Adam(self.net.actor.parameters(), lr=self.cfg.actor_lr)
        self.critic_opt = torch.optim.Adam(self._critic_params(), lr=self.cfg.critic_lr)
        self.updates = 0

    def _critic_params(self) -> list[torch.nn.Parameter]:
        params = [*self.net.q1.parameters(), *self.net.q2.parameters()]
        if not self.cfg.freeze_encoder:
            params += list(self.net.encoder.parameters())
        return params

    def set_freeze_encoder(self, freeze: bool) -> None:
        """Switch encoder freezing (rebuilds the critic optimiser)."""
        self.cfg = TD3Config(**{**self.cfg.to_dict(), "freeze_encoder": freeze})
        self.critic_opt = torch.optim.Adam(self._critic_params(), lr=self.cfg.critic_lr)

    @torch.no_grad()
    def act(self, obs: Obs, noise: float = 0.0, generator: torch.Generator | None = None) -> Tensor:
        """Deterministic actor output plus optional Gaussian exploration noise, clipped to [-1, 1]."""
        self.net.eval()
        a = self.net.act(obs)
        if noise > 0.0:
            a = a + noise * torch.randn(a.shape, generator=generator)
        return a.clamp(-1.0, 1.0)

    def _features(self, net: GuidanceNet, obs: Obs, grad: bool) -> Tensor:
        if grad:
            return net.features(obs)
        with torch.no_grad():
            return net.features(obs)

    def update(self, batch: Batch, train_actor: bool = True) -> UpdateStats:
        """One TD3 step: critic regression, then (every ``policy_delay`` steps) actor and targets.

        Args:
            batch: sampled transitions.
            train_actor: False for critic pre-training (policy evaluation of the current actor).
        """
        cfg = self.cfg
        self.net.encoder.train(not cfg.freeze_encoder)
        self.net.actor.train()
        self.net.q1.train()
        self.net.q2.train()
        with torch.no_grad():
            f_next = (
                self.target.features(batch.next_obs) if not cfg.freeze_encoder else self.net.features(batch.next_obs)
            )
            noise = (torch.randn_like(batch.action) * cfg.policy_noise).clamp(-cfg.noise_clip, cfg.noise_clip)
            a_next = (self.target.actor(f_next) + noise).clamp(-1.0, 1.0)
            q1_t, q2_t = self.target.q(f_next, a_next)
            y = batch.reward + cfg.gamma * (1.0 - batch.done) * torch.min(q1_t, q2_t)
        if cfg.freeze_encoder:
            self.net.encoder.eval()
        f = self._features(self.net, batch.obs, grad=not cfg.freeze_encoder)
        q1, q2 = self.net.q(f, batch.action)
        critic_loss = F.mse_loss(q1, y) + F.mse_loss(q2, y)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()
        self.updates += 1

        actor_loss = float("nan")
        if self.updates % cfg.policy_delay == 0:
            if train_actor:
                fd = f.detach()
                a = self.net.actor(fd)
                q = self.net.q1(fd, a)
                if cfg.bc_weight > 0.0:
                    loss = -q.mean() / q.abs().mean().detach().clamp_min(1e-3)
                    loss = loss + cfg.bc_weight * ((a - batch.ref_action) ** 2).sum(-1).mean()
                else:
                    loss = -q.mean()
                self.actor_opt.zero_grad(set_to_none=True)
                loss.backward()
                self.actor_opt.step()
                actor_loss = float(loss.detach())
            self._soft_update()
        return UpdateStats(float(critic_loss.detach()), actor_loss, float(q1.detach().mean()))

    @torch.no_grad()
    def _soft_update(self) -> None:
        tau = self.cfg.tau
        for p, tp in zip(self.net.parameters(), self.target.parameters(), strict=True):
            tp.mul_(1.0 - tau).add_(p, alpha=tau)
        for b, tb in zip(self.net.buffers(), self.target.buffers(), strict=True):
            tb.copy_(b)

    def sync_target(self) -> None:
        """Copy the online networks into the targets (after BC or critic pre-training)."""
        self.target.load_state_dict(self.net.state_dict())

    def state_dict(self) -> dict:
        return {
            "net_cfg": self.net.cfg.to_dict(),
            "td3_cfg": self.cfg.to_dict(),
            "net": self.net.state_dict(),
            "target": self.target.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "updates": self.updates,
        }

    @classmethod
    def from_state_dict(cls, d: dict) -> TD3:
        agent = cls(NetworkConfig.from_dict(d["net_cfg"]), TD3Config(**d["td3_cfg"]))
        agent.net.load_state_dict(d["net"])
        agent.target.load_state_dict(d["target"])
        agent.actor_opt.load_state_dict(d["actor_opt"])
        agent.critic_opt.load_state_dict(d["critic_opt"])
        agent.updates = int(d["updates"])
        return agent


def export_actor(net: GuidanceNet, path: Path, meta: dict | None = None) -> None:
    """Write the deployable actor (encoder + actor head, no critics) to a small ``.pt`` file."""
    actor_state = {k: v for k, v in net.state_dict().items() if k.startswith(("encoder.", "actor."))}
    torch.save(
        {"format": "coopsar-guidance-actor-v1", "net_cfg": net.cfg.to_dict(), "state": actor_state, "meta": meta or {}},
        path,
    )
