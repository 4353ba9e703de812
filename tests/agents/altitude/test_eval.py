"""``coopsar eval altitude``: the evaluation pipeline, its report and its CLI."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from agents.altitude.cli import _finite
from agents.altitude.eval import METHODS, EvalConfig, _match, format_table, run_eval, write_figure
from agents.altitude.flights import fly, plans_for
from coopsar.cli.main import main
from coopsar.scenario import Scenario
from sim.sensors.downward import DownwardCameraParams


def test_match_pairs_each_true_step_with_one_detection_in_the_window() -> None:
    truth = [(100, 1.0), (400, -1.0)]
    assert _match(truth, [(101, 0.99), (398, -1.0)], 3, 0.1) == (2, 0, [1, -2])
    assert _match(truth, [(105, 1.0)], 3, 0.1) == (0, 1, [])  # late: a miss and a false change
    assert _match(truth, [(100, -1.0), (400, -1.0)], 3, 0.1) == (1, 1, [0])  # wrong sign
    assert _match(truth, [], 3, 0.1) == (0, 0, [])


def test_sapience_plans_cover_the_required_manoeuvres(sapience: Scenario) -> None:
    plans = plans_for(sapience, 2, np.random.default_rng(0))
    assert [p.uav for p in plans] == ["uav1", "uav2"]
    assert [p.home_floor_z for p in plans] == [0.0, 1.0]
    for p in plans:
        labels = [leg.label for leg in p.legs]
        assert labels[0] == "takeoff" and labels[-1] == "land"
        assert "ledge-slow" in labels and "ledge-fast" in labels and "vertical" in labels
        slow = [leg.speed for leg in p.legs if leg.label == "ledge-slow"]
        fast = [leg.speed for leg in p.legs if leg.label == "ledge-fast"]
        assert max(slow) <= 0.3 and min(fast) >= 0.8
        assert p.legs[-1].target == p.start  # lands back where it took off


def test_flights_are_collision_free_and_cross_the_platform(sapience: Scenario) -> None:
    plans = plans_for(sapience, 2, np.random.default_rng(4))
    truth = fly(sapience, plans, np.random.default_rng(5))
    for i in range(2):
        a = truth.active[i]
        floors = truth.floor_z[i][a]
        assert set(np.unique(floors)) == {0.0, 1.0}
        assert np.sum(np.abs(np.diff(floors)) > 0.5) >= 4
        assert truth.pos[i][a][-1][2] == pytest.approx(plans[i].home_floor_z, abs=1e-9)
        assert np.abs(truth.vel[i][a][:, 2]).max() <= 1.05


def test_small_eval_runs_and_reports(demo_scenario: Scenario, tmp_path: Path) -> None:
    cfg = EvalConfig(flights=1, seed=3, camera=DownwardCameraParams(width=64, height=36), generic_visits=2)
    r = run_eval(demo_scenario, cfg, "demo")
    assert [m.method for m in r.methods] == list(METHODS)
    f = r.method("filter")
    assert f.rms < r.method("raw SLAM z").rms
    assert f.rms < 0.05
    assert r.us_per_sample_cpu > 0.0
    text = format_table(r)
    for m in METHODS:
        assert m in text
    assert "us/sample" in text and "done-when targets" in text
    obj = json.loads(json.dumps(_finite(r.to_json()), allow_nan=False))
    assert set(obj["targets"]) >= {"filter_rms_at_most_0.03m", "no_false_level_changes"}
    assert len(obj["per_flight"]) == 1
    png = write_figure(r, tmp_path / "fig.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_is_registered_and_rejects_bad_arguments(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["eval", "altitude", "--help"])
    assert "--flights" in capsys.readouterr().out
    assert main(["eval", "altitude", "--flights", "0"]) == 2
    assert main(["eval", "altitude", "--resolution", "wide"]) == 2
    assert "resolution" in capsys.readouterr().err
    assert main(["eval", "altitude", "--scenario", "no_such_scenario"]) == 2
    assert "cannot load scenario" in capsys.readouterr().err


def test_finite_replaces_nan_for_json() -> None:
    assert _finite({"a": [math.nan, 1.0, (math.inf,)]}) == {"a": [None, 1.0, [None]]}


@pytest.mark.slow
def test_sapience_eval_meets_the_targets_on_two_flights(sapience: Scenario) -> None:
    r = run_eval(sapience, EvalConfig(flights=2, seed=0), "sapience")
    assert all(t["pass"] for t in r.targets().values()), r.targets()
