"""A past mission's replay: the state at time t from the real store and scan log, drawn in viser.

The mission is the recording tests' (:func:`tests.gcs.recording.conftest.fly_with_scans`):
the sapience mapping mission flown by scripted UAVs on a real SQLite store, each UAV storing a
scan in the durable scan log at every node it reaches. Expected states are computed here from
the stored frames and events directly (body -> odometry -> world by hand), not by the replay.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from coopsar import protocol as proto
from coopsar.scenario import Scenario
from gcs.recording import UnknownMission
from tests.gcs.recording.conftest import Recorded, fly_with_scans
from web.scene.config import SceneConfig
from web.scene.replay import MissionReplay
from web.scene.replay_view import ReplayView
from web.scene.server import SceneServer


@pytest.fixture(scope="module")
def recorded(sapience: Scenario, tmp_path_factory: pytest.TempPathFactory) -> Recorded:
    work = tmp_path_factory.mktemp("replay")
    r = fly_with_scans(sapience, work / "gcs.db", work / "data")
    yield r
    r.scans.close()
    r.store.close()


@pytest.fixture(scope="module")
def replay(recorded: Recorded) -> MissionReplay:
    return MissionReplay.load(recorded.store, recorded.scans, recorded.mission_id)


def _world(scenario: Scenario, uav_id: str, xyz: np.ndarray) -> np.ndarray:
    home = scenario.uav(uav_id).home
    c, s = math.cos(home.yaw), math.sin(home.yaw)
    x, y, z = np.asarray(xyz, dtype=np.float64).T
    return np.stack([c * x - s * y, s * x + c * y, z], axis=-1) + np.asarray(home.position)


def _expected(recorded: Recorded, scenario: Scenario, start: float, t: float) -> dict[str, object]:
    """Scans, points, last pose per UAV and visited nodes at ``t``, straight from what was stored."""
    frames = sorted(recorded.frames.values(), key=lambda f: (f.uav_id, f.seq))
    times = {}
    for f, r in recorded.scans.replay_timed("m1"):
        times[(f.uav_id, f.seq)] = r - start
    out: dict[str, object] = {"scans": {}, "points": 0, "pose": {}}
    for uav in ("uav1", "uav2"):
        mine = [f for f in frames if f.uav_id == uav and times[(uav, f.seq)] <= t]
        out["scans"][uav] = len(mine)  # type: ignore[index]
        out["points"] += sum(len(f.points) for f in mine)  # type: ignore[operator]
        if mine:
            last = mine[-1]
            out["pose"][uav] = _world(scenario, uav, np.array(last.pose[:3]))  # type: ignore[index]
        else:
            out["pose"][uav] = np.asarray(scenario.uav(uav).home.position)  # type: ignore[index]
    out["visited"] = {
        e.data["node"] for e in recorded.store.events("m1") if e.kind == "task_completed" and e.t - start <= t
    }
    return out


def test_the_state_at_t_is_what_was_stored_up_to_t(recorded: Recorded, replay: MissionReplay, sapience: Scenario):
    events = recorded.store.events("m1")
    assert replay.start == events[0].t
    ended = next(e.t for e in events if e.kind == "mission_state" and e.data["to"] == "completed")
    last_scan = max(r for _, r in recorded.scans.replay_timed("m1"))
    assert replay.duration == pytest.approx(max(ended, last_scan) - events[0].t)
    assert replay.tasks == len(sapience.mission("mapping").tasks) and replay.stride == 1
    for t in (0.0, replay.duration * 0.3, replay.duration * 0.6, replay.duration):
        frame = replay.at(t)
        want = _expected(recorded, sapience, replay.start, t)
        assert frame.scans == want["scans"]
        assert frame.points == want["points"]
        for uav, pose in frame.poses.items():
            assert np.allclose(pose[:3], want["pose"][uav], atol=1e-6), (t, uav)
        visited = {n for n, s in frame.states.items() if s == "visited"}
        assert visited == want["visited"]
        assert frame.done == len(visited)
    end = replay.at(replay.duration)
    assert end.done == replay.tasks and end.paths == {}
    assert end.points == sum(len(f.points) for f in recorded.frames.values())
    assert replay.at(-5.0) == replay.at(0.0) and replay.at(float("nan")).t == 0.0  # clamped to the timeline


def test_a_scan_is_placed_in_the_world_by_its_pose_and_its_uav_home(replay: MissionReplay, recorded: Recorded):
    sapience = replay.scenario
    f = recorded.frames[("uav2", 3)]
    c, s = math.cos(f.pose[3]), math.sin(f.pose[3])
    p = np.asarray(f.points, dtype=np.float64)
    odom = np.stack([c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1], p[:, 2]], axis=1) + np.array(f.pose[:3])
    track = replay.tracks["uav2"]
    got = track.points[track.offsets[3] : track.offsets[4]]
    assert np.allclose(got, _world(sapience, "uav2", odom), atol=1e-4)
    home_yaw = sapience.uav("uav2").home.yaw
    assert track.poses[3, 3] == pytest.approx(f.pose[3] + home_yaw)


def test_paths_and_assigned_nodes_follow_the_assignments(replay: MissionReplay, recorded: Recorded) -> None:
    events = recorded.store.events("m1")
    first = next(e for e in events if e.kind == "assignment")
    frame = replay.at(first.t - replay.start)
    assert frame.paths[first.uav_id] == first.data["path"]
    assigned = next(e for e in events if e.kind == "task_assigned")
    assert replay.at(assigned.t - replay.start).states[assigned.data["node"]] == "assigned"
    # an assignment with a node reached on the way: its path then starts there
    reached = next(e for e in events if e.kind == "node_reached" and not e.data["goal"])
    first = next(
        e for e in events if e.kind == "assignment" and e.data["assignment_id"] == reached.data["assignment_id"]
    )
    path = replay.at(reached.t - replay.start).paths[first.uav_id]
    assert path[0] == reached.data["node"] and path[-1] == first.data["path"][-1]


def test_an_unknown_mission_is_refused_with_the_ones_there_are(recorded: Recorded) -> None:
    with pytest.raises(UnknownMission, match=r"no mission 'm9'.*it has: m1"):
        MissionReplay.load(recorded.store, recorded.scans, "m9")


def test_a_dense_recording_is_thinned_to_the_point_budget(recorded: Recorded) -> None:
    thin = MissionReplay.load(recorded.store, recorded.scans, "m1", max_points=1000)
    total = sum(len(f.points) for f in recorded.frames.values())
    assert thin.stride == math.ceil(total / 1000)
    assert int(sum(tr.offsets[-1] for tr in thin.tracks.values())) <= 1000 + len(recorded.frames)


@pytest.fixture(scope="module")
def scene(sapience: Scenario):
    s = SceneServer(sapience, config=SceneConfig()).start()
    yield s
    s.stop()


@pytest.mark.integration
def test_the_view_scrubs_without_resending_the_cloud(scene: SceneServer, replay: MissionReplay) -> None:
    view = ReplayView(scene.viser.scene, scene.config, block_scans=3)
    view.load(replay)
    try:
        assert view.points_shown == 0
        mid = replay.duration / 2
        frame = view.show(mid)
        assert view.points_shown == frame.points > 0
        for uav, pos in view.describe()["markers"].items():
            assert np.allclose(pos, frame.poses[uav][:3])
        view.show(replay.duration)
        blocks = {u: dict(b) for u, b in view._blocks.items()}
        assert view.points_shown == view.describe()["total_points"]
        assert any(len(b) >= 1 for b in blocks.values()), "expected whole blocks of 3 scans"
        assert view.show(mid).points == view.points_shown == frame.points  # back: blocks hidden, not removed
        view.show(replay.duration)
        assert {u: dict(b) for u, b in view._blocks.items()} == blocks  # and forward again: the same nodes
        visited = [n for n, s in view.describe()["nodes"].items() if s == "visited"]
        assert len(visited) == replay.tasks
    finally:
        view.clear()
    assert view.describe() == {"mission_id": None}


@pytest.mark.integration
def test_live_clouds_hide_while_a_replay_is_open_and_come_back_after(scene: SceneServer) -> None:
    scene.add_scan("uav1", np.random.default_rng(1).normal(size=(50, 3)))
    assert scene.live_clouds_shown
    scene.replay_started(7)
    scene.replay_started(8)
    assert not scene.live_clouds_shown
    assert all(not p.handle.visible for p in scene.clouds._clouds["uav1"].chunks)
    scene.replay_ended(7)
    assert not scene.live_clouds_shown  # another tab still replays
    scene.replay_ended(8)
    assert scene.live_clouds_shown
    assert all(p.handle.visible for p in scene.clouds._clouds["uav1"].chunks)
    scene.set_live_clouds_visible(False)
    scene.replay_started(9)
    scene.replay_ended(9)
    assert not scene.live_clouds_shown  # the switch's own setting is kept
    scene.set_live_clouds_visible(True)


@pytest.mark.integration
def test_the_panel_opens_plays_to_the_end_and_closes(scene: SceneServer, recorded: Recorded) -> None:
    """A real viser client (admitted with a ticket, as the proxy does) gets the Replay panel."""
    import time

    from tests.security.scene_client import open_viser
    from web.scene.server import TICKET_HEADER

    scene.list_replays = lambda: ["m1"]
    scene.load_replay_fn = lambda mid: MissionReplay.load(recorded.store, recorded.scans, mid)
    ws = open_viser(f"ws://127.0.0.1:{scene.port}", {TICKET_HEADER: scene.admit("viewer", "v-replay")})
    try:
        deadline = time.monotonic() + 20
        while (panel := scene.replay_panel_for_view("v-replay")) is None and time.monotonic() < deadline:
            time.sleep(0.1)
        assert panel is not None
        assert panel.mission.options == ("m1",)
        assert panel.open("m1") and not scene.live_clouds_shown
        duration = panel.view.replay.duration
        assert panel.time.max == pytest.approx(round(duration, 1))
        panel.time.value = round(duration / 2, 1)  # as a drag does: the scene follows the slider
        assert panel.describe()["t"] == pytest.approx(round(duration / 2, 1))
        panel.speed.value = "20x"
        panel.play()
        deadline = time.monotonic() + 60
        while panel.playing and time.monotonic() < deadline:
            time.sleep(0.05)
        state = panel.describe()
        assert not state["playing"] and state["t"] == pytest.approx(min(round(duration, 1), duration))
        assert state["done"] == state["tasks"] and panel.play_btn.label == "Play"
        panel.close()
        assert panel.describe()["mission_id"] is None and scene.live_clouds_shown
        assert panel.describe()["live_clouds_switch"] is True
        assert panel.open("m9") is False and "Cannot replay m9" in panel.status.content
    finally:
        ws.close()


def test_depth_camera_frames_are_not_drawn(sapience: Scenario, tmp_path) -> None:
    """The replay draws the map's input, the LiDAR frames; stored depth-camera frames are left out."""
    r = fly_with_scans(sapience, tmp_path / "gcs.db", tmp_path / "data")
    try:
        pts = np.ones((500, 3), np.float32)
        depth = proto.ScanFrame("uav1", 10_000, 0.0, (0.0, 0.0, 1.0, 0.0), pts, proto.SENSOR_DEPTH)
        r.scans.append("m1", depth, proto.encode_scan(depth), received=r.store.events("m1")[-1].t)
        rep = MissionReplay.load(r.store, r.scans, "m1")
        lidar = sum(len(f.points) for f in r.frames.values() if f.uav_id == "uav1")
        assert int(rep.tracks["uav1"].offsets[-1]) == lidar
        assert len(rep.tracks["uav1"].times) == sum(1 for f in r.frames.values() if f.uav_id == "uav1")
    finally:
        r.scans.close()
        r.store.close()
