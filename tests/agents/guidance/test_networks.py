"""The three-branch architecture: layer counts, shapes, bounds, shared encoder."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from agents.guidance.networks import Actor, NetworkConfig
from agents.guidance.training.actor_critic import GuidanceNet, Obs


def _obs(b: int, shape: tuple[int, int] = (24, 32)) -> Obs:
    g = torch.Generator().manual_seed(1)
    return Obs(
        torch.rand((b, 1, *shape), generator=g), torch.rand((b, 72), generator=g), torch.rand((b, 8), generator=g)
    )


def _count(module: nn.Module, kind: type) -> int:
    return sum(isinstance(m, kind) for m in module.modules())


def test_branch_layer_counts_follow_the_paper() -> None:
    net = GuidanceNet()
    assert _count(net.encoder.depth.conv, nn.Conv2d) == 8
    assert _count(net.encoder.depth.conv, nn.MaxPool2d) == 4
    assert _count(net.encoder.depth.conv, nn.BatchNorm2d) == 8
    assert _count(net.encoder.depth.head, nn.Linear) == 2
    assert _count(net.encoder.scan.conv, nn.Conv1d) == 5
    assert _count(net.encoder.scan.conv, nn.MaxPool1d) == 3
    assert _count(net.encoder.scan.head, nn.Linear) == 1
    assert _count(net.encoder.state, nn.Linear) == 1
    assert _count(net.actor.body, nn.Linear) == 5
    assert _count(net.q1.body, nn.Linear) == 5
    assert net.encoder.out_dim == 384
    assert net.q1.body[0].in_features == 384 + 3


def test_actor_output_is_bounded_and_critics_give_one_value() -> None:
    net = GuidanceNet()
    net.eval()
    obs = _obs(5)
    obs.state *= 50.0
    a = net.act(obs)
    assert a.shape == (5, 3)
    assert torch.all(a.abs() <= 1.0)
    q1, q2 = net.q(net.features(obs), a)
    assert q1.shape == (5,) and q2.shape == (5,)
    assert not torch.allclose(q1, q2)


def test_other_image_sizes_work_and_bad_config_is_refused() -> None:
    actor = Actor(NetworkConfig(depth_shape=(48, 64)))
    actor.eval()
    o = _obs(2, (48, 64))
    assert actor(o.depth, o.scan, o.state).shape == (2, 3)
    with pytest.raises(ValueError, match="16x16"):
        NetworkConfig(depth_shape=(8, 32))
    with pytest.raises(ValueError, match="depth_channels"):
        NetworkConfig(depth_channels=(4, 8))


def test_scan_branch_wraps_round() -> None:
    """Circular padding: sector 71 and sector 0 are neighbours, so a rotation by 8 sectors is equivariant."""
    net = GuidanceNet()
    net.eval()
    scan = torch.rand(1, 72)
    conv = net.encoder.scan.conv
    with torch.no_grad():
        a = conv(scan.unsqueeze(1))
        b = conv(torch.roll(scan, 8, dims=1).unsqueeze(1))
    assert torch.allclose(torch.roll(a, 1, dims=2), b, atol=1e-5)


def test_config_round_trips() -> None:
    cfg = NetworkConfig(depth_shape=(32, 48), fusion_width=64)
    assert NetworkConfig.from_dict(cfg.to_dict()) == cfg
