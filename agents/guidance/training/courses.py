"""Guidance courses: a scenario plus goal sequences the UAV flies in order.

A course file (``scenarios/courses/*.json``) holds a full, validated scenario (its arena is
the geometry flown; its waypoint graph holds the goals as nodes) and one or more *paths*:
a start pose and the ordered goal node ids. Consecutive goals are joined by explicit graph
edges, so scenario validation proves each leg is line-of-sight with the UAV's clearance.

* ``training``: two paths alternated during training (path A: a narrow corridor, a barrier
  to go over, a hanging barrier to go under; path B: a wall to circumnavigate, an elevated
  section to ascend and leave).
* ``validation``: the SAPIENCE building (``scenarios/sapience.json`` geometry), 16 goals
  from the raised platform, out of the room with a 1 m drop, a 180-degree turn round the
  corridor wall's end, the corridor with its debris and a dead-end turn-back.
* ``generated:SEED``: a procedural hall (:func:`coopsar.generate.generate_scenario`) whose
  goals follow graph shortest paths between random nodes, for generalisation.
* any scenario (:func:`scenario_course`, ``coopsar eval guidance --scenario``): a walk over
  its graph the same way (:func:`walk_course`), so every leg is one graph edge.

A course is flown leg by leg (:class:`Leg`): each leg starts where the previous one ended.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from coopsar.generate import GeneratorConfig, generate_scenario
from coopsar.graph import WaypointGraph
from coopsar.scenario import Pose, Scenario, ScenarioError, parse_scenario

COURSES_DIR = Path(__file__).resolve().parents[3] / "scenarios" / "courses"


class CoursePath(BaseModel):
    """One goal sequence: start pose and goal node ids in order."""

    model_config = ConfigDict(extra="forbid")
    name: str
    start: Pose
    goals: list[str] = Field(min_length=1)


class CourseFile(BaseModel):
    """The JSON file of a course."""

    model_config = ConfigDict(extra="forbid")
    name: str
    description: str = ""
    goal_radius: float = Field(0.3, gt=0.0, description="A goal is reached within this 3-D distance, metres.")
    leg_time_s: float = Field(40.0, gt=0.0, description="Time-out of one leg, seconds.")
    scenario: dict
    paths: list[CoursePath] = Field(min_length=1)

    @model_validator(mode="after")
    def _unique(self) -> CourseFile:
        names = [p.name for p in self.paths]
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate path names: {names}")
        return self


@dataclass(frozen=True)
class Leg:
    """One start -> goal flight (positions in world ENU metres)."""

    start: tuple[float, float, float]
    start_yaw: float
    goal: tuple[float, float, float]
    path: str
    index: int


@dataclass(frozen=True)
class Course:
    """A loaded course: the scenario, its paths as leg lists, and the flight limits."""

    name: str
    scenario: Scenario
    paths: dict[str, list[Leg]]
    goal_radius: float
    leg_time_s: float

    @property
    def n_goals(self) -> int:
        return sum(len(v) for v in self.paths.values())

    def legs(self) -> list[Leg]:
        return [leg for legs in self.paths.values() for leg in legs]


def _legs(scenario: Scenario, path: CoursePath) -> list[Leg]:
    try:
        goals = [tuple(float(c) for c in scenario.node(g).position) for g in path.goals]
    except KeyError as e:
        raise ScenarioError([(f"$.paths[{path.name}].goals", f"unknown node {e}")]) from None
    starts = [tuple(float(c) for c in path.start.position), *goals[:-1]]
    legs = []
    yaw = float(path.start.yaw)
    for i, (s, g) in enumerate(zip(starts, goals, strict=True)):
        legs.append(Leg(s, yaw, g, path.name, i))
        yaw = math.atan2(g[1] - s[1], g[0] - s[0]) if (g[0], g[1]) != (s[0], s[1]) else yaw
    return legs


def parse_course(data: dict, source: str = "<course>") -> Course:
    """Validate a course dict (schema, embedded scenario, goal ids, leg edges).

    Raises:
        ScenarioError: naming the bad field.
    """
    try:
        cf = CourseFile.model_validate(data)
    except ValidationError as e:
        problems = [("$." + ".".join(map(str, err["loc"])), err["msg"]) for err in e.errors(include_url=False)]
        raise ScenarioError(problems, source) from None
    scenario = parse_scenario(cf.scenario, f"{source}: scenario")
    paths = {p.name: _legs(scenario, p) for p in cf.paths}
    return Course(cf.name, scenario, paths, cf.goal_radius, cf.leg_time_s)


def load_course(name_or_path: str | Path) -> Course:
    """Load ``training``, ``validation``, ``generated:SEED`` or a course JSON path.

    Raises:
        FileNotFoundError: for an unknown name or missing file.
        ScenarioError: for an invalid file.
    """
    s = str(name_or_path)
    if s.startswith("generated:"):
        try:
            seed = int(s.split(":", 1)[1])
        except ValueError:
            raise ValueError(f"generated course needs an integer seed, got {s!r}") from None
        return generated_course(seed)
    p = Path(s)
    if not p.suffix:
        p = COURSES_DIR / f"{s}.json"
    if not p.is_file():
        known = sorted(f.stem for f in COURSES_DIR.glob("*.json"))
        raise FileNotFoundError(f"course {s!r} not found (shipped: {known}, or generated:SEED, or a path)")
    data = _read_json(p)
    if _looks_like_scenario(data):
        raise ValueError(
            f"{p} is a scenario file, not a course (it has 'arena' and 'graph' but no 'paths'): "
            "fly it with --scenario, which walks its graph"
        )
    return parse_course(data, str(p))


def _read_json(p: Path) -> dict:
    try:
        data = json.loads(p.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{p} is not JSON: {exc.msg} at line {exc.lineno}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{p} holds a JSON {type(data).__name__}, not an object")
    return data


def _looks_like_scenario(data: dict) -> bool:
    return "paths" not in data and "arena" in data and "graph" in data


def scenario_course(name_or_path: str, seed: int = 0, n_goals: int = 12) -> Course:
    """A course over any scenario: a scenario JSON path, a shipped name or ``FAMILY:SEED``.

    ``FAMILY:SEED`` is a generated building (:func:`coopsar.families.generate_building`).
    The goals are a walk over the scenario's graph (:func:`walk_course`).

    Raises:
        FileNotFoundError: for a missing file or unknown shipped name.
        ValueError: for a course file given as a scenario, or an unknown family.
        ScenarioError: for an invalid scenario.
    """
    from coopsar.families import FAMILIES, generate_building
    from coopsar.scenario import shipped_scenario

    family, _, tail = name_or_path.partition(":")
    if tail and family in FAMILIES:
        try:
            building_seed = int(tail)
        except ValueError:
            raise ValueError(f"a generated building is FAMILY:SEED, integer seed; got {name_or_path!r}") from None
        scenario = generate_building(family, building_seed).scenario
        return walk_course(scenario, name_or_path, seed, n_goals)
    p = shipped_scenario(name_or_path)
    if not p.is_file():
        raise FileNotFoundError(
            f"scenario {name_or_path!r} not found (a JSON path, a shipped scenario, or FAMILY:SEED with FAMILY one of "
            f"{', '.join(FAMILIES)})"
        )
    data = _read_json(p)
    if "paths" in data and "scenario" in data:
        raise ValueError(f"{p} is a guidance course file, not a scenario (it has 'paths' and 'scenario'): use --course")
    return walk_course(parse_scenario(data, str(p)), p.stem, seed, n_goals)


def walk_course(scenario: Scenario, name: str, seed: int, n_goals: int = 12) -> Course:
    """Goals along graph shortest paths between random nodes, from the first UAV's home node.

    Every leg is a graph edge, hence line-of-sight with the UAV's clearance (or an explicit
    edge the scenario's validation checked).
    """
    graph = WaypointGraph(scenario)
    rng = np.random.default_rng(seed)
    ids = [n.id for n in scenario.graph.nodes]
    if len(ids) < 2:
        raise ValueError(f"scenario {name!r} has {len(ids)} graph node(s); a walk needs two")
    first = scenario.uavs[0].home_node or ids[0]
    cur = first
    seq: list[str] = []
    while len(seq) < n_goals:
        nxt = ids[int(rng.integers(len(ids)))]
        if nxt == cur:
            continue
        hop = graph.path(cur, nxt)[1:]
        seq.extend(hop)
        cur = nxt
    seq = seq[:n_goals]
    home = scenario.node(first).position
    start = CoursePath(name="walk", start=Pose(position=home, yaw=float(rng.uniform(-math.pi, math.pi))), goals=seq)
    return Course(name, scenario, {"walk": _legs(scenario, start)}, 0.3, 40.0)


def generated_course(seed: int, n_goals: int = 12) -> Course:
    """A procedural hall with a platform; goals follow graph shortest paths between random nodes.

    Every leg is a graph edge, hence line-of-sight with the UAV's clearance.
    """
    cfg = GeneratorConfig(n_uavs=1, n_tasks=10, n_waypoints=4, n_walls=2, n_obstacles=3, platform=seed % 2 == 0)
    walk = walk_course(generate_scenario(seed, cfg), f"generated:{seed}", seed, n_goals)
    return Course(walk.name, walk.scenario, {"generated": walk.paths["walk"]}, walk.goal_radius, walk.leg_time_s)
