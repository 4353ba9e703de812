"""The paper's three-branch guidance networks (actor and twin critics), sized for a CPU.

Architecture (Hickling et al., "Guidance Deep Neural Network Architecture"):

* depth branch: eight 3x3 conv2d layers in four blocks of two, each conv followed by
  BatchNorm and LeakyReLU, each block by 2x2 max-pooling; flatten; two linear layers to 128;
  tanh;
* LiDAR branch: five circular conv1d layers in three blocks (2, 2, 1), BatchNorm and
  LeakyReLU, max-pooling after each block; flatten; one linear layer to 128; tanh (circular
  padding because the 72-sector scan wraps round: sector 71 neighbours sector 0);
* state branch: one linear layer 8 -> 128; tanh;
* fusion: concatenate to 384, five fully connected layers with LeakyReLU, a linear layer
  and tanh giving ``[v_x, omega, v_z]``.

Critics (training only, :mod:`agents.guidance.training.actor_critic`) are the same fusion
stack with the action concatenated to the 384 features, ending in one linear Q output.

CPU sizing (documented deviation, measured by ``coopsar bench policy``): the depth image is
24x32 instead of a camera-sized frame and the conv channels are narrow (4-4, 8-8, 8-8,
16-16 for depth; 8-8, 16-16, 16 for the scan), the fusion layers 128 wide. The paper gives
no widths; these keep one actor forward pass well under a millisecond on one core.

Shared encoder (documented deviation, measured): the three perception branches form one
:class:`Encoder` that the actor head and both critic heads read. The critic heads get the
encoder's features; the encoder is trained by behaviour cloning and by the critic loss, and
the actor's policy-gradient step does not move it (its features are detached), as in
DrQ/SAC-AE. This divides the convolution cost of a TD3 update by three.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import Tensor, nn

from coopsar.guidance_io import SCAN_SECTORS, STATE_DIM

ACTION_DIM = 3
FEATURES = 128


@dataclass(frozen=True)
class NetworkConfig:
    """Sizes of the guidance networks.

    Attributes:
        depth_shape: ``(H, W)`` of the depth input, at least 16x16 (four floor-halving pools).
        depth_channels: output channels of the four depth conv blocks (two convs each).
        scan_channels: output channels of the five scan conv layers (blocks of 2, 2, 1).
        fusion_width: width of the five fusion layers.
        leak: LeakyReLU negative slope.
    """

    depth_shape: tuple[int, int] = (24, 32)
    depth_channels: tuple[int, int, int, int] = (4, 8, 8, 16)
    scan_channels: tuple[int, int, int, int, int] = (8, 8, 16, 16, 16)
    fusion_width: int = 128
    leak: float = 0.01

    def __post_init__(self) -> None:
        h, w = self.depth_shape
        if h < 16 or w < 16:
            raise ValueError(f"depth_shape {self.depth_shape} must be at least 16x16 (four 2x2 pools)")
        if len(self.depth_channels) != 4 or len(self.scan_channels) != 5:
            raise ValueError("depth_channels needs 4 entries and scan_channels 5")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> NetworkConfig:
        return cls(
            depth_shape=tuple(d["depth_shape"]),
            depth_channels=tuple(d["depth_channels"]),
            scan_channels=tuple(d["scan_channels"]),
            fusion_width=int(d["fusion_width"]),
            leak=float(d["leak"]),
        )


def _conv2d(cin: int, cout: int, leak: float) -> list[nn.Module]:
    return [nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout), nn.LeakyReLU(leak)]


def _conv1d(cin: int, cout: int, leak: float) -> list[nn.Module]:
    return [
        nn.Conv1d(cin, cout, 3, padding=1, padding_mode="circular", bias=False),
        nn.BatchNorm1d(cout),
        nn.LeakyReLU(leak),
    ]


class DepthBranch(nn.Module):
    """Eight conv2d layers in four pooled blocks, then two linear layers to 128 and tanh."""

    def __init__(self, cfg: NetworkConfig) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        cin = 1
        for c in cfg.depth_channels:
            layers += _conv2d(cin, c, cfg.leak) + _conv2d(c, c, cfg.leak) + [nn.MaxPool2d(2)]
            cin = c
        self.conv = nn.Sequential(*layers)
        h, w = cfg.depth_shape
        for _ in range(4):
            h, w = h // 2, w // 2
        flat = cin * h * w
        self.head = nn.Sequential(
            nn.Linear(flat, FEATURES), nn.LeakyReLU(cfg.leak), nn.Linear(FEATURES, FEATURES), nn.Tanh()
        )

    def forward(self, depth: Tensor) -> Tensor:
        return self.head(self.conv(depth).flatten(1))


class ScanBranch(nn.Module):
    """Five circular conv1d layers in three pooled blocks, then a linear layer to 128 and tanh."""

    def __init__(self, cfg: NetworkConfig) -> None:
        super().__init__()
        c = cfg.scan_channels
        self.conv = nn.Sequential(
            *_conv1d(1, c[0], cfg.leak),
            *_conv1d(c[0], c[1], cfg.leak),
            nn.MaxPool1d(2),
            *_conv1d(c[1], c[2], cfg.leak),
            *_conv1d(c[2], c[3], cfg.leak),
            nn.MaxPool1d(2),
            *_conv1d(c[3], c[4], cfg.leak),
            nn.MaxPool1d(2),
        )
        self.head = nn.Sequential(nn.Linear(c[4] * (SCAN_SECTORS // 8), FEATURES), nn.Tanh())

    def forward(self, scan: Tensor) -> Tensor:
        return self.head(self.conv(scan.unsqueeze(1)).flatten(1))


class Encoder(nn.Module):
    """The three perception branches, concatenated to a 384-D feature vector."""

    def __init__(self, cfg: NetworkConfig) -> None:
        super().__init__()
        self.depth = DepthBranch(cfg)
        self.scan = ScanBranch(cfg)
        self.state = nn.Sequential(nn.Linear(STATE_DIM, FEATURES), nn.Tanh())

    @property
    def out_dim(self) -> int:
        return 3 * FEATURES

    def forward(self, depth: Tensor, scan: Tensor, state: Tensor) -> Tensor:
        return torch.cat([self.depth(depth), self.scan(scan), self.state(state)], dim=-1)


def fusion(cin: int, cfg: NetworkConfig) -> nn.Sequential:
    """Five fully connected LeakyReLU layers ``cin -> fusion_width`` (the actor's and the critics' body)."""
    layers: list[nn.Module] = []
    for _ in range(5):
        layers += [nn.Linear(cin, cfg.fusion_width), nn.LeakyReLU(cfg.leak)]
        cin = cfg.fusion_width
    return nn.Sequential(*layers)


class ActorHead(nn.Module):
    """Fusion stack: 384 -> five LeakyReLU layers -> linear -> tanh -> 3 actions."""

    def __init__(self, cfg: NetworkConfig, in_dim: int = 3 * FEATURES) -> None:
        super().__init__()
        self.body = fusion(in_dim, cfg)
        self.out = nn.Linear(cfg.fusion_width, ACTION_DIM)

    def forward(self, features: Tensor) -> Tensor:
        return torch.tanh(self.out(self.body(features)))


class Actor(nn.Module):
    """The deployable actor alone (encoder + actor head), for inference and shipping."""

    def __init__(self, cfg: NetworkConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg or NetworkConfig()
        self.encoder = Encoder(self.cfg)
        self.actor = ActorHead(self.cfg)

    def forward(self, depth: Tensor, scan: Tensor, state: Tensor) -> Tensor:
        return self.actor(self.encoder(depth, scan, state))


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())
