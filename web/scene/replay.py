"""The timeline of a past mission, for its replay in the 3-D scene: the state at any time t.

A replay is built after the fact from what the ground station keeps, with the readers the
MCAP export uses (:mod:`gcs.recording.mcap_export`): the store's events (assignments with
their node paths, nodes reached, tasks assigned, released and completed) and the durable scan
log (each scan's pose and points, placed on the timeline by the server clock when it was
stored). So any mission of the database replays, also after a server restart.

Time ``t`` is seconds since the mission's first stored event (the timeline's zero, the same
origin as the recording). :meth:`MissionReplay.at` gives the state at ``t``:

- each UAV's pose: that of its last scan stored at or before ``t`` (its home pose before its
  first scan; the scan poses are the only poses the ground station keeps), in the world:
  the SLAM pose in the UAV's odometry frame placed by its home pose, as the live clouds are;
- its flown trail (every scan pose up to ``t``) and its planned path (the nodes of its last
  ``assignment`` not yet reached; none once the goal is reached or the UAV finished);
- node states: ``visited`` for the nodes of tasks completed by ``t``, ``assigned`` for the
  nodes of tasks assigned and neither completed nor released by ``t``;
- the cloud: every point of the scans stored up to ``t`` (world frame), per UAV.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from coopsar.graph import WaypointGraph
from coopsar.protocol import SENSOR_LIDAR
from coopsar.scenario import Scenario
from gcs.mapping.ingest import body_to_odom
from gcs.mission.records import Event
from gcs.recording.mcap_export import mission_events, stored_mission, timed_scans
from gcs.scanlog import ScanLog
from gcs.store import Store

Pose = tuple[float, float, float, float]
"""World-frame ``(x, y, z, yaw)``: metres and radians."""

DEFAULT_MAX_POINTS = 2_000_000
"""Points a replay keeps in all; denser recordings keep every k-th point of each scan."""

_DONE_KINDS = ("task_completed", "delivery_completed")
_FINAL = ("completed", "aborted")


@dataclass
class UavTrack:
    """One UAV's scans on the timeline: times, world poses and the points, concatenated.

    ``offsets[k]`` is where scan ``k``'s points start in ``points``, so the cloud of the
    first ``n`` scans is ``points[: offsets[n]]`` (no copy).
    """

    uav_id: str
    home: Pose
    times: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    poses: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 4)))
    points: NDArray[np.float32] = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    offsets: NDArray[np.int64] = field(default_factory=lambda: np.zeros(1, np.int64))

    def scans_until(self, t: float) -> int:
        """How many scans were stored at or before ``t``."""
        return int(np.searchsorted(self.times, t, side="right"))

    def pose_at(self, t: float) -> Pose:
        n = self.scans_until(t)
        if n == 0:
            return self.home
        x, y, z, yaw = (float(v) for v in self.poses[n - 1])
        return x, y, z, yaw

    def cloud(self, n_scans: int) -> NDArray[np.float32]:
        """World points of the first ``n_scans`` scans."""
        return self.points[: int(self.offsets[min(max(n_scans, 0), len(self.times))])]


@dataclass(frozen=True)
class ReplayFrame:
    """The state of a replayed mission at time ``t`` (see the module docstring).

    Attributes:
        t: seconds since the timeline's zero.
        poses: world pose per UAV.
        paths: per UAV, the node ids of its planned path not yet reached (UAVs without one absent).
        states: node id -> ``assigned`` or ``visited`` (nodes absent are free).
        scans: scans stored up to ``t`` per UAV.
        points: points of those scans, all UAVs together.
        done: tasks completed up to ``t``.
    """

    t: float
    poses: dict[str, Pose]
    paths: dict[str, list[str]]
    states: dict[str, str]
    scans: dict[str, int]
    points: int
    done: int


class MissionReplay:
    """A stored mission's timeline (see the module docstring); build it with :meth:`load`.

    Attributes:
        mission_id: the mission replayed.
        scenario: the scenario it ran (as stored with it).
        start: the timeline's zero, server clock (s since the epoch).
        duration: seconds from the zero to the mission's end (its last ``mission_state`` event to
            ``completed`` or ``aborted``; its last event if it has none) or its last scan, if later.
        tracks: per UAV of the scenario, its scans on the timeline.
        tasks: how many tasks the mission has (for "k of n done").
        unreadable_scans: stored scans that could not be read (skipped).
        stride: every ``stride``-th point of each scan is kept (1: all).
    """

    def __init__(
        self,
        mission_id: str,
        scenario: Scenario,
        start: float,
        events: list[Event],
        tracks: dict[str, UavTrack],
        tasks: int = 0,
        unreadable_scans: int = 0,
        stride: int = 1,
    ) -> None:
        self.mission_id = mission_id
        self.scenario = scenario
        self.graph = WaypointGraph(scenario)
        self.start = start
        self.tracks = tracks
        self.unreadable_scans = unreadable_scans
        self.stride = stride
        self._events = events
        self._times = [e.t - start for e in events]
        # The flight ends when the mission does (later events of the mission, such as links
        # closing while the map is merged, are not flight), or at its last scan if later.
        ended = [
            t
            for e, t in zip(events, self._times, strict=True)
            if e.kind == "mission_state" and e.data.get("to") in _FINAL
        ]
        last = ended[-1] if ended else (self._times[-1] if events else 0.0)
        ends = [last, *(float(tr.times[-1]) for tr in tracks.values() if len(tr.times))]
        self.duration = max(0.0, *ends)
        self.tasks = tasks

    @property
    def uav_ids(self) -> list[str]:
        return list(self.tracks)

    @classmethod
    def load(cls, store: Store, scans: ScanLog, mission_id: str, max_points: int = DEFAULT_MAX_POINTS) -> MissionReplay:
        """Read a mission's events and scans (the MCAP export's readers) into a timeline.

        Raises:
            gcs.recording.UnknownMission: the store has no such mission.
            ValueError: its stored scenario is missing or does not parse.
        """
        record, scenario = stored_mission(store, mission_id)
        events = mission_events(store, mission_id)
        start = events[0].t if events else record.created
        unreadable: list[int] = []
        raw: dict[str, list[tuple[float, Pose, NDArray[np.float64]]]] = {}
        homes = {u.id: u.home for u in scenario.uavs}
        for uav_id in scans.uavs(mission_id):
            rows = []
            for t, f in timed_scans(scans, mission_id, uav_id, unreadable):
                if f.sensor != SENSOR_LIDAR:
                    continue  # the replay draws the map's LiDAR; depth points are the search's
                rows.append((t - start, f.pose, np.asarray(f.points, dtype=np.float64).reshape(-1, 3)))
            raw[uav_id] = rows
        total = sum(len(p) for rows in raw.values() for _, _, p in rows)
        stride = max(1, math.ceil(total / max_points)) if max_points > 0 else 1
        tracks: dict[str, UavTrack] = {}
        order = [u.id for u in scenario.uavs] + sorted(set(raw) - set(homes))
        for uav_id in order:
            home = homes.get(uav_id)
            hx, hy, hz = (float(v) for v in home.position) if home is not None else (0.0, 0.0, 0.0)
            hyaw = float(home.yaw) if home is not None else 0.0
            tracks[uav_id] = _track(uav_id, (hx, hy, hz, hyaw), raw.get(uav_id, []), stride)
        tasks = len(store.tasks(mission_id))
        return cls(mission_id, scenario, start, events, tracks, tasks, sum(unreadable), stride)

    # -- the state at t --------------------------------------------------------------
    def clamp(self, t: float) -> float:
        """``t`` limited to the timeline (0 to :attr:`duration`); not-a-number gives 0."""
        return min(max(float(t), 0.0), self.duration) if math.isfinite(float(t)) else 0.0

    def at(self, t: float) -> ReplayFrame:
        """The state at ``t`` seconds (clamped to the timeline)."""
        t = self.clamp(t)
        n_events = bisect.bisect_right(self._times, t)
        states: dict[str, str] = {}
        task_node: dict[str, str] = {}
        paths: dict[str, tuple[int | None, list[str]]] = {}
        done = 0
        for e in self._events[:n_events]:
            d, uav = e.data, e.uav_id
            if e.kind == "task_assigned" and isinstance(d.get("node"), str):
                task_node[str(d.get("task"))] = d["node"]
                if states.get(d["node"]) != "visited":
                    states[d["node"]] = "assigned"
            elif e.kind == "task_released":
                node = task_node.pop(str(d.get("task")), None)
                if node is not None and states.get(node) == "assigned":
                    del states[node]
            elif e.kind in _DONE_KINDS and isinstance(d.get("node"), str):
                states[d["node"]] = "visited"
                done += 1
            elif e.kind == "assignment" and uav and isinstance(d.get("path"), list):
                nodes = [str(n) for n in d["path"] if n in self.graph.index]
                paths[uav] = (d.get("assignment_id"), nodes)
            elif e.kind == "node_reached" and uav in paths:
                aid, nodes = paths[uav]
                if aid == d.get("assignment_id") and d.get("node") in nodes:
                    rest = nodes[nodes.index(d["node"]) :]
                    if d.get("goal") or len(rest) <= 1:
                        del paths[uav]
                    else:
                        paths[uav] = (aid, rest)
            elif e.kind == "uav_finished" and uav in paths:
                del paths[uav]
        scans = {u: tr.scans_until(t) for u, tr in self.tracks.items()}
        points = sum(int(tr.offsets[scans[u]]) for u, tr in self.tracks.items())
        return ReplayFrame(
            t=t,
            poses={u: tr.pose_at(t) for u, tr in self.tracks.items()},
            paths={u: nodes for u, (_, nodes) in paths.items() if nodes},
            states=states,
            scans=scans,
            points=points,
            done=done,
        )

    def trail(self, uav_id: str, t: float) -> NDArray[np.float64]:
        """World positions of a UAV's scans up to ``t`` (its flown trail), ``(n, 3)``."""
        tr = self.tracks[uav_id]
        return tr.poses[: tr.scans_until(self.clamp(t)), :3]

    def node_position(self, node_id: str) -> tuple[float, float, float]:
        x, y, z = self.graph.position(node_id)
        return float(x), float(y), float(z)


