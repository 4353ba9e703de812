"""The UI's live feed from a real server runtime into the scene: voxels are sent once."""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from coopsar.scenario import shipped_scenario


@pytest.fixture()
def ui(tmp_path: Path) -> Iterator[object]:
    from web.runtime import Runtime
    from web.settings import Settings
    from web.ui import OperatorUi

    scenario = tmp_path / "sapience.json"
    shutil.copy(shipped_scenario("sapience"), scenario)
    settings = Settings(
        scenario=scenario,
        db=tmp_path / "gcs.db",
        data_dir=tmp_path / "data",
        operator_tokens=["operator-token"],
        viewer_tokens=["viewer-token"],
        mavlink_enabled=False,
    )
    runtime = Runtime(settings)
    ui = OperatorUi(runtime)
    yield ui
    if ui.started:
        ui.scene().stop()
    runtime.store.close()


@pytest.mark.integration
def test_new_voxels_are_sent_once_and_placed_in_the_world(ui) -> None:
    runtime = ui.runtime  # type: ignore[attr-defined]
    assert ui.authorise("operator-token") == "operator" and ui.authorise("nope") is None  # type: ignore[attr-defined]
    scene = ui.scene()  # type: ignore[attr-defined]
    builder = runtime.scan_builder()
    rng = np.random.default_rng(0)
    body = rng.uniform([1.0, -1.0, -0.5], [3.0, 1.0, 0.5], size=(400, 3)).astype(np.float32)
    assert builder.add_scan("uav2", 0, (0.0, 0.0, 1.0, 0.0), body)
    first = ui.push_clouds(scene)  # type: ignore[attr-defined]
    assert first == builder.point_count("uav2") > 0
    assert ui.push_clouds(scene) == 0  # type: ignore[attr-defined]  # nothing new: nothing re-sent
    more = rng.uniform([4.0, -1.0, -0.5], [5.0, 1.0, 0.5], size=(200, 3)).astype(np.float32)
    assert builder.add_scan("uav2", 1, (0.0, 0.0, 1.0, 0.0), more)
    second = ui.push_clouds(scene)  # type: ignore[attr-defined]
    assert 0 < second <= builder.point_count("uav2") - first + 5
    stats = scene.clouds.stats("uav2")
    assert stats["sent_points"] == first + second
    # uav2 takes off at (10.5, 3.2, 1.0) facing -x: a point 2 m ahead lands near x = 8.5.
    handle = scene.clouds._clouds["uav2"].chunks[0].points
    assert np.all(handle[:, 0] < 10.5 - 0.9) and np.all(handle[:, 0] > 10.5 - 3.1)


@pytest.mark.integration
def test_node_states_and_paths_follow_the_mission(ui) -> None:
    runtime = ui.runtime  # type: ignore[attr-defined]
    scene = ui.scene()  # type: ignore[attr-defined]
    ui.push_mission(scene)  # type: ignore[attr-defined]
    assert set(scene.graph_view.states.values()) == {"free"}
    mission = runtime.create_mission("mapping", "greedy")
    runtime.active = mission
    task = next(iter(mission.tasks.values()))
    task.status, task.uav = "done", "uav1"
    other = list(mission.tasks.values())[1]
    other.uav = "uav2"
    ui.push_mission(scene)  # type: ignore[attr-defined]
    assert scene.graph_view.states[task.node] == "visited"
    assert scene.graph_view.states[other.node] == "assigned"


@pytest.mark.integration
def test_live_clouds_are_per_mission(ui) -> None:
    """Issue 19: the last mission's live cloud must not stay drawn into the next one."""
    runtime = ui.runtime  # type: ignore[attr-defined]
    scene = ui.scene()  # type: ignore[attr-defined]
    body = np.random.default_rng(1).uniform([1.0, -1.0, -0.5], [3.0, 1.0, 0.5], size=(300, 3)).astype(np.float32)
    first = runtime.create_mission("mapping", "greedy")
    runtime.active = first
    assert runtime.scan_builder().add_scan("uav1", 0, (0.0, 0.0, 1.0, 0.0), body)
    assert ui.push_clouds(scene) > 0  # type: ignore[attr-defined]
    assert scene.clouds.stats("uav1")["held_points"] > 0
    runtime.active = runtime.create_mission("mapping", "greedy")
    assert ui.push_clouds(scene) == 0  # type: ignore[attr-defined]  # no scans in the new mission yet
    assert scene.clouds.stats("uav1")["held_points"] == 0
    assert runtime.scan_builder().add_scan("uav1", 0, (0.0, 0.0, 1.0, 0.0), body)
    assert ui.push_clouds(scene) > 0  # type: ignore[attr-defined]  # the same voxels, sent again for this mission
