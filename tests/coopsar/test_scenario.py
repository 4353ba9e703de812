"""Scenario loading: every refusal case names the JSON path of the offending field."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

import pytest

from coopsar.scenario import ScenarioError, dump_scenario, load_scenario, parse_scenario, shipped_scenario

BASE = json.loads(shipped_scenario("sapience").read_text())


def refused(data: dict) -> list[tuple[str, str]]:
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data)
    return info.value.problems


def mutate(fn) -> dict:
    data = copy.deepcopy(BASE)
    fn(data)
    return data


def node_index(data: dict, node_id: str) -> int:
    return next(i for i, n in enumerate(data["graph"]["nodes"]) if n["id"] == node_id)


def test_shipped_scenarios_load() -> None:
    for name in ("sapience", "demo"):
        s = load_scenario(shipped_scenario(name))
        assert s.name == name
        assert s.missions


def test_duplicate_node_id_refused() -> None:
    def dup(d):
        d["graph"]["nodes"][3]["id"] = d["graph"]["nodes"][2]["id"]

    assert refused(mutate(dup)) == [("$.graph.nodes[3].id", "duplicate id 'T1'")]


def test_duplicate_uav_id_refused() -> None:
    problems = refused(mutate(lambda d: d["uavs"][1].update(id="uav1")))
    assert problems[0][0] == "$.uavs[1].id"


def test_node_inside_obstacle_refused() -> None:
    i = node_index(BASE, "T7")

    def move(d):
        d["graph"]["nodes"][i]["position"] = [3.3, 3.2, 1.0]  # inside the free-standing wall

    [(path, msg)] = refused(mutate(move))
    assert path == f"$.graph.nodes[{i}].position"
    assert "inside an obstacle" in msg


def test_node_below_floor_refused() -> None:
    i = node_index(BASE, "T12")  # on the raised floor (top at z = 1.0)
    [(path, msg)] = refused(mutate(lambda d: d["graph"]["nodes"][i].update(position=[9.0, 4.3, 0.5])))
    assert path == f"$.graph.nodes[{i}].position"
    assert "below the floor" in msg


def test_node_too_close_to_wall_refused() -> None:
    i = node_index(BASE, "T1")
    [(path, msg)] = refused(mutate(lambda d: d["graph"]["nodes"][i].update(position=[2.6, -0.8, 1.0])))
    assert path == f"$.graph.nodes[{i}].position"
    assert "within clearance" in msg


def test_edge_through_wall_refused() -> None:
    def edges(d):
        d["graph"]["edges"] = [["T7", "T10"], ["T1", "T2"]]  # T7-T10 crosses the inner wall

    problems = refused(mutate(edges))
    assert problems[0][0] == "$.graph.edges[0]"
    assert "'T7'-'T10'" in problems[0][1]


def test_edge_to_unknown_node_refused() -> None:
    problems = refused(mutate(lambda d: d["graph"].update(edges=[["T1", "nowhere"]])))
    assert problems == [("$.graph.edges[0][1]", "unknown node 'nowhere'")]


def test_disconnected_graph_refused(sapience) -> None:
    from coopsar.graph import WaypointGraph

    edges = [[e.a, e.b] for e in WaypointGraph(sapience).edges if "T4" not in (e.a, e.b)]
    problems = refused(mutate(lambda d: d["graph"].update(edges=edges)))
    assert problems == [("$.graph", "graph is disconnected: T4 cannot reach 'D1'")]


def test_delivery_point_not_a_node_refused() -> None:
    problems = refused(mutate(lambda d: d["missions"][1]["points"][0].update(node="M9")))
    assert problems == [("$.missions[1].points[0].node", "delivery point 'M9' is not a graph node")]


def test_delivery_point_wrong_kind_refused() -> None:
    problems = refused(mutate(lambda d: d["missions"][1]["points"][0].update(node="T1")))
    assert problems[0][0] == "$.missions[1].points[0].node"


def test_type_errors_carry_paths() -> None:
    problems = refused(mutate(lambda d: d["uavs"][0].update(radius="big")))
    assert problems[0][0] == "$.uavs[0].radius"
    problems = refused(mutate(lambda d: d["graph"]["nodes"][0].update(kind="kitchen")))
    assert problems[0][0] == "$.graph.nodes[0].kind"


def test_bad_box_refused() -> None:
    problems = refused(mutate(lambda d: d["arena"]["boxes"][0].update(max=[0.0, 0.0, 0.0])))
    assert problems[0][0] == "$.arena.boxes[0]"


def test_unknown_field_refused() -> None:
    problems = refused(mutate(lambda d: d.update(colour="red")))
    assert problems[0][0] == "$.colour"


def test_sync_exceeding_total_refused() -> None:
    problems = refused(mutate(lambda d: d["missions"][1].update(synchronised_final=9)))
    assert problems[0][0] == "$.missions[1].delivery"


def test_invalid_json_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text('{"name": ')
    with pytest.raises(ScenarioError) as info:
        load_scenario(bad)
    assert "invalid JSON at line 1" in str(info.value)


def test_dump_roundtrip(tmp_path: Path, sapience) -> None:
    out = tmp_path / "copy.json"
    dump_scenario(sapience, out)
    assert load_scenario(out) == sapience


def test_sapience_matches_paper(sapience) -> None:
    homes = {u.id: u.home.position for u in sapience.uavs}
    assert homes["uav1"] == (0.0, 0.0, 0.0)
    assert homes["uav2"] == pytest.approx((10.5, 3.2, 1.0))
    delivery = sapience.mission("delivery")
    assert delivery.total == 8 and delivery.synchronised_final == 2
    assert sorted({p.landing_height for p in delivery.points}) == [0.2, 1.2]
    walls = [b for b in sapience.arena.boxes if b.kind == "wall"]
    assert all(b.max[2] == 2.4 for b in walls)
    platform = next(b for b in sapience.arena.boxes if b.kind == "platform")
    dims = sorted([platform.max[0] - platform.min[0], platform.max[1] - platform.min[1]])
    assert dims == pytest.approx([3.6, 4.8]) and platform.max[2] == 1.0


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "coopsar", *args], capture_output=True, text=True, timeout=60)


def test_cli_validate_and_show(tmp_path: Path) -> None:
    ok = run_cli("scenario", "validate", str(shipped_scenario("sapience")))
    assert ok.returncode == 0 and "valid" in ok.stdout
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(mutate(lambda d: d["missions"][1]["points"][0].update(node="M9"))))
    out = run_cli("scenario", "validate", str(bad))
    assert out.returncode == 1
    assert "$.missions[1].points[0].node" in out.stderr
    show = run_cli("scenario", "show", "sapience")
    assert "8 deliveries" in show.stdout and "uav2" in show.stdout


def test_cli_schema_and_generate(tmp_path: Path) -> None:
    schema = json.loads(run_cli("scenario", "schema").stdout)
    assert "arena" in schema["properties"]
    out = tmp_path / "gen.json"
    r = run_cli("scenario", "generate", "--seed", "3", "--tasks", "12", "-o", str(out))
    assert r.returncode == 0
    s = load_scenario(out)
    assert len(s.task_ids()) == 12
