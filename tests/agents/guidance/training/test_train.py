"""Trainer persistence, the recipe's one config dataclass and the learning curve."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from agents.guidance.training.train import TrainConfig, Trainer, plot_curve


def test_checkpoint_resume_restores_networks_counters_and_config(tmp_path: Path) -> None:
    cfg = TrainConfig(steps=123, seed=4, buffer=64, envs_per_group=1)
    tr = Trainer(cfg, tmp_path, progress=False)
    tr.state.update(phase="td3", env_steps=777, td3_steps=500)
    with torch.no_grad():
        next(tr.agent.net.actor.parameters()).add_(1.0)
    tr.save_checkpoint()
    back = Trainer.resume(tmp_path, progress=False, steps=999)
    assert back.state["env_steps"] == 777 and back.state["phase"] == "td3"
    assert back.cfg.steps == 999 and back.cfg.seed == 4
    for p, q in zip(tr.agent.net.parameters(), back.agent.net.parameters(), strict=True):
        assert torch.equal(p, q)


def test_learning_curve_png_is_written(tmp_path: Path) -> None:
    rows = [
        {"env_steps": 100, "phase": "bc", "val_success": 0.5, "train_success": 0.4, "val_crash": 0.1},
        {"env_steps": 100, "phase": "critic", "val_success": ""},
    ]
    plot_curve(rows, tmp_path / "c.png", "t")
    assert (tmp_path / "c.png").stat().st_size > 1000


def test_resume_without_checkpoint_fails(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        Trainer.resume(tmp_path)


def test_the_config_defaults_are_the_shipped_weights_command() -> None:
    """``coopsar train guidance`` with no options reproduces the weights README's command."""
    cfg = TrainConfig()
    shipped = {
        "steps": 14000,
        "seed": 0,
        "eval_every": 4000,
        "envs_per_group": 4,
        "dagger_rounds": 8,
        "bc_round_steps": 16000,
        "bc_updates": 3000,
        "bc_batch": 64,
        "critic_updates": 100,
        "eval_runs_val": 2,
        "eval_runs_train": 1,
        "bc_weight": 1.0,
        "family_buildings": 12,
        "teacher_half_width": 0.45,
        "teacher_depth_band": 0.45,
        "teacher_gap_lookahead": 2.0,
        "teacher_turn_first": True,
    }
    assert {k: getattr(cfg, k) for k in shipped} == shipped
    td3 = cfg.td3()
    assert td3.bc_weight == 1.0 and td3.batch_size == cfg.batch_size and not td3.freeze_encoder


def test_a_config_saved_before_the_flat_dataclass_still_loads() -> None:
    old = TrainConfig().to_dict()
    for k in ("gamma", "tau", "actor_lr", "critic_lr", "policy_noise", "noise_clip", "policy_delay"):
        old.pop(k)
    old.update(reward="apf", teacher="blend", warmup_steps=2000)
    old["td3"] = {"gamma": 0.9, "tau": 0.01, "actor_lr": 1e-4, "critic_lr": 3e-4, "policy_noise": 0.2}
    old["td3"].update(noise_clip=0.5, policy_delay=2, freeze_encoder=True)
    cfg = TrainConfig.from_dict(old)
    assert cfg.gamma == 0.9 and cfg.tau == 0.01


@pytest.mark.parametrize("removed", [{"teacher": "none"}, {"teacher": "apf"}, {"reward": "distance"}])
def test_a_run_made_with_a_removed_option_is_refused_by_name(removed: dict) -> None:
    d = {**TrainConfig().to_dict(), **removed}
    with pytest.raises(ValueError, match="removed option"):
        TrainConfig.from_dict(d)


def test_the_family_mix_takes_train_seeds_of_every_family_only() -> None:
    from coopsar.families import FAMILIES, split_of

    mix = TrainConfig(family_buildings=2).family_mix()
    assert len(mix) == 2 * len(FAMILIES) and {f for f, _ in mix} == set(FAMILIES)
    assert all(split_of(f, s) == "train" for f, s in mix)


def test_a_config_saved_before_the_family_mix_resumes_as_it_was_run() -> None:
    """A run made before issue 18's recipes had none of their fields; it must not pick up the new defaults."""
    old = TrainConfig().to_dict()
    old.pop("family_buildings")
    old.pop("teacher_half_width")
    for k in ("teacher_depth_band", "teacher_gap_lookahead", "teacher_turn_first"):
        old.pop(k)
    cfg = TrainConfig.from_dict(old)
    assert cfg.family_mix() == () and cfg.teacher_half_width == 0.0
    assert cfg.teacher_depth_band == 0.0 and cfg.teacher_gap_lookahead == 0.0 and not cfg.teacher_turn_first
