"""Model selection as in the paper: threshold on training goals, re-run on the training course, best on validation.

1. Candidates: snapshots whose in-training evaluation on the training course reached at
   least ``threshold`` of its goals (the paper kept models that "met a predefined threshold
   of successful goal completions").
2. Each candidate is re-run on the training course (``train_runs`` runs); the ``top_k``
   best go on.
3. Those fly the validation course (``val_runs`` runs, the paper's 20); the best (most
   goals, then fewest crashes) is exported as ``best_actor.pt`` with ``selection.json``.
"""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

from coopsar.threads import use_threads


def select_model(
    run_dir: Path, threshold: float = 0.8, train_runs: int = 5, top_k: int = 3, val_runs: int = 20
) -> dict:
    """Run the selection over ``run_dir``'s snapshots; returns the JSON-ready record.

    Raises:
        FileNotFoundError: if the run has no log or no snapshots.
    """

    from agents.guidance.policy import GuidancePolicy
    from agents.guidance.training.courses import load_course
    from agents.guidance.training.evaluate import evaluate_course, policy_act

    use_threads(1)
    log = run_dir / "log.csv"
    if not log.is_file():
        raise FileNotFoundError(f"no log.csv in {run_dir}")
    with log.open() as f:
        rows = [r for r in csv.DictReader(f) if r.get("snapshot")]
    if not rows:
        raise FileNotFoundError(f"no evaluated snapshots in {run_dir}")
    cands = [r for r in rows if float(r["train_success"]) >= threshold]
    relaxed = not cands
    if relaxed:
        cands = sorted(rows, key=lambda r: -float(r["train_success"]))[:top_k]
    training, validation = load_course("training"), load_course("validation")
    stage2 = []
    for r in cands:
        pol = GuidancePolicy.load(run_dir / "snapshots" / r["snapshot"])
        res = evaluate_course(policy_act(pol), training, runs=train_runs, seed=2000, depth_shape=pol.depth_shape)
        stage2.append({"snapshot": r["snapshot"], "env_steps": int(r["env_steps"]), "training": res.to_dict()})
    stage2.sort(key=lambda s: (-s["training"]["goals"], s["training"]["crashes"]))
    stage3 = []
    for s in stage2[:top_k]:
        pol = GuidancePolicy.load(run_dir / "snapshots" / s["snapshot"])
        res = evaluate_course(policy_act(pol), validation, runs=val_runs, seed=3000, depth_shape=pol.depth_shape)
        stage3.append({**s, "validation": res.to_dict()})
    stage3.sort(key=lambda s: (-s["validation"]["goals"], s["validation"]["crashes"]))
    best = stage3[0]
    shutil.copyfile(run_dir / "snapshots" / best["snapshot"], run_dir / "best_actor.pt")
    record = {
        "run": str(run_dir),
        "threshold": threshold,
        "threshold_relaxed": relaxed,
        "candidates": len(cands),
        "stage2_training": stage2,
        "stage3_validation": stage3,
        "best": best,
    }
    (run_dir / "selection.json").write_text(json.dumps(record, indent=1))
    return record


def format_selection(rec: dict) -> str:
    lines = [
        f"model selection in {rec['run']}: {rec['candidates']} candidate(s) "
        f"{'(none met the threshold: best by training success)' if rec['threshold_relaxed'] else ''}".rstrip(),
        f"{'snapshot':22s} {'env steps':>9s} {'train goals':>11s} {'val goals':>9s} {'val crashes':>11s}",
    ]
    val = {s["snapshot"]: s["validation"] for s in rec["stage3_validation"]}
    for s in rec["stage2_training"]:
        v = val.get(s["snapshot"])
        vg = f"{v['goals']}/{v['attempts']}" if v else "-"
        vc = str(v["crashes"]) if v else "-"
        lines.append(
            f"{s['snapshot']:22s} {s['env_steps']:9d} {s['training']['goals']:>5d}/{s['training']['attempts']:<5d} "
            f"{vg:>9s} {vc:>11s}"
        )
    b = rec["best"]
    lines.append(
        f"best: {b['snapshot']} -> {rec['run']}/best_actor.pt "
        f"(validation {b['validation']['goals']}/{b['validation']['attempts']} goals, "
        f"{b['validation']['crashes']} crashes)"
    )
    return "\n".join(lines)
