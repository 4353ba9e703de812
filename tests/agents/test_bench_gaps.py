"""``coopsar bench gaps``: its geometry, one tiny sweep through the agent loop, and the braking model it measures."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from agents.bench_gaps import GapConfig, gap_scenario, narrowest_passed, run_sweep, stopping_distance
from agents.safety import SafetyConfig, SafetyLayer
from coopsar.geometry import Boxes, segment_box_distance
from coopsar.scenario import ScenarioError


@pytest.mark.parametrize("kind", ["door", "aisle"])
def test_the_gap_is_as_wide_as_asked_and_the_graph_accepts_it(kind: str) -> None:
    s = gap_scenario(kind, 0.95)
    boxes = Boxes.from_scenario(s)
    a, b = np.array(s.node("A").position), np.array(s.node("B").position)
    # the A-B edge runs down the middle of the gap: half its width from the nearest box
    assert float(segment_box_distance(a, b, boxes).min()) == pytest.approx(0.475)
    with pytest.raises(ScenarioError, match="passes within"):
        gap_scenario(kind, 0.75)  # narrower than the UAV: the graph refuses it
    with pytest.raises(ValueError, match="gap kind"):
        gap_scenario("window", 1.0)  # type: ignore[arg-type]


def test_bad_sweep_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="exceed 2 x radius"):
        GapConfig(widths=(0.7,))
    with pytest.raises(ValueError, match="runs"):
        GapConfig(runs=0)


def test_a_tiny_sweep_flies_the_agent_loop_through_a_door() -> None:
    cfg = GapConfig(kinds=("door",), widths=(1.2,), runs=1, time_limit_s=30.0, policy="apf")
    result = run_sweep(cfg)
    json.dumps(result)  # one JSON object
    [row] = result["rows"]
    assert (row["kind"], row["width"], row["runs"]) == ("door", 1.2, 1)
    [run] = row["runs_detail"]
    assert row["passed"] == 1 and row["contacts"] == 0, run
    assert run["end"][0] > 3.0  # it really crossed the wall at x = 0 to the goal at x = 3.7
    assert 0.0 < run["min_margin_m"] <= 0.2 + 1e-6  # the door leaves 0.2 m either side of a centred UAV
    assert result["narrowest_passed"] == {"door": 1.2}


def test_the_cli_prints_one_json_object(capsys) -> None:
    from coopsar.cli.main import main

    rc = main(["bench", "gaps", "--json", "--kinds", "aisle", "--widths", "1.3", "--runs", "1", "--policy", "apf"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["rows"][0]["kind"] == "aisle" and out["target_width"] == pytest.approx(1.05)
    assert main(["bench", "gaps", "--widths", "0.5", "--runs", "1"]) == 2


def test_narrowest_passed_needs_every_wider_width_clean() -> None:
    from agents.bench_gaps import WidthResult

    rows = [WidthResult("door", w, 2, p, c, 1.0, 0.1) for w, p, c in [(1.0, 1, 0), (1.1, 2, 0), (1.2, 2, 0)]]
    assert narrowest_passed(rows) == 1.1
    rows[2] = WidthResult("door", 1.2, 2, 2, 1, 1.0, 0.1)
    assert narrowest_passed(rows) is None


def test_the_braking_model_covers_the_measured_stopping_distance() -> None:
    """The safety layer's braking distance bounds the simulated vehicle's, and the closed loop stops short of a wall."""
    from sim.dynamics import Quadrotor
    from sim.scene import SimScene

    cfg = SafetyConfig()
    for v, d in stopping_distance((0.3, 0.6, 1.0)).items():
        assert 0.0 < d <= cfg.braking_distance(float(v))
    scene = SimScene.from_scenario(gap_scenario("door", 1.0))
    layer = SafetyLayer(cfg)
    for speed in (1.0, 0.6):
        q = Quadrotor(1, scene)
        q.reset([0], [[-4.0, 1.8, 1.0]], [0.0])  # flying at the wall beside the door
        seen = []
        for _ in range(15 * 12):
            seen.append(-0.1 - q.pos[0, 0])
            scan = np.full(72, np.inf)
            scan[0] = seen[max(0, len(seen) - 2)]  # a scan two control ticks old
            cmd = layer.apply([speed, 0.0, 0.0], scan, goal_distance_m=10.0)
            q.step([[cmd.v_forward, cmd.v_left, 0.0, 0.0]], 1 / 15)
        assert not q.collided[0]
        assert min(seen) > cfg.emergency_range - 0.01, f"{speed} m/s: closest {min(seen):.3f} m"
        assert math.isclose(-0.1 - q.pos[0, 0], cfg.stop_range, abs_tol=0.03)
