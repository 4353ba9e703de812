"""``coopsar eval targets`` end to end on a small hall: a real simulated flight, the live search,
the final map, and the competition-style score (table and one JSON object)."""

from __future__ import annotations

import json

import pytest

from coopsar.cli.main import main
from coopsar.scenario import parse_scenario
from gcs.search.evaluate import score
from gcs.search.fusion import Track
from tests.sim.sensors.test_targets import hall


@pytest.mark.slow  # two simulated flights: about 25 s
def test_eval_targets_flies_scores_and_reports(tmp_path, capsys) -> None:
    path = tmp_path / "hall.json"
    path.write_text(json.dumps(hall()))
    assert main(["eval", "targets", "--scenario", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    (r,) = out["scenarios"]
    assert r["found"] == r["targets"] == 3 and r["false_positives"] == 0 and r["kind_right"] == 3
    assert r["max_error_m"] < 0.15
    assert all(t["first_detection_s"] <= r["mission_s"] for t in r["per_target"])
    assert r["per_kind"]["mannequin"] == {"targets": 2, "found": 2, "kind_right": 2, "missed": 0, "false_positives": 0}
    assert main(["eval", "targets", "--scenario", str(path)]) == 0
    table = capsys.readouterr().out
    assert "found 3/3" in table and "checks: found_fraction ok, false_positives ok" in table


def test_score_counts_misses_false_positives_and_wrong_kinds() -> None:
    s = parse_scenario(hall())

    def track(tid: str, kind: str, pos: tuple[float, float, float]) -> Track:
        return Track(tid, kind, None, pos, 0.8, 3.0, "uav1", 3.0)

    tracks = [
        track("a", "box", (4.1, 3.0, 0.0)),  # the standing mannequin, called a box
        track("b", "box", (2.6, 3.05, 0.0)),  # the carton
        track("c", "mannequin", (6.5, 5.0, 0.0)),  # nothing there
    ]
    sc = score(s, tracks)
    assert (sc["found"], sc["kind_right"], sc["false_positives"], sc["missed"]) == (2, 1, 1, 1)
    assert sc["per_kind"]["box"]["false_positives"] == 0 and sc["per_kind"]["mannequin"]["false_positives"] == 1
    assert sc["max_error_m"] == pytest.approx(0.1)


def test_eval_targets_refuses_a_scenario_without_targets(tmp_path, capsys) -> None:
    data = hall(objects=False)
    path = tmp_path / "bare.json"
    path.write_text(json.dumps(data))
    assert main(["eval", "targets", "--scenario", str(path)]) == 2
    assert "no targets" in capsys.readouterr().err
