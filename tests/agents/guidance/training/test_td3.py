"""TD3 mechanics: clipped double-Q target, delayed actor, Polyak targets, frozen encoder, checkpoints."""

from __future__ import annotations

import copy

import torch

from agents.guidance.training.actor_critic import Obs
from agents.guidance.training.replay import Batch
from agents.guidance.training.td3 import TD3, TD3Config


def _batch(b: int = 16, seed: int = 0) -> Batch:
    g = torch.Generator().manual_seed(seed)

    def obs() -> Obs:
        return Obs(
            torch.rand((b, 1, 24, 32), generator=g), torch.rand((b, 72), generator=g), torch.rand((b, 8), generator=g)
        )

    return Batch(
        obs(),
        torch.rand((b, 3), generator=g) * 2 - 1,
        torch.rand(b, generator=g),
        obs(),
        torch.zeros(b),
        torch.rand((b, 3), generator=g) * 2 - 1,
    )


def _params(m: torch.nn.Module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in m.parameters()]


def _changed(before: list[torch.Tensor], m: torch.nn.Module) -> bool:
    return any(not torch.equal(a, b) for a, b in zip(before, m.parameters(), strict=True))


def test_actor_updates_only_every_second_critic_step() -> None:
    torch.manual_seed(0)
    agent = TD3(cfg=TD3Config(batch_size=16))
    actor0, critic0, target0 = _params(agent.net.actor), _params(agent.net.q1), _params(agent.target.actor)
    s1 = agent.update(_batch())
    assert _changed(critic0, agent.net.q1)
    assert not _changed(actor0, agent.net.actor)
    assert not _changed(target0, agent.target.actor)
    assert s1.actor_loss != s1.actor_loss  # nan: no actor step
    s2 = agent.update(_batch(seed=1))
    assert _changed(actor0, agent.net.actor)
    assert _changed(target0, agent.target.actor)
    assert s2.actor_loss == s2.actor_loss


def test_target_is_a_polyak_average() -> None:
    torch.manual_seed(0)
    agent = TD3(cfg=TD3Config(batch_size=16, tau=0.1))
    t_before = _params(agent.target.q1)
    agent.update(_batch())
    online_mid = _params(agent.net.q1)
    agent.update(_batch(seed=1))
    # after the 2nd step's soft update: target = 0.9 * old target + 0.1 * online (after its 2nd critic step)
    online = _params(agent.net.q1)
    for tb, on, ta in zip(t_before, online, agent.target.q1.parameters(), strict=True):
        assert torch.allclose(ta, 0.9 * tb + 0.1 * on, atol=1e-6)
    assert any(not torch.equal(a, b) for a, b in zip(online_mid, online, strict=True))


def test_target_uses_the_smaller_critic() -> None:
    """With one target critic shifted up by 100, the regression target ignores it (clipped double-Q)."""
    torch.manual_seed(0)
    a, b = TD3(cfg=TD3Config(batch_size=16, critic_lr=0.0, actor_lr=0.0)), None
    b = copy.deepcopy(a)
    with torch.no_grad():
        b.target.q2.out.bias += 100.0
    sa, sb = a.update(_batch()), b.update(_batch())
    # Smoothing noise differs between the two calls only through the RNG; reseed and compare losses.
    torch.manual_seed(5)
    la = a.update(_batch(seed=3)).critic_loss
    torch.manual_seed(5)
    lb = b.update(_batch(seed=3)).critic_loss
    assert abs(la - lb) < 1e-4
    assert sa.critic_loss == sa.critic_loss and sb.critic_loss == sb.critic_loss


def test_frozen_encoder_is_not_trained() -> None:
    torch.manual_seed(0)
    agent = TD3(cfg=TD3Config(batch_size=16, freeze_encoder=True))
    enc0 = _params(agent.net.encoder)
    for s in range(4):
        agent.update(_batch(seed=s))
    assert not _changed(enc0, agent.net.encoder)
    agent.set_freeze_encoder(False)
    agent.update(_batch(seed=9))
    assert _changed(enc0, agent.net.encoder)


def test_bc_regulariser_pulls_actor_to_reference() -> None:
    torch.manual_seed(0)
    agent = TD3(cfg=TD3Config(batch_size=32, bc_weight=50.0, actor_lr=3e-3, policy_delay=1))
    batch = _batch(32)
    agent.net.eval()
    with torch.no_grad():
        err0 = float(((agent.net.act(batch.obs) - batch.ref_action) ** 2).mean())
    for _ in range(40):
        agent.update(batch)
    agent.net.eval()
    with torch.no_grad():
        err1 = float(((agent.net.act(batch.obs) - batch.ref_action) ** 2).mean())
    assert err1 < 0.5 * err0


def test_state_dict_round_trip() -> None:
    torch.manual_seed(0)
    agent = TD3(cfg=TD3Config(batch_size=16))
    agent.update(_batch())
    clone = TD3.from_state_dict(agent.state_dict())
    assert clone.updates == agent.updates
    for p, q in zip(agent.net.parameters(), clone.net.parameters(), strict=True):
        assert torch.equal(p, q)
