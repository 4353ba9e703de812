"""Graph edits are validated like a loaded scenario file."""

from __future__ import annotations

import json

import pytest

from coopsar.graph import WaypointGraph
from coopsar.scenario import Scenario, load_scenario
from web.scene.editor import GraphEditor
from web.scene.edits import (
    AddNode,
    Connect,
    DeleteNode,
    Disconnect,
    EditRefused,
    MoveNode,
    SetKind,
    apply_edit,
    edit_from_dict,
    new_node_id,
    safe_scenario_name,
)


def test_add_node_in_free_space_gets_fresh_id_and_line_of_sight_edges(sapience: Scenario) -> None:
    result = apply_edit(sapience, AddNode((1.2, 1.0, 1.0), "waypoint"))
    assert result.node_id == "W3"
    graph = WaypointGraph(result.scenario)
    assert graph.has_edge("W3", "W1")
    assert result.scenario.node("W3").position == (1.2, 1.0, 1.0)


def test_add_node_inside_wall_is_refused_with_reason(sapience: Scenario) -> None:
    with pytest.raises(EditRefused, match="inside an obstacle"):
        apply_edit(sapience, AddNode((3.3, 3.2, 1.0)))


def test_edge_through_wall_is_refused(sapience: Scenario) -> None:
    # T9 (5.15, 2.25) and T2 (5.6, 0.15) lie on either side of the corridor wall (y 1.3..1.4).
    with pytest.raises(EditRefused, match=r"passes within 0\.40 m of a wall"):
        apply_edit(sapience, Connect("T9", "T2"))


def test_connect_then_disconnect_materialises_explicit_edges(sapience: Scenario) -> None:
    implicit = {frozenset((e.a, e.b)) for e in WaypointGraph(sapience).edges}
    pair = next(iter(implicit))
    a, b = sorted(pair)
    with pytest.raises(EditRefused, match="already connected"):
        apply_edit(sapience, Connect(a, b))
    result = apply_edit(sapience, Disconnect("T1", "T2"))
    assert result.scenario.graph.edges is not None
    assert not WaypointGraph(result.scenario).has_edge("T1", "T2")
    back = apply_edit(result.scenario, Connect("T1", "T2"))
    assert WaypointGraph(back.scenario).has_edge("T1", "T2")


def test_move_delete_and_kind_changes(sapience: Scenario) -> None:
    moved = apply_edit(sapience, MoveNode("T1", (2.8, 0.2, 1.1))).scenario
    assert moved.node("T1").position == (2.8, 0.2, 1.1)
    with pytest.raises(EditRefused, match="below the floor"):
        apply_edit(sapience, MoveNode("T11", (7.3, 3.6, 0.5)))
    with pytest.raises(EditRefused, match="unknown node"):
        apply_edit(sapience, DeleteNode("T1"))  # the mapping mission lists T1
    with pytest.raises(EditRefused, match="not a delivery node"):
        apply_edit(sapience, SetKind("D1", "task"))
    added = apply_edit(sapience, AddNode((1.2, 1.0, 1.0))).scenario
    assert "W3" not in {n.id for n in apply_edit(added, DeleteNode("W3")).scenario.graph.nodes}
    assert apply_edit(added, SetKind("W3", "task")).scenario.node("W3").kind == "task"


def test_edit_from_dict_rejects_bad_input() -> None:
    assert edit_from_dict({"op": "move_node", "node_id": "T1", "position": [1, 2, 3]}) == MoveNode(
        "T1", (1.0, 2.0, 3.0)
    )
    with pytest.raises(EditRefused, match="unknown edit op"):
        edit_from_dict({"op": "explode"})
    with pytest.raises(EditRefused, match="three numbers"):
        edit_from_dict({"op": "move_node", "node_id": "T1", "position": [1, "x", 3]})
    with pytest.raises(EditRefused, match="bad fields"):
        edit_from_dict({"op": "delete_node"})
    with pytest.raises(EditRefused, match="unknown node kind"):
        edit_from_dict({"op": "set_kind", "node_id": "T1", "kind": "lava"})


def test_ids_and_file_names(sapience: Scenario) -> None:
    assert new_node_id(sapience, "task") == "T14"
    assert new_node_id(sapience, "delivery") == "D4"
    assert safe_scenario_name("my-edit") == "my-edit.json"
    for bad in ("../x", "a/b", ".hidden", ""):
        with pytest.raises(EditRefused):
            safe_scenario_name(bad)


def test_editor_saves_guard_refuses_and_undoes(sapience: Scenario, tmp_path) -> None:
    path = tmp_path / "s.json"
    path.write_text(json.dumps(sapience.model_dump(mode="json", exclude_none=True)))
    seen = []
    ed = GraphEditor(
        load_scenario(path), path, guard=lambda s, e: "T3 is being flown" if getattr(e, "node_id", "") == "T3" else None
    )
    ed.on_edit(seen.append)
    with pytest.raises(EditRefused, match="being flown"):
        ed.apply(MoveNode("T3", (8.5, 0.15, 1.0)))
    ed.apply(AddNode((1.2, 1.0, 1.0)))
    ed.apply(MoveNode("W3", (1.3, 0.9, 1.0)))
    assert len(seen) == 2
    ed.save()
    assert load_scenario(path).node("W3").position == (1.3, 0.9, 1.0)
    with pytest.raises(EditRefused, match="bad file name"):
        ed.save("edited copy")
    copy = ed.save("edited")
    assert copy == tmp_path / "edited.json" and load_scenario(copy).node("W3")
    ed.undo()
    assert ed.scenario.node("W3").position == (1.2, 1.0, 1.0)
