"""``coopsar eval targets`` end to end on a small hall: a real simulated flight, the live search,
the final map, and the competition-style score (table and one JSON object)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from coopsar import protocol as P
from coopsar.cli.main import main
from coopsar.depthcloud import DepthPointsConfig
from coopsar.objects import object_parts
from coopsar.scenario import parse_scenario
from gcs.mapping.simulate import FlightScan, fly
from gcs.search.evaluate import score
from gcs.search.fusion import Track
from tests.gcs.search.blind import blind_room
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


def _on_box(s: FlightScan, lo: np.ndarray, hi: np.ndarray, home: tuple[float, float, float]) -> int:
    """Returns of one scan within 3 cm of the box (odometry pose + home = world; home yaw 0)."""
    x, y, z, yaw = s.pose
    c, si = math.cos(yaw), math.sin(yaw)
    p = s.points @ np.array([[c, si, 0.0], [-si, c, 0.0], [0.0, 0.0, 1.0]]) + np.array([x, y, z]) + np.array(home)
    return int((np.all((p > lo - 0.03) & (p < hi + 0.03), axis=1) & (p[:, 2] > 0.05)).sum())


def test_a_box_only_the_depth_camera_sees_is_found_with_depth_and_missed_without(tmp_path, capsys) -> None:
    """The blind room's box gets no LiDAR return in the whole flight and some 200 depth points;
    ``eval targets`` finds it (where it is) with the depth stream and misses it with ``--no-depth``."""
    s = parse_scenario(blind_room())
    lo, hi = (a[0] for a in object_parts(s.targets[0]))
    seen = {P.SENSOR_LIDAR: 0, P.SENSOR_DEPTH: 0}
    frames = list(fly(s, 0, depth=DepthPointsConfig()))
    for f in frames:
        seen[f.sensor] += _on_box(f, lo, hi, s.uavs[0].home.position)
    assert seen[P.SENSOR_LIDAR] == 0 and seen[P.SENSOR_DEPTH] > 100
    assert [f.seq for f in frames] == list(range(len(frames)))  # one seq space, as on the link
    lidar_only = [f for f in fly(s, 0)]
    assert [f.points.tobytes() for f in frames if f.sensor == P.SENSOR_LIDAR] == [
        f.points.tobytes() for f in lidar_only
    ]
    path = tmp_path / "blind.json"
    path.write_text(json.dumps(blind_room()))
    assert main(["eval", "targets", "--scenario", str(path), "--json"]) == 0
    (r,) = json.loads(capsys.readouterr().out)["scenarios"]
    assert r["sensors"] == ["lidar", "depth"] and r["depth_frames"] > 10
    assert (r["found"], r["kind_right"], r["false_positives"]) == (1, 1, 0) and r["max_error_m"] < 0.1
    assert main(["eval", "targets", "--scenario", str(path), "--no-depth", "--json"]) == 1
    (r,) = json.loads(capsys.readouterr().out)["scenarios"]
    assert r["sensors"] == ["lidar"] and r["depth_frames"] == 0
    assert (r["found"], r["missed"], r["false_positives"]) == (0, 1, 0)
