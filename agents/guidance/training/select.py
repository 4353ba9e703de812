"""Model selection as in the paper: threshold on training goals, re-run on the training course, best on validation.

1. Candidates: snapshots whose in-training evaluation on the training course reached at
   least ``threshold`` of its goals (the paper kept models that "met a predefined threshold
   of successful goal completions").
2. Each candidate is re-run on the training course (``train_runs`` runs); the ``top_k``
   best go on.
3. Those fly the validation course (``val_runs`` runs, the paper's 20) and graph walks in
   the held-out validation buildings of every generator family (:func:`validation_buildings`;
   issue 18: the course alone no longer tells snapshots apart, every one flies it
   perfectly, while they differ by several points in buildings). The best (most goals over
   both, then fewest crashes, then the later snapshot: more training) is exported as
   ``best_actor.pt`` with ``selection.json``.

The buildings used here are the validation split; the figures a run reports as held-out
come from the families' later validation seeds, which selection never sees.
"""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

from coopsar.threads import use_threads

SELECTION_SEEDS = 2
"""Validation seeds per generator family the selection flies."""
WALK_GOALS = 6
"""Goals of each building's walk (walk seed 0)."""


def validation_buildings(per_family: int = SELECTION_SEEDS) -> tuple[str, ...]:
    """The first ``per_family`` validation-split buildings of every family, as ``FAMILY:SEED``."""
    from coopsar.families import FAMILIES, seeds_of

    return tuple(f"{f}:{s}" for f in FAMILIES for s in seeds_of(f, "validation", per_family))


def _fly_buildings(act: object, buildings: tuple[str, ...], runs: int, depth_shape: tuple[int, int]) -> dict:
    """Goals, attempts and crashes summed over a walk in each building."""
    from agents.guidance.training.courses import scenario_course
    from agents.guidance.training.evaluate import evaluate_course

    out = {"goals": 0, "attempts": 0, "crashes": 0}
    for b in buildings:
        res = evaluate_course(act, scenario_course(b, 0, WALK_GOALS), runs=runs, seed=3000, depth_shape=depth_shape)
        out = {k: out[k] + getattr(res, k) for k in out}
    return out


def select_model(
    run_dir: Path,
    threshold: float = 0.8,
    train_runs: int = 5,
    top_k: int = 3,
    val_runs: int = 20,
    buildings: tuple[str, ...] | None = None,
    building_runs: int = 3,
) -> dict:
    """Run the selection over ``run_dir``'s snapshots; returns the JSON-ready record.

    ``buildings``: the validation buildings (default :func:`validation_buildings`), each
    flown ``building_runs`` times; ``()`` selects on the course alone, as the paper did.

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
    blds = validation_buildings() if buildings is None else buildings
    stage2 = []
    for r in cands:
        pol = GuidancePolicy.load(run_dir / "snapshots" / r["snapshot"])
        res = evaluate_course(policy_act(pol), training, runs=train_runs, seed=2000, depth_shape=pol.depth_shape)
        stage2.append({"snapshot": r["snapshot"], "env_steps": int(r["env_steps"]), "training": res.to_dict()})
    stage2.sort(key=lambda s: (-s["training"]["goals"], s["training"]["crashes"], -s["env_steps"]))
    stage3 = []
    for s in stage2[:top_k]:
        pol = GuidancePolicy.load(run_dir / "snapshots" / s["snapshot"])
        res = evaluate_course(policy_act(pol), validation, runs=val_runs, seed=3000, depth_shape=pol.depth_shape)
        inside = _fly_buildings(policy_act(pol), blds, building_runs, pol.depth_shape)
        stage3.append({**s, "validation": res.to_dict(), "buildings": inside})

    def rank(s: dict) -> tuple[int, int, int]:
        v, b = s["validation"], s["buildings"]
        return (-(v["goals"] + b["goals"]), v["crashes"] + b["crashes"], -s["env_steps"])

    stage3.sort(key=rank)
    best = stage3[0]
    shutil.copyfile(run_dir / "snapshots" / best["snapshot"], run_dir / "best_actor.pt")
    record = {
        "run": str(run_dir),
        "threshold": threshold,
        "threshold_relaxed": relaxed,
        "candidates": len(cands),
        "buildings": list(blds),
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
        f"{'snapshot':22s} {'env steps':>9s} {'train goals':>11s} {'val goals':>9s} {'val crashes':>11s}"
        f" {'buildings':>9s} {'crashes':>7s}",
    ]
    val = {s["snapshot"]: s for s in rec["stage3_validation"]}
    for s in rec["stage2_training"]:
        v, b = val.get(s["snapshot"], {}).get("validation"), val.get(s["snapshot"], {}).get("buildings")
        vg, vc = (f"{v['goals']}/{v['attempts']}", str(v["crashes"])) if v else ("-", "-")
        bg, bc = (f"{b['goals']}/{b['attempts']}", str(b["crashes"])) if b else ("-", "-")
        lines.append(
            f"{s['snapshot']:22s} {s['env_steps']:9d} {s['training']['goals']:>5d}/{s['training']['attempts']:<5d} "
            f"{vg:>9s} {vc:>11s} {bg:>9s} {bc:>7s}"
        )
    b = rec["best"]
    lines.append(
        f"best: {b['snapshot']} -> {rec['run']}/best_actor.pt "
        f"(validation {b['validation']['goals']}/{b['validation']['attempts']} goals, "
        f"{b['validation']['crashes']} crashes; buildings {b['buildings']['goals']}/{b['buildings']['attempts']}, "
        f"{b['buildings']['crashes']} crashes)"
    )
    return "\n".join(lines)
