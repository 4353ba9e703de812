"""The training env mix: the family buildings' groups and the held-out split."""

from __future__ import annotations

import numpy as np
import pytest

from agents.guidance.training.envs import EnvMix


def test_a_validation_building_is_refused_by_name() -> None:
    with pytest.raises(ValueError, match="rooms:7 is a validation building"):
        EnvMix("apf", 1, (16, 16), (101,), family_buildings=(("rooms", 0), ("rooms", 7)))


def test_family_buildings_join_the_mix_as_graph_walks() -> None:
    env = EnvMix("apf", 1, (16, 16), (101,), family_buildings=(("rooms", 0), ("aisles", 1)))
    try:
        names = [g for g, _ in env.groups]
        assert names[-2:] == ["rooms:0", "aisles:1"]
        assert env.num_envs == len(names)
        obs, ref = env.reset(seed=3)
        assert obs["scan"].shape == (env.num_envs, 72) and ref.shape == (env.num_envs, 3)
        res = env.step(np.zeros((env.num_envs, 3)))
        assert res.obs["state"].shape[0] == env.num_envs
        assert not res.collided[-2:].any()  # hovering at the spawn over a graph node
    finally:
        env.close()
