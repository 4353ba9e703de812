"""Model selection: the paper's three stages, with the held-out validation buildings in the last."""

from __future__ import annotations

import shutil
from pathlib import Path

from agents.guidance.policy import SHIPPED_WEIGHTS
from agents.guidance.training.select import format_selection, select_model, validation_buildings
from coopsar.families import FAMILIES, split_of

LOG_HEADER = "env_steps,phase,updates,wall_s,train_success,train_crash,val_success,val_crash,snapshot\n"


def _run(tmp_path: Path, snapshots: list[tuple[int, float]]) -> Path:
    """A run directory whose snapshots are all the shipped actor, logged at these steps and training success."""
    (tmp_path / "snapshots").mkdir()
    rows = []
    for steps, success in snapshots:
        name = f"actor_{steps:07d}.pt"
        shutil.copyfile(SHIPPED_WEIGHTS, tmp_path / "snapshots" / name)
        rows.append(f"{steps},bc,0,1.0,{success},0.0,1.0,0.0,{name}\n")
    (tmp_path / "log.csv").write_text(LOG_HEADER + "".join(rows))
    return tmp_path


def test_the_validation_buildings_are_validation_seeds_of_every_family() -> None:
    blds = validation_buildings()
    assert {b.split(":")[0] for b in blds} == set(FAMILIES) and len(blds) == 2 * len(FAMILIES)
    assert all(split_of(b.split(":")[0], int(b.split(":")[1])) == "validation" for b in blds)


def test_selection_flies_the_buildings_and_breaks_a_tie_for_the_later_snapshot(tmp_path: Path) -> None:
    run = _run(tmp_path, [(100, 1.0), (200, 1.0), (300, 0.5)])
    rec = select_model(run, train_runs=1, top_k=2, val_runs=1, buildings=("pillars:0",), building_runs=1)
    assert rec["candidates"] == 2  # 300 is under the 0.8 threshold
    # identical weights tie on every figure: the later snapshot has had more training
    assert rec["best"]["snapshot"] == "actor_0000200.pt"
    b = rec["best"]["buildings"]
    assert b["attempts"] == 6 and 0 <= b["goals"] <= 6 and rec["buildings"] == ["pillars:0"]
    assert (run / "best_actor.pt").read_bytes() == (run / "snapshots" / "actor_0000200.pt").read_bytes()
    assert "buildings" in format_selection(rec)
