"""``coopsar bench reward``: the paper's APF reward against a distance reward, same everything else.

Both rewards train the same network with the same TD3 settings, observations, env mix and
env-step budget, for several seeds each (``runs/bench_reward/<reward>-s<seed>``, each a
resumable :class:`agents.guidance.training.train.Trainer` run; finished runs are read back, not
retrained). Every ``eval_every`` env steps the actor flies the validation course.

Reported per run and per reward:

* steps to first reach 95 % validation success ("not reached in budget" otherwise);
* final validation success and crash rate;
* area under the success curve: the mean validation success over the evaluation points
  (the step-wise integral of the curve divided by the budget), in [0, 1].

``--teacher none`` (default) is the paper's comparison, TD3 from scratch. ``--teacher apf``
warm-starts both rewards identically (a short DAgger BC on the paper's ``a*``, 2 rounds x
2,000 steps, then critic pre-training with each reward) and measures what each reward does
to that policy under TD3 (no BC pull: ``bc_weight = 0``).
"""

from __future__ import annotations

import csv
import statistics
from pathlib import Path

REWARDS = ("apf", "distance")
TARGET = 0.95


def _read_curve(run_dir: Path) -> list[tuple[int, float, float]]:
    with (run_dir / "log.csv").open() as f:
        rows = [r for r in csv.DictReader(f) if r.get("val_success")]
    return [(int(r["env_steps"]), float(r["val_success"]), float(r["val_crash"])) for r in rows]


def run_one(
    reward: str,
    seed: int,
    steps: int,
    eval_every: int,
    eval_runs: int,
    teacher: str,
    out: Path,
    envs_per_group: int = 2,
) -> dict:
    """Train (or resume, or read back) one run and summarise its validation curve."""
    from agents.guidance.training.td3 import TD3Config
    from agents.guidance.training.train import TrainConfig, Trainer

    run_dir = out / f"{reward}-{teacher}-s{seed}"
    ckpt = run_dir / "checkpoint.pt"
    if ckpt.exists():
        tr = Trainer.resume(run_dir, progress=False, steps=steps)
        if tr.state["td3_steps"] < steps:
            tr.run()
    else:
        cfg = TrainConfig(
            reward=reward,
            teacher=teacher,
            steps=steps,
            seed=seed,
            eval_every=eval_every,
            eval_runs_val=eval_runs,
            eval_runs_train=0,
            envs_per_group=envs_per_group,
            warmup_steps=min(2_000, steps // 5),
            dagger_rounds=2,
            bc_round_steps=2_000,
            bc_updates=150,
            bc_batch=64,
            critic_updates=50,
            td3=TD3Config(bc_weight=0.0, batch_size=64),
        )
        Trainer(cfg, run_dir, progress=False).run()
    curve = _read_curve(run_dir)
    reached = next((s for s, v, _ in curve if v >= TARGET), None)
    return {
        "reward": reward,
        "seed": seed,
        "run": str(run_dir),
        "curve": curve,
        "steps_to_95": reached,
        "final_success": curve[-1][1] if curve else 0.0,
        "final_crash": curve[-1][2] if curve else 0.0,
        "auc": statistics.fmean(v for _, v, _ in curve) if curve else 0.0,
    }


def run_bench(
    seeds: list[int],
    steps: int,
    eval_every: int,
    eval_runs: int,
    teacher: str,
    out: Path,
    rewards: tuple[str, ...] = REWARDS,
    envs_per_group: int = 2,
) -> dict:
    runs = [run_one(r, s, steps, eval_every, eval_runs, teacher, out, envs_per_group) for r in rewards for s in seeds]
    summary = {}
    for r in rewards:
        rr = [x for x in runs if x["reward"] == r]
        reached = [x["steps_to_95"] for x in rr if x["steps_to_95"] is not None]
        summary[r] = {
            "runs": len(rr),
            "reached_95": len(reached),
            "median_steps_to_95": statistics.median(reached) if reached else None,
            "final_success_mean": statistics.fmean(x["final_success"] for x in rr),
            "final_crash_mean": statistics.fmean(x["final_crash"] for x in rr),
            "auc_mean": statistics.fmean(x["auc"] for x in rr),
        }
    ratio = None
    if summary.get("apf") and summary.get("distance") and summary["distance"]["auc_mean"] > 0:
        ratio = summary["apf"]["auc_mean"] / summary["distance"]["auc_mean"]
    return {
        "steps": steps,
        "eval_every": eval_every,
        "eval_runs": eval_runs,
        "teacher": teacher,
        "seeds": seeds,
        "runs": runs,
        "summary": summary,
        "auc_ratio_apf_over_distance": ratio,
    }


def format_bench(res: dict) -> str:
    lines = [
        f"reward bench: {res['steps']} TD3 env steps per run, warm start: {res['teacher']}, "
        f"validation ({res['eval_runs']} runs x 16 goals) every {res['eval_every']} steps",
        f"{'reward':9s} {'seed':>4s} {'steps to 95%':>22s} {'final success':>13s} {'final crash':>11s} {'AUC':>6s}",
    ]
    for x in res["runs"]:
        reach = str(x["steps_to_95"]) if x["steps_to_95"] is not None else "not reached in budget"
        lines.append(
            f"{x['reward']:9s} {x['seed']:4d} {reach:>22s} {100 * x['final_success']:12.1f}% "
            f"{100 * x['final_crash']:10.1f}% {x['auc']:6.3f}"
        )
    for r, s in res["summary"].items():
        med = s["median_steps_to_95"]
        lines.append(
            f"{r:9s} mean: reached 95% in {s['reached_95']}/{s['runs']} runs"
            f"{f' (median {med:.0f} steps)' if med is not None else ''}, final success "
            f"{100 * s['final_success_mean']:.1f}%, crash {100 * s['final_crash_mean']:.1f}%, "
            f"AUC {s['auc_mean']:.3f}"
        )
    if res["auc_ratio_apf_over_distance"] is not None:
        lines.append(f"AUC ratio apf/distance: {res['auc_ratio_apf_over_distance']:.2f}")
    return "\n".join(lines)
