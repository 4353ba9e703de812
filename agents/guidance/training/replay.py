"""A fixed-size replay buffer for batched guidance transitions, compact enough for a laptop.

Depth images are stored as uint8 (1/255 quantisation of the [0, 1] normalised depth, finer
than the simulated camera's noise), scans as float16; everything else as float32. A 24x32
buffer of 200k transitions takes about 360 MB.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from agents.guidance.training.actor_critic import Obs


@dataclass
class Batch:
    """A sampled mini-batch as tensors."""

    obs: Obs
    action: torch.Tensor
    reward: torch.Tensor
    next_obs: Obs
    done: torch.Tensor
    ref_action: torch.Tensor


class ReplayBuffer:
    """Ring buffer of ``(o, a, r, o', done, a*)`` with ``done`` meaning a true terminal (not a time-out)."""

    def __init__(self, capacity: int, depth_shape: tuple[int, int], scan_dim: int = 72, state_dim: int = 8) -> None:
        if capacity <= 0:
            raise ValueError(f"capacity must be positive, got {capacity}")
        self.capacity = capacity
        h, w = depth_shape
        self.depth = np.zeros((capacity, 1, h, w), np.uint8)
        self.next_depth = np.zeros((capacity, 1, h, w), np.uint8)
        self.scan = np.zeros((capacity, scan_dim), np.float16)
        self.next_scan = np.zeros((capacity, scan_dim), np.float16)
        self.state = np.zeros((capacity, state_dim), np.float32)
        self.next_state = np.zeros((capacity, state_dim), np.float32)
        self.action = np.zeros((capacity, 3), np.float32)
        self.ref_action = np.zeros((capacity, 3), np.float32)
        self.reward = np.zeros(capacity, np.float32)
        self.done = np.zeros(capacity, np.float32)
        self.pos = 0
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def add(
        self,
        obs: dict[str, np.ndarray],
        action: np.ndarray,
        reward: np.ndarray,
        next_obs: dict[str, np.ndarray],
        done: np.ndarray,
        ref_action: np.ndarray,
    ) -> None:
        """Add a batch of ``N`` transitions (leading axis ``N`` on every array)."""
        n = len(reward)
        idx = (self.pos + np.arange(n)) % self.capacity
        self.depth[idx] = _to_u8(obs["depth"])
        self.next_depth[idx] = _to_u8(next_obs["depth"])
        self.scan[idx] = obs["scan"]
        self.next_scan[idx] = next_obs["scan"]
        self.state[idx] = obs["state"]
        self.next_state[idx] = next_obs["state"]
        self.action[idx] = action
        self.ref_action[idx] = ref_action
        self.reward[idx] = reward
        self.done[idx] = done
        self.pos = int((self.pos + n) % self.capacity)
        self.size = int(min(self.size + n, self.capacity))

    def sample(self, batch_size: int, rng: np.random.Generator) -> Batch:
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        i = rng.integers(0, self.size, size=batch_size)
        return Batch(
            obs=_obs(self.depth[i], self.scan[i], self.state[i]),
            action=torch.from_numpy(self.action[i]),
            reward=torch.from_numpy(self.reward[i]),
            next_obs=_obs(self.next_depth[i], self.next_scan[i], self.next_state[i]),
            done=torch.from_numpy(self.done[i]),
            ref_action=torch.from_numpy(self.ref_action[i]),
        )

    def save(self, path: Path) -> None:
        n = self.size
        np.savez(
            path,
            **{k: getattr(self, k)[:n] for k in _FIELDS},
            pos=self.pos,
            capacity=self.capacity,
        )

    def load(self, path: Path) -> None:
        with np.load(path) as z:
            n = len(z["reward"])
            if n > self.capacity:
                raise ValueError(f"saved buffer holds {n} transitions, more than capacity {self.capacity}")
            for k in _FIELDS:
                getattr(self, k)[:n] = z[k]
            self.size = n
            self.pos = int(z["pos"]) % self.capacity if n == self.capacity else n


_FIELDS = (
    "depth",
    "next_depth",
    "scan",
    "next_scan",
    "state",
    "next_state",
    "action",
    "ref_action",
    "reward",
    "done",
)


def _to_u8(depth: np.ndarray) -> np.ndarray:
    return np.round(np.clip(depth, 0.0, 1.0) * 255.0).astype(np.uint8)


def _obs(depth_u8: np.ndarray, scan: np.ndarray, state: np.ndarray) -> Obs:
    return Obs(
        depth=torch.from_numpy(depth_u8.astype(np.float32) / 255.0),
        scan=torch.from_numpy(scan.astype(np.float32)),
        state=torch.from_numpy(state),
    )


def obs_to_tensors(obs: dict[str, np.ndarray]) -> Obs:
    """Batched numpy observation dict -> :class:`Obs` tensors (float32)."""
    return Obs(
        depth=torch.as_tensor(np.asarray(obs["depth"], np.float32)),
        scan=torch.as_tensor(np.asarray(obs["scan"], np.float32)),
        state=torch.as_tensor(np.asarray(obs["state"], np.float32)),
    )
