"""Scenario loading: a file is parsed by pydantic (:mod:`coopsar.schema`), then checked
for semantic errors (:mod:`coopsar.validation`: duplicate ids, nodes in obstacles, edges
through walls, a disconnected graph, delivery points that are not nodes). Loading is
all-or-nothing: any problem raises :class:`ScenarioError` carrying the JSON path of each
offending field; nothing is half-loaded.

The schema's models are re-exported here, so ``from coopsar.scenario import Scenario,
load_scenario`` keeps working; modules below the validator (geometry, graph, validation)
import :mod:`coopsar.schema` instead, which keeps the package free of import cycles.

World frame: right-handed ENU, z up, metres, radians; yaw counter-clockwise from +x.
"""

from __future__ import annotations

import json
from pathlib import Path

from pydantic import ValidationError

from coopsar.schema import (
    SCHEMA_VERSION,
    UAV,
    Arena,
    Box,
    BoxKind,
    Clutter,
    DeliveryMission,
    DeliveryPoint,
    GeoOrigin,
    Graph,
    MappingMission,
    Mission,
    Node,
    NodeKind,
    Pose,
    Scenario,
    ScenarioError,
    Target,
    Vec3,
    json_path,
)
from coopsar.validation import semantic_problems

__all__ = [
    "SCHEMA_VERSION",
    "UAV",
    "Arena",
    "Box",
    "BoxKind",
    "Clutter",
    "DeliveryMission",
    "DeliveryPoint",
    "GeoOrigin",
    "Graph",
    "MappingMission",
    "Mission",
    "Node",
    "NodeKind",
    "Pose",
    "Scenario",
    "ScenarioError",
    "Target",
    "Vec3",
    "dump_scenario",
    "json_path",
    "load_scenario",
    "parse_scenario",
    "shipped_scenario",
]


def parse_scenario(data: object, source: str = "scenario") -> Scenario:
    """Validate ``data`` (decoded JSON) fully and return a :class:`Scenario`.

    Raises:
        ScenarioError: on any structural or semantic problem, with JSON paths.
    """
    try:
        scenario = Scenario.model_validate(data)
    except ValidationError as exc:
        problems = [(json_path(e["loc"]), e["msg"]) for e in exc.errors(include_url=False, include_context=False)]
        raise ScenarioError(problems, source) from None
    problems = semantic_problems(scenario)
    if problems:
        raise ScenarioError(problems, source)
    return scenario


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario JSON file.

    Raises:
        ScenarioError: when the file is missing, not JSON, or invalid.
    """
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ScenarioError([("$", f"cannot read file: {exc.strerror}")], str(p)) from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ScenarioError(
            [("$", f"invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}")], str(p)
        ) from None
    return parse_scenario(data, str(p))


def dump_scenario(scenario: Scenario, path: str | Path) -> None:
    """Write a scenario as indented JSON (validated again first, so nothing bad is saved)."""
    data = scenario.model_dump(mode="json", exclude_none=True)
    parse_scenario(data, str(path))
    Path(path).write_text(json.dumps(data, indent=2) + "\n")


def shipped_scenario(name: str) -> Path:
    """Path of a scenario shipped in ``scenarios/`` (``"sapience"`` -> sapience.json)."""
    root = Path(__file__).resolve().parent.parent / "scenarios"
    p = Path(name)
    if p.suffix == ".json" and p.exists():
        return p
    return root / f"{name.removesuffix('.json')}.json"
