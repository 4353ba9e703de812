"""The scenario and its waypoint graph: read, edit (validated like a file load), save, switch."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException

from coopsar.scenario import ScenarioError
from web.auth import Operator, Viewer
from web.errors import Refused
from web.routes.deps import ERRORS, RuntimeDep
from web.runtime import Runtime
from web.scene.edits import EditRefused, edit_from_dict
from web.schemas import (
    EdgeIn,
    EditIn,
    EditOut,
    ErrorOut,
    GraphEdge,
    GraphNode,
    GraphOut,
    LoadIn,
    NodeIn,
    NodePatch,
    SaveIn,
    SaveOut,
    ScenarioFile,
    ScenarioOut,
)

router = APIRouter(prefix="/api", tags=["scenario"], responses=ERRORS)
REFUSED = {422: {"model": ErrorOut, "description": "Edit refused (the reason says why)"}}


def graph_out(rt: Runtime) -> GraphOut:
    g = rt.graph
    return GraphOut(
        nodes=[GraphNode(id=n.id, kind=n.kind, position=n.position) for n in rt.scenario.graph.nodes],
        edges=[GraphEdge(a=e.a, b=e.b, length=round(e.length, 4)) for e in g.edges],
        explicit_edges=rt.scenario.graph.edges is not None,
        clearance=g.clearance,
    )


def _refused(exc: EditRefused) -> Refused:
    return Refused(422, exc.reason, exc.problems)


def _apply(rt: Runtime, data: dict) -> EditOut:
    try:
        result = rt.edit(edit_from_dict({k: v for k, v in data.items() if v is not None}))
    except EditRefused as exc:
        raise _refused(exc) from None
    return EditOut(summary=result.summary, node_id=result.node_id, graph=graph_out(rt))


@router.get("/scenarios", response_model=list[ScenarioFile])
async def list_scenarios(rt: RuntimeDep, _: Viewer) -> list[ScenarioFile]:
    """Scenario files beside the current one."""
    return [ScenarioFile(**f) for f in rt.scenario_files()]


@router.get("/scenario", response_model=ScenarioOut)
async def get_scenario(rt: RuntimeDep, _: Viewer) -> ScenarioOut:
    """The current scenario, with unsaved edits."""
    return ScenarioOut(
        path=str(rt.scenario_path),
        dirty=rt.editor.dirty,
        scenario=rt.scenario.model_dump(mode="json", exclude_none=True),
    )


@router.get("/scenario/graph", response_model=GraphOut)
async def get_graph(rt: RuntimeDep, _: Viewer) -> GraphOut:
    """Nodes and the edges the planner uses."""
    return graph_out(rt)


@router.post("/scenario/edits", response_model=EditOut, responses=REFUSED)
async def post_edit(body: EditIn, rt: RuntimeDep, _: Operator) -> EditOut:
    """Apply one edit in the editor's form (``{"op": "connect", "a": "T1", "b": "T2"}``)."""
    return _apply(rt, body.model_dump())


@router.post("/scenario/nodes", response_model=EditOut, status_code=201, responses=REFUSED)
async def add_node(body: NodeIn, rt: RuntimeDep, _: Operator) -> EditOut:
    """Add a node (refused inside obstacles, outside the arena or too close to walls)."""
    return _apply(rt, {"op": "add_node", "position": list(body.position), "kind": body.kind, "node_id": body.id})


@router.patch("/scenario/nodes/{node_id}", response_model=EditOut, responses=REFUSED)
async def patch_node(node_id: str, body: NodePatch, rt: RuntimeDep, _: Operator) -> EditOut:
    """Move a node and/or change its kind."""
    if body.position is None and body.kind is None:
        raise HTTPException(422, "give a position and/or a kind")
    out = None
    if body.position is not None:
        out = _apply(rt, {"op": "move_node", "node_id": node_id, "position": list(body.position)})
    if body.kind is not None:
        out = _apply(rt, {"op": "set_kind", "node_id": node_id, "kind": body.kind})
    assert out is not None
    return out


@router.delete("/scenario/nodes/{node_id}", response_model=EditOut, responses=REFUSED)
async def delete_node(node_id: str, rt: RuntimeDep, _: Operator) -> EditOut:
    """Delete a node and its edges (refused when a mission or the graph needs it)."""
    return _apply(rt, {"op": "delete_node", "node_id": node_id})


@router.post("/scenario/edges", response_model=EditOut, status_code=201, responses=REFUSED)
async def add_edge(body: EdgeIn, rt: RuntimeDep, _: Operator) -> EditOut:
    """Add an explicit edge (refused through walls or obstacles, with the reason)."""
    return _apply(rt, {"op": "connect", "a": body.a, "b": body.b})


@router.delete("/scenario/edges/{a}/{b}", response_model=EditOut, responses=REFUSED)
async def delete_edge(a: str, b: str, rt: RuntimeDep, _: Operator) -> EditOut:
    """Remove an edge (refused when it would disconnect the graph)."""
    return _apply(rt, {"op": "disconnect", "a": a, "b": b})


@router.post("/scenario/undo", response_model=EditOut, responses=REFUSED)
async def undo(rt: RuntimeDep, _: Operator) -> EditOut:
    """Undo the last accepted edit."""
    try:
        rt.editor.undo()
    except EditRefused as exc:
        raise _refused(exc) from None
    return EditOut(summary="undo", node_id=None, graph=graph_out(rt))


@router.post("/scenario/save", response_model=SaveOut, responses=REFUSED)
async def save(body: SaveIn, rt: RuntimeDep, _: Operator) -> SaveOut:
    """Write the scenario to its file, or to a new file beside it."""
    try:
        return SaveOut(path=str(rt.save_scenario(body.name)))
    except EditRefused as exc:
        raise _refused(exc) from None


@router.post("/scenario/load", response_model=ScenarioOut, responses={404: {}, 409: {}, **REFUSED})
async def load(body: LoadIn, rt: RuntimeDep, _: Operator) -> ScenarioOut:
    """Switch to another scenario file (not while a mission is live)."""
    try:
        rt.load_scenario_file(body.name)
    except ScenarioError as exc:
        raise Refused(422, str(exc).splitlines()[0], exc.problems) from None
    return await get_scenario(rt, "operator")
