"""Inference: exported actor round trip, the APF fallback against the env's reference action, bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from agents.guidance.networks import NetworkConfig
from agents.guidance.policy import SHIPPED_WEIGHTS, ApfPolicy, GuidancePolicy
from agents.guidance.training.actor_critic import GuidanceNet, Obs
from agents.guidance.training.td3 import export_actor


def test_export_and_load_give_the_same_actions(tmp_path: Path) -> None:
    torch.manual_seed(0)
    net = GuidanceNet(NetworkConfig(depth_shape=(16, 16)))
    net.eval()
    export_actor(net, tmp_path / "a.pt", {"note": "test"})
    pol = GuidancePolicy.load(tmp_path / "a.pt")
    assert pol.depth_shape == (16, 16)
    assert pol.meta["note"] == "test"
    rng = np.random.default_rng(0)
    depth, scan, state = rng.random((1, 16, 16)), rng.random(72), rng.uniform(-1, 1, 8)
    a = pol.act(depth, scan, state)
    with torch.no_grad():
        obs = Obs(
            torch.tensor(depth[None], dtype=torch.float32),
            torch.tensor(scan[None], dtype=torch.float32),
            torch.tensor(state[None], dtype=torch.float32),
        )
        ref = net.act(obs)[0].numpy()
    assert a.shape == (3,)
    assert np.allclose(a, ref, atol=1e-6)
    assert np.all(np.abs(a) <= 1.0)


def test_bad_inputs_and_files_are_refused(tmp_path: Path) -> None:
    net = GuidanceNet(NetworkConfig(depth_shape=(16, 16)))
    export_actor(net, tmp_path / "a.pt")
    pol = GuidancePolicy.load(tmp_path / "a.pt")
    with pytest.raises(ValueError, match="scan"):
        pol.act(np.zeros((1, 16, 16)), np.zeros(70), np.zeros(8))
    with pytest.raises(ValueError, match="state"):
        pol.act(np.zeros((1, 16, 16)), np.zeros(72), np.zeros(7))
    with pytest.raises(ValueError, match="depth image must be"):
        pol.act(np.zeros((1, 24, 32)), np.zeros(72), np.zeros(8))
    with pytest.raises(FileNotFoundError):
        GuidancePolicy.load(tmp_path / "missing.pt")
    torch.save({"something": 1}, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="not a coopsar guidance"):
        GuidancePolicy.load(tmp_path / "bad.pt")


def test_apf_policy_reproduces_the_env_reference_action() -> None:
    from sim.envs import BatchedGuidanceEnv, GuidanceEnvConfig

    env = BatchedGuidanceEnv(4, GuidanceEnvConfig(scenario="sapience", sensor_noise=False, depth_shape=(16, 16)))
    obs, info = env.reset(seed=3)
    apf = ApfPolicy()
    for _ in range(3):
        for i in range(4):
            a = apf.act(obs["depth"][i], obs["scan"][i], obs["state"][i])
            assert np.allclose(a, info["ref_action"][i], atol=1e-3)
        obs, _r, _te, _tr, info = env.step(info["ref_action"])


@pytest.mark.skipif(not SHIPPED_WEIGHTS.exists(), reason="no shipped weights yet")
def test_shipped_weights_load_and_act() -> None:
    pol = GuidancePolicy.load()
    h, w = pol.depth_shape
    a = pol.act(
        np.ones((1, h, w), np.float32), np.ones(72, np.float32), np.array([0.5, 0, 1, 0, 0.33, 0, 0, 0], np.float32)
    )
    assert a.shape == (3,)
    assert a[0] > 0.3  # open space, goal dead ahead: fly forward
