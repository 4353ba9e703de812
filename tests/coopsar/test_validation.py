"""Semantic validation: the mezzanine floor rule and the narrow-gap warnings."""

from __future__ import annotations

import copy

import pytest

from coopsar.scenario import ScenarioError, parse_scenario
from coopsar.validation import PASSABLE_GAP_MARGIN, passable_clearance, semantic_warnings, validate
from tests.coopsar.mezzanine import SLAB_TOP, mezzanine_data, mezzanine_scenario


def test_nodes_under_a_mezzanine_are_valid_and_nodes_inside_it_are_not() -> None:
    s = mezzanine_scenario()
    assert s.node("UNDER").position[2] < SLAB_TOP
    data = copy.deepcopy(mezzanine_data())
    data["graph"]["nodes"][1]["position"] = [6.0, 3.0, 2.1]  # inside the slab
    with pytest.raises(ScenarioError, match="below the floor") as err:
        parse_scenario(data)
    assert err.value.problems[0][0] == "$.graph.nodes[1].position"


def door_scenario(width: float, explicit_edges: bool = False) -> dict:
    """A wall across a 6 m hall with one door of ``width``, a node on each side of it."""
    half = width / 2.0
    boxes = [
        {"id": "left", "kind": "wall", "min": [3.9, 0.0, 0.0], "max": [4.1, 3.0 - half, 3.0]},
        {"id": "right", "kind": "wall", "min": [3.9, 3.0 + half, 0.0], "max": [4.1, 6.0, 3.0]},
    ]
    data = {
        "name": "door",
        "arena": {"min": [0.0, 0.0, 0.0], "max": [8.0, 6.0, 3.0], "boxes": boxes},
        "uavs": [{"id": "u1", "home": {"position": [1.0, 3.0, 0.0]}}],
        "graph": {
            "nodes": [
                {"id": "A", "position": [1.0, 3.0, 1.0], "kind": "home"},
                {"id": "B", "position": [7.0, 3.0, 1.0], "kind": "task"},
            ]
        },
    }
    if explicit_edges:
        data["graph"]["edges"] = [["A", "B"]]
    return data


@pytest.mark.parametrize("explicit", [False, True])
def test_an_edge_through_a_door_narrower_than_the_measured_one_is_a_warning(explicit: bool) -> None:
    narrowest = 2 * passable_clearance(0.4)
    assert narrowest == pytest.approx(0.8 + PASSABLE_GAP_MARGIN)
    narrow = parse_scenario(door_scenario(narrowest - 0.05, explicit))  # valid: 0.4 m clearance is kept
    report = validate(narrow)
    assert report.ok
    [(path, msg)] = report.warnings
    assert path == ("$.graph.edges[0]" if explicit else "$.graph")
    assert "'A'-'B'" in msg and "deployed flight stack" in msg
    wide = parse_scenario(door_scenario(narrowest + 0.05, explicit))
    assert semantic_warnings(wide) == []


def test_the_cli_prints_the_warning_and_still_accepts_the_file(tmp_path, capsys) -> None:
    import json

    from coopsar.cli.main import main

    f = tmp_path / "door.json"
    f.write_text(json.dumps(door_scenario(0.9)))
    assert main(["scenario", "validate", str(f)]) == 0
    out = capsys.readouterr().out
    assert "valid" in out and "1 warning(s)" in out
    assert "warning: $.graph: edge 'A'-'B' passes 0.450 m" in out