def _track(uav_id: str, home: Pose, rows: list[tuple[float, Pose, NDArray[np.float64]]], stride: int) -> UavTrack:
    """A UAV's scans in time order, posed in the world by its home pose."""
    rows = sorted(rows, key=lambda r: r[0])
    hx, hy, hz, hyaw = home
    c, s = math.cos(hyaw), math.sin(hyaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    offset = np.array([hx, hy, hz])
    poses, parts, offsets = [], [], [0]
    for _, pose, pts in rows:
        x, y, z, yaw = pose
        wx, wy, wz = rot @ np.array([x, y, z]) + offset
        poses.append((float(wx), float(wy), float(wz), float(yaw + hyaw)))
        kept = body_to_odom(pose, pts[::stride]) @ rot.T + offset if len(pts) else np.zeros((0, 3))
        kept = kept[np.all(np.isfinite(kept), axis=1)]
        parts.append(kept.astype(np.float32))
        offsets.append(offsets[-1] + len(kept))
    return UavTrack(
        uav_id,
        home,
        times=np.array([r[0] for r in rows], dtype=np.float64),
        poses=np.array(poses, dtype=np.float64).reshape(-1, 4),
        points=np.concatenate(parts) if parts else np.zeros((0, 3), np.float32),
        offsets=np.array(offsets, dtype=np.int64),
    )
