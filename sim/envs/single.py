"""``GuidanceEnv``: one UAV reaching goals, a :class:`gymnasium.Env`.

It is a :class:`sim.envs.batched.BatchedGuidanceEnv` of one copy with autoreset disabled,
so the single and the batched env share every line of dynamics, sensing and reward. See
that module for the observation, action, reward and ``info`` definitions; here ``info``
values are per-env scalars/arrays rather than batched.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from numpy.typing import NDArray

from sim.envs.batched import BatchedGuidanceEnv
from sim.envs.config import GuidanceEnvConfig

Obs = dict[str, NDArray[np.float32]]


class GuidanceEnv(gym.Env[Obs, NDArray[np.float32]]):
    """One goal-reaching quadrotor.

    Args:
        config: the episode configuration.
        render_mode: unsupported (``None`` only); the demo's viser scene shows flights.
        **overrides: fields of :class:`GuidanceEnvConfig`.
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012

    def __init__(self, config: GuidanceEnvConfig | None = None, render_mode: str | None = None, **overrides: Any):
        if render_mode is not None:
            raise ValueError(f"GuidanceEnv has no render modes, got render_mode={render_mode!r}")
        self._batch = BatchedGuidanceEnv(1, config, autoreset_mode=AutoresetMode.DISABLED, **overrides)
        self.config = self._batch.config
        self.observation_space = self._batch.single_observation_space
        self.action_space = self._batch.single_action_space
        self.render_mode = None
        self._done = True

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Obs, dict[str, Any]]:
        super().reset(seed=seed)
        if seed is None and not hasattr(self, "_seeded"):
            seed = int(self.np_random.integers(0, 2**31 - 1))
        self._seeded = True
        obs, info = self._batch.reset(seed=seed)
        self._done = False
        return _row(obs), _row_info(info)

    def step(self, action: NDArray[np.floating]) -> tuple[Obs, float, bool, bool, dict[str, Any]]:
        if self._done:
            raise RuntimeError("GuidanceEnv.step called on an ended episode; call reset() first")
        obs, r, term, trunc, info = self._batch.step(np.asarray(action, dtype=np.float64).reshape(1, 3))
        self._done = bool(term[0] or trunc[0])
        return _row(obs), float(r[0]), bool(term[0]), bool(trunc[0]), _row_info(info)

    @property
    def batch(self) -> BatchedGuidanceEnv:
        """The underlying one-copy batched env (state, sensors, scenario)."""
        return self._batch


def _row(obs: dict[str, NDArray[np.float32]]) -> Obs:
    return {k: v[0] for k, v in obs.items()}


def _row_info(info: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in info.items():
        if k.startswith("_"):
            continue
        x = v[0]
        out[k] = x.item() if isinstance(x, np.generic) else x
    return out
