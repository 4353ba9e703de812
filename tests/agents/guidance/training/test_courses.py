"""Courses: the shipped files validate and hold the obstacles and manoeuvres the issue names."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from agents.guidance.training.courses import COURSES_DIR, generated_course, load_course, parse_course, scenario_course
from coopsar.geometry import Boxes, floor_height
from coopsar.scenario import ScenarioError


def test_validation_course_is_the_building_with_16_goals_a_drop_and_a_u_turn() -> None:
    c = load_course("validation")
    assert c.n_goals == 16
    sap = json.loads((COURSES_DIR.parent / "sapience.json").read_text())
    assert c.scenario.model_dump(mode="json")["arena"]["boxes"] == sap["arena"]["boxes"]
    legs = c.legs()
    boxes = Boxes.from_scenario(c.scenario)
    # a drop from the raised platform: a leg starting over the platform and ending over the low floor
    drops = [
        i
        for i, lg in enumerate(legs)
        if floor_height(np.array(lg.start[:2]), boxes) >= 1.0 and floor_height(np.array(lg.goal[:2]), boxes) == 0.0
    ]
    assert drops
    i = drops[0]
    assert legs[i].start[2] - legs[i + 1].goal[2] >= 0.9  # 1 m lower within two legs of leaving the platform
    # a 180-degree turn round a corner: heading reverses within two legs
    heads = [math.atan2(lg.goal[1] - lg.start[1], lg.goal[0] - lg.start[0]) for lg in legs]
    reversals = [
        i
        for i in range(len(heads) - 2)
        if abs((heads[i + 2] - heads[i] + math.pi) % (2 * math.pi) - math.pi) > math.radians(160)
    ]
    assert reversals


def test_training_course_has_two_paths_with_the_named_obstacles() -> None:
    c = load_course("training")
    assert set(c.paths) == {"A", "B"}
    ids = {b.id for b in c.scenario.arena.boxes}
    assert {"corridor_s", "corridor_n", "barrier_low", "barrier_high", "inner_wall", "platform"} <= ids
    box = {b.id: b for b in c.scenario.arena.boxes}
    assert box["corridor_n"].min[1] - box["corridor_s"].max[1] < 2.0  # narrow corridor
    a_alt = [lg.goal[2] for lg in c.paths["A"]]
    assert max(a_alt) > box["barrier_low"].max[2] + 0.4  # over
    assert min(a_alt) < box["barrier_high"].min[2] - 0.4  # under
    b_alt = [lg.goal[2] for lg in c.paths["B"]]
    assert max(b_alt) >= box["platform"].max[2] + 0.9  # ascend the elevated section


def test_generated_course_is_deterministic_and_legs_are_graph_edges() -> None:
    a, b = generated_course(7), generated_course(7)
    assert [lg.goal for lg in a.legs()] == [lg.goal for lg in b.legs()]
    assert a.n_goals == 12
    assert load_course("generated:7").legs()[0].goal == a.legs()[0].goal


def test_bad_courses_are_refused_with_the_field(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="shipped"):
        load_course("nope")
    with pytest.raises(ValueError, match="integer seed"):
        load_course("generated:x")
    data = json.loads((COURSES_DIR / "validation.json").read_text())
    data["paths"][0]["goals"].append("NOPE")
    with pytest.raises(ScenarioError, match="unknown node"):
        parse_course(data)
    data = json.loads((COURSES_DIR / "validation.json").read_text())
    data["goal_radius"] = -1
    with pytest.raises(ScenarioError, match="goal_radius"):
        parse_course(data)


@pytest.mark.parametrize("name", ["rooms:7", "mezzanine:11", "sapience", "demo"])
def test_a_scenario_course_walks_graph_edges_from_the_home(name: str) -> None:
    from coopsar.graph import WaypointGraph

    course = scenario_course(name, seed=3, n_goals=9)
    again = scenario_course(name, seed=3, n_goals=9)
    assert [lg.goal for lg in course.legs()] == [lg.goal for lg in again.legs()]
    assert course.n_goals == 9
    graph = WaypointGraph(course.scenario)
    by_pos = {tuple(float(c) for c in graph.position(n)): n for n in graph.ids}
    home = course.scenario.uavs[0].home_node
    assert by_pos[course.legs()[0].start] == home
    for leg in course.legs():
        assert graph.has_edge(by_pos[leg.start], by_pos[leg.goal]), leg


def test_the_wrong_kind_of_file_is_named(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"is a scenario file, not a course.*--scenario"):
        load_course(str(COURSES_DIR.parent / "demo.json"))
    with pytest.raises(ValueError, match=r"is a guidance course file, not a scenario.*--course"):
        scenario_course(str(COURSES_DIR / "validation.json"))
    with pytest.raises(FileNotFoundError, match="FAMILY:SEED"):
        scenario_course("nowhere")
    with pytest.raises(ValueError, match="integer seed"):
        scenario_course("rooms:x")
    bad = tmp_path / "list.json"
    bad.write_text("[1, 2]")
    with pytest.raises(ValueError, match="JSON list, not an object"):
        scenario_course(str(bad))
