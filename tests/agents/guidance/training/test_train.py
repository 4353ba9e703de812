"""Trainer persistence and the reward-bench / selection summaries."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
import torch

from agents.guidance.training.bench_reward import _read_curve, format_bench
from agents.guidance.training.train import CSV_FIELDS, TrainConfig, Trainer, plot_curve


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


def _write_log(d: Path, vals: list[float]) -> None:
    d.mkdir(parents=True)
    with (d / "log.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=CSV_FIELDS)
        w.writeheader()
        for i, v in enumerate(vals):
            w.writerow(
                {
                    "env_steps": 1000 * (i + 1),
                    "phase": "td3",
                    "val_success": v,
                    "val_crash": 0.01,
                    "snapshot": f"actor_{i}.pt",
                }
            )


def test_reward_bench_curve_metrics(tmp_path: Path) -> None:
    _write_log(tmp_path / "r", [0.2, 0.96, 0.9])
    curve = _read_curve(tmp_path / "r")
    assert curve == [(1000, 0.2, 0.01), (2000, 0.96, 0.01), (3000, 0.9, 0.01)]
    runs = [
        {"reward": "apf", "seed": 0, "steps_to_95": 2000, "final_success": 0.9, "final_crash": 0.0, "auc": 0.69},
        {"reward": "distance", "seed": 0, "steps_to_95": None, "final_success": 0.1, "final_crash": 0.2, "auc": 0.05},
    ]
    res = {
        "steps": 3000,
        "teacher": "none",
        "eval_runs": 1,
        "eval_every": 1000,
        "runs": runs,
        "summary": {},
        "auc_ratio_apf_over_distance": None,
    }
    text = format_bench(res)
    assert "not reached in budget" in text and "2000" in text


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
