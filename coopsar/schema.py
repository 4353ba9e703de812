"""Scenario schema: arena, UAVs, waypoint graph, missions and targets (pydantic models).

A scenario file is the data a user edits (JSON under ``scenarios/``). These models are the
one definition every side imports (sim, agents, gcs, web), so this module depends only on
pydantic. They check types and per-field rules; the semantic checks (duplicate ids, nodes
in obstacles, edges through walls, a disconnected graph) need the geometry and the graph,
which import this module, so they live in :mod:`coopsar.validation`, and
:mod:`coopsar.scenario` loads a file through both. Any problem raises
:class:`ScenarioError` carrying the JSON path of each offending field.

World frame: right-handed ENU, z up, metres, radians; yaw counter-clockwise from +x.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

Vec3 = tuple[float, float, float]
NodeKind = Literal["task", "waypoint", "home", "delivery"]
BoxKind = Literal["wall", "obstacle", "platform"]

SCHEMA_VERSION = 1


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=False)


class Box(_Model):
    """An axis-aligned solid box: a wall, an obstacle, or a raised floor (platform).

    A platform is solid like any box; its top face is also a floor that UAVs land and
    take off on, so :func:`coopsar.geometry.floor_height` reports it.
    """

    id: str
    kind: BoxKind = "wall"
    min: Vec3
    max: Vec3

    @model_validator(mode="after")
    def _ordered(self) -> Box:
        for axis, (lo, hi) in enumerate(zip(self.min, self.max, strict=True)):
            if not hi > lo:
                raise ValueError(f"max[{axis}]={hi} must exceed min[{axis}]={lo}")
        return self


class Arena(_Model):
    """Flyable bounds and the solid geometry inside them."""

    min: Vec3
    max: Vec3
    boxes: list[Box] = Field(default_factory=list)

    @model_validator(mode="after")
    def _ordered(self) -> Arena:
        for axis, (lo, hi) in enumerate(zip(self.min, self.max, strict=True)):
            if not hi > lo:
                raise ValueError(f"max[{axis}]={hi} must exceed min[{axis}]={lo}")
        return self


class Pose(_Model):
    """A position and a heading (yaw, radians, CCW from +x)."""

    position: Vec3
    yaw: float = 0.0


class UAV(_Model):
    """One airframe of the team."""

    id: str
    home: Pose
    radius: float = Field(0.4, gt=0.0, le=2.0, description="Collision radius in metres.")
    cruise_speed: float = Field(0.6, gt=0.0, le=5.0, description="Planning speed, m/s.")
    home_node: str | None = Field(None, description="Graph node above the take-off pose; default: nearest home node.")


class Node(_Model):
    """A waypoint-graph node: a point the UAVs fly through or to."""

    id: str
    position: Vec3
    kind: NodeKind = "waypoint"


class Graph(_Model):
    """The waypoint graph. Without explicit edges, edges are all line-of-sight pairs."""

    nodes: list[Node]
    edges: list[tuple[str, str]] | None = None
    clearance: float | None = Field(
        None, gt=0.0, description="Edge clearance in metres; default: the largest UAV radius."
    )


class MappingMission(_Model):
    """Cover the listed task nodes cooperatively, then go home (or to ``final_nodes``)."""

    type: Literal["mapping"] = "mapping"
    id: str
    tasks: list[str] | None = Field(None, description="Task node ids; default: all task nodes.")
    return_home: bool = True
    final_nodes: dict[str, str] = Field(
        default_factory=dict, description="UAV id -> node to finish at instead of home."
    )


class DeliveryPoint(_Model):
    """A drop point: fly there, land for ``land_duration_s``, return to start."""

    node: str
    count: int = Field(ge=1)
    land_duration_s: float = Field(5.0, ge=0.0)
    landing_height: float = Field(description="World z of the UAV when landed there, metres.")


class DeliveryMission(_Model):
    """N deliveries to K points; the last ``synchronised_final`` land at the same instant."""

    type: Literal["delivery"] = "delivery"
    id: str
    points: list[DeliveryPoint] = Field(min_length=1)
    synchronised_final: int = Field(0, ge=0)

    @property
    def total(self) -> int:
        return sum(p.count for p in self.points)

    @model_validator(mode="after")
    def _sync_fits(self) -> DeliveryMission:
        if self.synchronised_final > self.total:
            raise ValueError(f"synchronised_final={self.synchronised_final} exceeds the {self.total} deliveries")
        return self


Mission = Annotated[MappingMission | DeliveryMission, Field(discriminator="type")]


class GeoOrigin(_Model):
    """The geodetic point of the world frame's (0, 0, 0): WGS-84 degrees, metres AMSL.

    The SITL reports GLOBAL_POSITION_INT and HOME_POSITION from it (a ground station's
    map needs degrees even indoors). Default: PX4 SITL's default home (Zurich, 488 m),
    so a scenario without one lands somewhere plausible rather than at 0 N 0 E.
    """

    lat: float = Field(47.397742, ge=-90.0, le=90.0)
    lon: float = Field(8.545594, ge=-180.0, le=180.0)
    alt: float = Field(488.0, ge=-500.0, le=9000.0)


TargetKind = Literal["mannequin", "box"]
TargetPose = Literal["lying", "standing"]
ClutterKind = Literal["debris", "table", "chair", "cabinet"]


def _quarter_turn(yaw: float) -> float:
    """Refuse a yaw that is not a multiple of 90 degrees (the simulator's solids are axis-aligned)."""
    k = round(yaw / (math.pi / 2))
    if abs(yaw - k * math.pi / 2) > 1e-3:
        raise ValueError(
            f"yaw={yaw} is not a multiple of pi/2 (0, 1.5708, 3.1416, -1.5708): objects are axis-aligned solids"
        )
    return yaw


class _WorldObject(_Model):
    """A solid thing in the building that is not structure: the map prior and the graph do not know it.

    ``position`` is the centre of its footprint on the surface it rests on (the floor, a
    platform top or an obstacle top); ``yaw`` turns its length axis from +x in quarter turns;
    ``size`` is its envelope ``(length, width, height)`` in metres (default per kind).
    """

    id: str
    position: Vec3
    yaw: float = 0.0
    size: Vec3 | None = Field(None, description="Envelope (length, width, height), m; default per kind.")

    @field_validator("yaw")
    @classmethod
    def _axis_aligned(cls, v: float) -> float:
        return _quarter_turn(v)

    @field_validator("size")
    @classmethod
    def _positive(cls, v: Vec3 | None) -> Vec3 | None:
        if v is not None and min(v) <= 0.0:
            raise ValueError(f"size={list(v)}: every dimension must be positive")
        return v


class Target(_WorldObject):
    """Something to find or serve: a mannequin (lying or standing) or a box."""

    kind: TargetKind
    pose: TargetPose | None = Field(None, description="Mannequins only: lying (default) or standing.")

    @model_validator(mode="after")
    def _pose_for_mannequins(self) -> Target:
        if self.kind != "mannequin" and self.pose is not None:
            raise ValueError(f"pose={self.pose!r} applies to mannequins only, not to a {self.kind}")
        return self


class Clutter(_WorldObject):
    """Something that is neither structure nor a target (debris, furniture): what detection may get wrong."""

    kind: ClutterKind


class Scenario(_Model):
    """A whole scenario file."""

    version: Literal[1] = SCHEMA_VERSION
    name: str
    description: str = ""
    arena: Arena
    uavs: list[UAV] = Field(min_length=1)
    graph: Graph
    missions: list[Mission] = Field(default_factory=list)
    targets: list[Target] = Field(default_factory=list)
    clutter: list[Clutter] = Field(default_factory=list)
    origin: GeoOrigin | None = Field(None, description="Geodetic point of the world origin; default GeoOrigin().")

    @field_validator("name")
    @classmethod
    def _non_empty(cls, v: str) -> str:
        if not v.strip():
            raise ValueError("name must not be empty")
        return v

    @property
    def geo_origin(self) -> GeoOrigin:
        """The scenario's ``origin``, or the default :class:`GeoOrigin` when it gives none."""
        return self.origin or GeoOrigin()

    def node(self, node_id: str) -> Node:
        for n in self.graph.nodes:
            if n.id == node_id:
                return n
        raise KeyError(node_id)

    def uav(self, uav_id: str) -> UAV:
        for u in self.uavs:
            if u.id == uav_id:
                return u
        raise KeyError(uav_id)

    def mission(self, mission_id: str) -> MappingMission | DeliveryMission:
        for m in self.missions:
            if m.id == mission_id:
                return m
        raise KeyError(mission_id)

    @property
    def clearance(self) -> float:
        """Clearance used for graph edges: explicit, or the largest UAV radius."""
        return self.graph.clearance or max(u.radius for u in self.uavs)

    def task_ids(self) -> list[str]:
        return [n.id for n in self.graph.nodes if n.kind == "task"]


class ScenarioError(ValueError):
    """A refused scenario. ``problems`` holds ``(json_path, message)`` pairs."""

    def __init__(self, problems: list[tuple[str, str]], source: str = "scenario") -> None:
        self.problems = problems
        self.source = source
        lines = "\n".join(f"  {path}: {msg}" for path, msg in problems)
        super().__init__(f"{source} refused ({len(problems)} problem(s)):\n{lines}")


def json_path(loc: Iterable[str | int]) -> str:
    """Render a pydantic location tuple as a JSON path, e.g. ``$.graph.nodes[3].id``."""
    out = "$"
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else f".{part}"
    return out
