"""Guidance envs: gymnasium conformance, reproducibility, reward and termination semantics."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

from coopsar.apf import apf_reward, reference_action
from coopsar.guidance_io import heading_error
from coopsar.scenario import Scenario
from sim.envs import ENV_ID, BatchedGuidanceEnv, GoalSequence, GraphWalk, GuidanceEnv, GuidanceEnvConfig, RandomGoals
from tests.sim.conftest import wall_scenario


def test_env_checker_passes() -> None:
    env = GuidanceEnv(GuidanceEnvConfig(horizon=50))
    check_env(env, skip_render_check=True)


def test_spaces_and_info(sapience: Scenario) -> None:
    env = GuidanceEnv(GuidanceEnvConfig(scenario=sapience, depth_shape=(48, 64)))
    obs, info = env.reset(seed=1)
    assert obs["depth"].shape == (1, 48, 64) and obs["scan"].shape == (72,) and obs["state"].shape == (8,)
    assert env.observation_space.contains(obs)
    for k in ("ref_action", "reached", "collided", "distance_to_goal"):
        assert k in info
    assert info["ref_action"].shape == (3,)
    assert np.all(np.abs(info["ref_action"]) <= 1.0)


def test_reset_reproducible_and_batch_matches_single() -> None:
    a = GuidanceEnv()
    b = GuidanceEnv()
    v = BatchedGuidanceEnv(3)
    vo, _ = v.reset(seed=10)
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, (15, 3, 3)).astype(np.float32)
    for i in range(3):
        oa, _ = a.reset(seed=10 + i)
        ob, _ = b.reset(seed=10 + i)
        for k in oa:
            np.testing.assert_array_equal(oa[k], ob[k])
            np.testing.assert_array_equal(oa[k], vo[k][i])
    traj_v = []
    for t in range(15):
        o, r, te, tr, info = v.step(acts[t])
        state = o["state"].copy()
        for i in np.flatnonzero(te | tr):
            state[i] = info["final_obs"][i]["state"]
        traj_v.append((state, r.copy(), te | tr))
    for i in range(3):
        a.reset(seed=10 + i)
        for t in range(15):
            o, r, te, tr, _ = a.step(acts[t, i])
            np.testing.assert_allclose(o["state"], traj_v[t][0][i], atol=1e-6)
            assert r == pytest.approx(traj_v[t][1][i])
            if te or tr:
                break


def test_apf_reward_uses_reference_at_the_observation() -> None:
    v = BatchedGuidanceEnv(4, GuidanceEnvConfig(reward="apf"))
    _, info = v.reset(seed=3)
    ref = info["ref_action"].copy()
    q = v.quad
    theta = heading_error(q.pos, q.yaw, v.goals)
    np.testing.assert_allclose(ref, reference_action(theta, q.pos[:, 2], v.goals[:, 2], v._scan_m), atol=1e-6)
    act = np.random.default_rng(1).uniform(-1, 1, (4, 3))
    _, r, te, _, _ = v.step(act)
    want = apf_reward(act, ref)
    np.testing.assert_allclose(r[~te], want[~te], atol=1e-6)


def test_goal_reached_and_sequence_advances() -> None:
    scen = wall_scenario(wall_x=8.0)
    goals = ((1.5, 0.0, 1.2), (3.0, 0.3, 1.0))
    cfg = GuidanceEnvConfig(scenario=scen, goals=GoalSequence(start=(0.0, 0.0, 0.0), goals=goals, start_yaw=0.0))
    env = GuidanceEnv(cfg)
    _, info = env.reset(seed=0)
    assert info["goals_total"] == 2
    rewards, idx = [], []
    for _ in range(300):
        _, r, te, tr, info = env.step(info["ref_action"])
        rewards.append(r)
        idx.append(info["goal_index"])
        if te or tr:
            break
    assert te and not info["collided"] and info["reached"]
    assert rewards.count(2.0) == 2
    assert idx[-1] == 1 and 0 in idx


def test_collision_terminates_with_penalty() -> None:
    scen = wall_scenario(wall_x=2.0)
    cfg = GuidanceEnvConfig(
        scenario=scen, goals=GoalSequence(start=(0.0, 0.0, 0.0), goals=((5.0, 0.0, 1.0),), start_yaw=0.0)
    )
    env = GuidanceEnv(cfg)
    env.reset(seed=0)
    for _ in range(100):
        _, r, te, tr, info = env.step(np.array([1.0, 0.0, 0.0], np.float32))
        if te or tr:
            break
    assert te and info["collided"] and r == -2.0
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(3, np.float32))


def test_spawn_is_airborne_one_metre_above_floor() -> None:
    v = BatchedGuidanceEnv(32)
    v.reset(seed=5)
    np.testing.assert_allclose(v.quad.pos[:, 2] - v.quad.floor_z(), 1.0)
    assert not v.quad.landed.any() and not v.quad.collided.any()


def test_horizon_truncates_and_same_step_autoreset() -> None:
    v = BatchedGuidanceEnv(2, GuidanceEnvConfig(horizon=3))
    v.reset(seed=0)
    zero = np.zeros((2, 3))
    for _ in range(2):
        _, _, te, tr, info = v.step(zero)
        assert not tr.any()
    o, _, te, tr, info = v.step(zero)
    assert tr.all() and not te.any()
    assert info["_final_obs"].all()
    assert set(info["final_obs"][0]) == {"depth", "scan", "state"}
    assert v._steps.tolist() == [0, 0]
    assert np.all(o["state"][:, 5:] == 0.0)


def test_next_step_autoreset() -> None:
    v = BatchedGuidanceEnv(2, GuidanceEnvConfig(horizon=2), autoreset_mode=AutoresetMode.NEXT_STEP)
    assert v.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    v.reset(seed=0)
    v.step(np.zeros((2, 3)))
    _, _, _, tr, _ = v.step(np.zeros((2, 3)))
    assert tr.all()
    _, r, te, tr, _ = v.step(np.ones((2, 3)))
    assert not (te | tr).any() and np.all(r == 0.0)


def test_graph_walk_and_random_goals(sapience: Scenario) -> None:
    v = BatchedGuidanceEnv(4, GuidanceEnvConfig(scenario=sapience, goals=GraphWalk(n_goals=16)))
    _, info = v.reset(seed=0)
    assert np.all(info["goals_total"] == 16)
    r = BatchedGuidanceEnv(
        8, GuidanceEnvConfig(scenario=sapience, goals=RandomGoals(min_distance=2.0, max_distance=4.0, pool_size=256))
    )
    _, info = r.reset(seed=0)
    d = info["distance_to_goal"]
    assert np.all((d >= 2.0) & (d <= 4.0))


def test_registered_ids() -> None:
    env = gym.make(ENV_ID, horizon=20)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    env.close()
    venv = gym.make_vec(ENV_ID, num_envs=4, vectorization_mode="vector_entry_point", depth_shape=(48, 64))
    assert isinstance(venv.unwrapped, BatchedGuidanceEnv)
    obs, _ = venv.reset(seed=0)
    assert obs["depth"].shape == (4, 1, 48, 64)
    assert venv.observation_space.contains(obs)
    venv.close()


def test_bad_config() -> None:
    with pytest.raises(ValueError, match="reward"):
        GuidanceEnvConfig(reward="speed")  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="unknown GuidanceEnvConfig"):
        BatchedGuidanceEnv(2, depth_size=3)
    with pytest.raises(ValueError, match="finite"):
        v = BatchedGuidanceEnv(1)
        v.reset(seed=0)
        v.step(np.full((1, 3), np.nan))


def test_random_goal_pool_is_clear_by_the_exact_geometry(sapience: Scenario) -> None:
    from coopsar.geometry import clearance, segment_clear

    v = BatchedGuidanceEnv(1, GuidanceEnvConfig(scenario=sapience, goals=RandomGoals(pool_size=512)))
    starts, goals = v.sampler._pool
    need = 0.4 + 0.15
    assert segment_clear(starts, goals, v.scene.boxes, need).all()
    assert (clearance(starts, v.scene.boxes) > need).all() and (clearance(goals, v.scene.boxes) > need).all()
    d = np.linalg.norm(goals - starts, axis=1)
    assert d.min() >= 1.0 and d.max() <= 6.0


def test_spawn_touching_a_wall_terminates_at_once() -> None:
    scen = wall_scenario(wall_x=3.0)
    cfg = GuidanceEnvConfig(scenario=scen, goals=GoalSequence(start=(2.8, 0.0, 0.0), goals=((-3.0, 0.0, 1.0),)))
    env = GuidanceEnv(cfg)
    env.reset(seed=0)
    _, r, te, _, info = env.step(np.zeros(3, np.float32))
    assert te and info["collided"] and r == -2.0
