"""``coopsar train allocation --bench-throughput``: REINFORCE environment steps per second,
the single-process trainer against Ray rollout workers, side by side in one run.

Both sides run the same number of updates of the shipped recipe's second phase from the
same weights (the shipped file when it loads, else a fresh network) on the same pool:
the single process flies one batch per update in the learner
(``ray_workers = 1``); the Ray side flies one batch per worker per update, in parallel,
and the learner averages the gradients (:class:`~gcs.allocation.training.train.Rollouts`).
An environment step is one decision epoch of one mission
(:attr:`~gcs.allocation.decoding.BatchResult.epochs`). The Ray start-up (``ray.init`` and
the actors) is timed apart and not counted.
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from gcs.allocation.model import GATAllocatorNet
from gcs.allocation.training.train import ARCH, Rollouts, TrainConfig, build_pool, rl_update


def _weights() -> dict:
    """The shipped weights when present, else a seeded fresh network's."""
    from gcs.allocation.gat_allocator import WEIGHTS

    if WEIGHTS.exists():
        return torch.load(WEIGHTS, weights_only=False)["net"]
    torch.manual_seed(0)
    return GATAllocatorNet(**ARCH).state_dict()


def _side(cfg: TrainConfig, pool, weights: dict, updates: int) -> dict[str, float]:
    t0 = time.perf_counter()
    rollouts = Rollouts(cfg, pool)
    startup = time.perf_counter() - t0
    net = GATAllocatorNet(**ARCH)
    net.load_state_dict(weights)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr_rl)
    try:
        rl_update(net, opt, rollouts, 0)  # warm-up: imports and first-call costs, not counted
        steps, t1 = 0, time.perf_counter()
        for i in range(updates):
            opt.zero_grad()
            steps += rl_update(net, opt, rollouts, i + 1)[0]["env_steps"]
        wall = time.perf_counter() - t1
    finally:
        rollouts.close()
    return {
        "workers": rollouts.workers,
        "updates": updates,
        "env_steps": steps,
        "wall_s": wall,
        "env_steps_per_s": steps / wall,
        "startup_s": startup,
    }


def run(cfg: TrainConfig, updates: int = 6, workers: int = 2) -> dict[str, object]:
    """Both sides on ``cfg``'s pool (cached beside its ``run_dir``)."""
    run_dir = Path(cfg.run_dir)
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    pool = build_pool(cfg, run_dir.parent / "pool.npz")
    weights = _weights()
    single = _side(replace(cfg, ray_workers=1), pool, weights, updates)
    ray_side = _side(replace(cfg, ray_workers=workers), pool, weights, updates)
    ratio = ray_side["env_steps_per_s"] / single["env_steps_per_s"]
    return {
        "single_process": single,
        "ray": ray_side,
        "ratio": ratio,
        "target": {"ratio_at_least": 1.6, "met": bool(ratio >= 1.6)},
        "rl_baseline": cfg.rl_baseline,
        "samples": cfg.samples,
    }


def render(result: dict[str, object]) -> str:
    """The two sides as a table, and the ratio."""
    lines = ["trainer          workers  updates  env steps   wall s  env steps/s  start-up s"]
    for name in ("single_process", "ray"):
        r = result[name]
        assert isinstance(r, dict)
        lines.append(
            f"{name:<16} {r['workers']:>7} {r['updates']:>8} {r['env_steps']:>10} {r['wall_s']:>8.1f}"
            f" {r['env_steps_per_s']:>12.1f} {r['startup_s']:>11.1f}"
        )
    target = result["target"]
    assert isinstance(target, dict)
    met = "met" if target["met"] else "MISSED"
    lines.append(f"ratio ray / single process: {float(np.asarray(result['ratio'])):.2f}x (target 1.6x: {met})")
    return "\n".join(lines)
