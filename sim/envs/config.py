"""Configuration of the guidance envs: what the episode is, where goals come from.

Goal sources (``GuidanceEnvConfig.goals``):

* :class:`RandomGoals`: one goal per episode, drawn with the spawn point from a pool of
  pairs that are both in free space and mutually reachable in a straight line (the UAV's
  swept sphere clears every box), at ``min_distance .. max_distance``. This is the paper's
  training set-up (a random goal in the arena) and what a local guidance policy can reach.
* :class:`GoalSequence`: a fixed start and goals visited in order (for example graph node
  positions); reaching one goal switches to the next, reaching the last ends the episode.
* :class:`GraphWalk`: a random walk of ``n_goals`` nodes along the waypoint graph's edges
  from a random node (the validation runs of 16 goals), so each leg is collision-free.

In every case the UAV spawns airborne, ``spawn_height`` above the floor under its start,
at rest, with a random yaw unless the source fixes one.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from coopsar.guidance_io import SCAN_MAX, ActionScale
from coopsar.scenario import Scenario
from sim.dynamics import QuadrotorParams

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class RandomGoals:
    """Random reachable start/goal pairs.

    Attributes:
        min_distance: shortest start-goal distance, m.
        max_distance: longest start-goal distance, m.
        goal_height: goal height above the floor below it, drawn uniformly in this range, m.
        margin: clearance beyond the UAV radius required at spawn and goal and along the
            straight segment between them, m.
        pool_size: start/goal pairs precomputed per scenario (sampled at each reset).
        pool_seed: seed of the pool (fixed, so ``reset(seed=...)`` is reproducible).
    """

    min_distance: float = 1.0
    max_distance: float = 6.0
    goal_height: tuple[float, float] = (0.8, 1.5)
    margin: float = 0.15
    pool_size: int = 4096
    pool_seed: int = 0

    def __post_init__(self) -> None:
        if not 0.0 <= self.min_distance < self.max_distance:
            raise ValueError("RandomGoals needs 0 <= min_distance < max_distance")
        if not 0.0 < self.goal_height[0] <= self.goal_height[1]:
            raise ValueError("RandomGoals.goal_height must be an increasing positive range")
        if self.pool_size < 1:
            raise ValueError("RandomGoals.pool_size must be >= 1")


@dataclass(frozen=True)
class GoalSequence:
    """A fixed start and an ordered list of goals.

    Attributes:
        start: spawn ``(x, y)`` (the z given is ignored: spawn is ``spawn_height`` above the floor).
        goals: world-frame goal positions, visited in order.
        start_yaw: spawn yaw (radians); ``None``: random.
    """

    start: Vec3
    goals: tuple[Vec3, ...]
    start_yaw: float | None = None

    def __post_init__(self) -> None:
        if not self.goals:
            raise ValueError("GoalSequence needs at least one goal")

    @classmethod
    def from_nodes(cls, scenario: Scenario, node_ids: list[str], start_yaw: float | None = None) -> GoalSequence:
        """Spawn under the first node and visit the others' positions in order.

        Raises:
            KeyError: naming an unknown node id.
        """
        if len(node_ids) < 2:
            raise ValueError("from_nodes needs a start node and at least one goal node")
        pos = []
        for n in node_ids:
            try:
                pos.append(tuple(float(c) for c in scenario.node(n).position))
            except KeyError:
                raise KeyError(f"unknown graph node {n!r}") from None
        return cls(start=pos[0], goals=tuple(pos[1:]), start_yaw=start_yaw)


@dataclass(frozen=True)
class GraphWalk:
    """Random walks along the waypoint graph's edges.

    Attributes:
        n_goals: goals per episode (16 in the validation runs).
        no_backtrack: avoid returning straight to the previous node when another edge exists.
    """

    n_goals: int = 16
    no_backtrack: bool = True

    def __post_init__(self) -> None:
        if self.n_goals < 1:
            raise ValueError("GraphWalk.n_goals must be >= 1")


GoalSource = RandomGoals | GoalSequence | GraphWalk


@dataclass(frozen=True)
class GuidanceEnvConfig:
    """One guidance env (or each copy of a batched one).

    Attributes:
        scenario: a shipped scenario name (``"sapience"``), a path to a scenario JSON, or a
            :class:`Scenario`.
        depth_shape: forward depth image ``(H, W)``.
        dt: control period, s (the policy runs at 10 Hz).
        horizon: steps before truncation.
        goal_tolerance: the goal is reached within this 3-D distance, m.
        reward: ``"apf"`` (imitate the APF reference action) or ``"distance"`` (progress).
        uav_radius: collision radius, m (overrides ``quad.radius``).
        spawn_height: spawn height above the floor, m.
        goals: the goal source.
        action_scale: normalised action -> m/s, rad/s (``coopsar.guidance_io.ActionScale``).
        quad: airframe dynamics.
        sensor_noise: depth/scan noise and holes on (False: exact geometry).
        scan_rays_per_sector: planar LiDAR beams per 5-degree sector.
        scan_max_range: planar LiDAR range used in training, m. The policy's scan input is
            clipped at ``SCAN_MAX`` (6 m) and the APF reference only reacts within 1 m, so
            returns beyond 6 m change nothing the env produces; dropping them lets the ray
            caster skip far boxes.
    """

    scenario: str | Scenario = "sapience"
    depth_shape: tuple[int, int] = (24, 32)
    dt: float = 0.1
    horizon: int = 300
    goal_tolerance: float = 0.3
    reward: Literal["apf", "distance"] = "apf"
    uav_radius: float = 0.4
    spawn_height: float = 1.0
    goals: GoalSource = field(default_factory=RandomGoals)
    action_scale: ActionScale = field(default_factory=ActionScale)
    quad: QuadrotorParams = field(default_factory=QuadrotorParams)
    sensor_noise: bool = True
    scan_rays_per_sector: int = 2
    scan_max_range: float = SCAN_MAX

    def __post_init__(self) -> None:
        h, w = self.depth_shape
        if h < 1 or w < 1:
            raise ValueError(f"depth_shape must be positive (H, W), got {self.depth_shape}")
        if not self.dt > 0.0:
            raise ValueError(f"dt must be > 0, got {self.dt}")
        if self.horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {self.horizon}")
        if not self.goal_tolerance > 0.0:
            raise ValueError("goal_tolerance must be > 0")
        if self.reward not in ("apf", "distance"):
            raise ValueError(f"reward must be 'apf' or 'distance', got {self.reward!r}")
        if not self.uav_radius > 0.0:
            raise ValueError("uav_radius must be > 0")
        if not isinstance(self.goals, RandomGoals | GoalSequence | GraphWalk):
            raise ValueError(f"goals must be RandomGoals, GoalSequence or GraphWalk, got {type(self.goals).__name__}")
