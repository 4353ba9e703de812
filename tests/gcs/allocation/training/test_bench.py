"""The benchmark: figures per method, gaps to the reference, the GAT share, the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from coopsar.cli.main import main
from gcs.allocation.model import GATAllocatorNet
from gcs.allocation.training.bench import check_targets, render, run
from gcs.allocation.training.groups import Group


@pytest.fixture(scope="module")
def weights(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("w") / "gat.pt"
    torch.save({"net": GATAllocatorNet().state_dict(), "arch": {"features": 2, "head_dim": 16}}, path)
    return path


def test_group_figures_against_exact_reference(weights: Path) -> None:
    group = Group(2, 6, 3, 424_242, 0.0)  # not in the cache: the exact reference is solved live
    out = run(("gat", "gat16", "greedy", "auction", "matching"), (group,), str(weights), samples=4, scenarios=False)
    res = out["groups"]["2x6"]
    assert res["instances"] == 3 and res["reference_recomputed"] == 3
    methods = res["methods"]
    for name in ("gat", "gat16", "greedy", "auction", "matching"):
        assert methods[name]["gap_mean_pct"] >= -1e-6, name  # nothing beats the exact optimum
        assert methods[name]["makespan"] >= methods["reference"]["makespan"] - 1e-6
        assert 3 <= methods[name]["steps"] <= 6, name  # the busiest of 2 UAVs visits 3 to 6 of the 6 tasks
    assert methods["gat"]["latency_p50_ms"] > 0
    assert set(res["gat_beats_share"]["gat"]) == {"greedy", "auction", "matching"}
    assert all(0 <= v <= 1 for v in res["gat_beats_share"]["gat"].values())
    text = render(out)
    assert "2x6 (3 instances" in text and "gat beats:" in text


def test_targets_report_misses() -> None:
    groups = {
        "2x10": {
            "methods": {
                "gat": {"gap_mean_pct": 7.0, "makespan": 10.0},
                "greedy": {"makespan": 12.0},
                "auction": {"makespan": 9.0},
            },
            "gat_beats_share": {"gat": {"greedy": 0.95}},
        }
    }
    got = {t["target"]: t["met"] for t in check_targets(groups)}
    assert got["2x10: gat greedy mean gap <= 5.0%"] is False
    assert got["2x10: gat mean makespan < greedy"] is True
    assert got["2x10: gat mean makespan < auction"] is False
    assert got["2x10: gat beats greedy on >= 90%"] is True


def test_cli_json_and_errors(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(
        [
            "bench",
            "allocation",
            "--json",
            "--groups",
            "2x10",
            "--limit",
            "2",
            "--methods",
            "greedy,auction",
            "--no-scenarios",
        ]
    )
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    row = out["groups"]["2x10"]["methods"]
    assert row["greedy"]["gap_mean_pct"] >= 0 and out["groups"]["2x10"]["instances"] == 2
    assert main(["bench", "allocation", "--groups", "9x9"]) == 2
    assert "unknown group" in capsys.readouterr().out
    assert main(["bench", "allocation", "--methods", "magic"]) == 2
    assert "unknown method" in capsys.readouterr().out
    assert main(["train", "allocation", "--ray-workers", "-1"]) == 2
    assert "--ray-workers must be 0 (every core) or more, got -1" in capsys.readouterr().out
    assert main(["train", "allocation", "--rl-baseline", "mean"]) == 2
    assert "--rl-baseline must be 'starts' or 'samples', got 'mean'" in capsys.readouterr().out


def test_multi_start_rows_report_their_steps_and_mission_time(weights: Path) -> None:
    group = Group(2, 6, 2, 434_343, 0.0)
    out = run(("gat", "gat-ms", "gat-ms-aug", "greedy"), (group,), str(weights), scenarios=False)
    rows = out["groups"]["2x6"]["methods"]
    for name in ("gat-ms", "gat-ms-aug"):
        assert rows[name]["makespan"] <= rows["gat"]["makespan"] + 1e-6  # the greedy rollout is one start
        assert rows[name]["mission_p95_ms"] >= rows[name]["latency_p95_ms"] > 0
    targets = {t["target"] for t in check_targets(out["groups"])}
    assert "2x6: gat-ms mean gap <= 3.0%" not in targets  # group labels without a target get none


@pytest.mark.integration
def test_auto_methods_under_both_cost_models(weights: Path) -> None:
    """The anytime planner's rows (first plan, producing stages) and the side-by-side ratios."""
    from gcs.allocation.training.bench import render_side_by_side, side_by_side

    group = Group(2, 6, 2, 424_242, 0.0)
    results = {
        c: run(("greedy", "auto@0.05"), (group,), str(weights), samples=2, scenarios=False, costs=c)
        for c in ("distance", "time")
    }
    for c, out in results.items():
        assert out["costs"] == c
        row = out["groups"]["2x6"]["methods"]["auto@0.05"]
        assert row["gap_mean_pct"] >= -1e-6 and row["makespan"] <= out["groups"]["2x6"]["methods"]["greedy"]["makespan"]
        assert sum(row["plan_methods"].values()) >= 2 and row["first_plan_p95_ms"] > 0
    # seconds at 0.6 m/s plus dwell are larger numbers than metres on the same instances
    assert (
        results["time"]["groups"]["2x6"]["methods"]["greedy"]["makespan"]
        > results["distance"]["groups"]["2x6"]["methods"]["greedy"]["makespan"]
    )
    table = side_by_side(results)
    assert set(table["2x6"]["auto@0.05"]) == {"distance", "time"}
    assert table["2x6"]["reference"]["time"] == pytest.approx(1.0)
    assert "auto@0.05" in render_side_by_side(table, ("distance", "time"))


def test_cli_refuses_an_unknown_cost_model(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "allocation", "--costs", "fuel", "--groups", "2x10"]) == 2
    assert "unknown cost model" in capsys.readouterr().out
