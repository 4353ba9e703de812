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

COURSES_DIR = Path(__file__).resolve().parents[2] / "scenarios" / "courses"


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
    return parse_course(json.loads(p.read_text()), str(p))


def generated_course(seed: int, n_goals: int = 12) -> Course:
    """A procedural hall with a platform; goals follow graph shortest paths between random nodes.

    Every leg is a graph edge, hence line-of-sight with the UAV's clearance.
    """
    cfg = GeneratorConfig(n_uavs=1, n_tasks=10, n_waypoints=4, n_walls=2, n_obstacles=3, platform=seed % 2 == 0)
    scenario = generate_scenario(seed, cfg)
    graph = WaypointGraph(scenario)
    rng = np.random.default_rng(seed)
    ids = [n.id for n in scenario.graph.nodes]
    cur = scenario.uavs[0].home_node or ids[0]
    seq: list[str] = []
    while len(seq) < n_goals:
        nxt = ids[int(rng.integers(len(ids)))]
        if nxt == cur:
            continue
        hop = graph.path(cur, nxt)[1:]
        seq.extend(hop)
        cur = nxt
    seq = seq[:n_goals]
    home = scenario.node(scenario.uavs[0].home_node or ids[0]).position
    start = CoursePath(
        name="generated", start=Pose(position=home, yaw=float(rng.uniform(-math.pi, math.pi))), goals=seq
    )
    return Course(f"generated:{seed}", scenario, {"generated": _legs(scenario, start)}, 0.3, 40.0)
