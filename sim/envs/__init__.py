"""Gymnasium envs for guidance training, registered on import.

Ids:
    ``coopsar/Guidance-v0``: :class:`GuidanceEnv`; ``gymnasium.make_vec(id, num_envs=N,
    vectorization_mode="vector_entry_point")`` builds a :class:`BatchedGuidanceEnv`.
Keyword arguments of ``make``/``make_vec`` are :class:`GuidanceEnvConfig` fields (or
``config=GuidanceEnvConfig(...)``).
"""

from __future__ import annotations

import gymnasium as gym

from sim.envs.batched import BatchedGuidanceEnv
from sim.envs.config import GoalSequence, GraphWalk, GuidanceEnvConfig, RandomGoals
from sim.envs.single import GuidanceEnv

ENV_ID = "coopsar/Guidance-v0"

if ENV_ID not in gym.registry:
    gym.register(
        id=ENV_ID,
        entry_point="sim.envs.single:GuidanceEnv",
        vector_entry_point="sim.envs.batched:BatchedGuidanceEnv",
    )

__all__ = [
    "ENV_ID",
    "BatchedGuidanceEnv",
    "GoalSequence",
    "GraphWalk",
    "GuidanceEnv",
    "GuidanceEnvConfig",
    "RandomGoals",
]
