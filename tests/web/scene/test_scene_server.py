"""The scene server on loopback: port read back, incremental clouds, edits redraw the graph."""

from __future__ import annotations

import numpy as np
import pytest

from coopsar.scenario import Scenario
from web.scene.config import SceneConfig
from web.scene.edits import AddNode, Connect, EditRefused
from web.scene.map_view import MapView, MissionMap
from web.scene.server import SceneServer


@pytest.fixture(scope="module")
def scene(sapience: Scenario):
    s = SceneServer(sapience, config=SceneConfig(cloud_chunk_merge=5, cloud_max_points=2000)).start()
    yield s
    s.stop()


@pytest.mark.integration
def test_binds_loopback_on_a_read_back_port(scene: SceneServer) -> None:
    assert scene.host == "127.0.0.1"
    assert scene.port > 0


@pytest.mark.integration
def test_live_clouds_are_incremental_and_bounded(scene: SceneServer) -> None:
    rng = np.random.default_rng(0)
    for _ in range(4):
        assert scene.add_scan("uav1", rng.normal(size=(100, 3))) == 100
    stats = scene.clouds.stats("uav1")
    assert stats == {"nodes": 4, "held_points": 400, "sent_points": 400}
    scene.add_scan("uav1", rng.normal(size=(100, 3)))  # fifth scan: chunks fold into one block
    stats = scene.clouds.stats("uav1")
    assert stats["nodes"] == 1 and stats["held_points"] == 500 and stats["sent_points"] == 1000
    for _ in range(40):
        scene.add_scan("uav1", rng.normal(size=(100, 3)))
    assert scene.clouds.stats("uav1")["held_points"] <= 2000 + 5 * 100


@pytest.mark.integration
def test_edits_redraw_graph_and_refusals_keep_it(scene: SceneServer) -> None:
    notices = []
    scene.on_edit_notice(lambda result, source: notices.append((result.summary if result else None, source)))
    before = set(scene.graph_view.positions)
    result = scene.apply_edit(AddNode((1.2, 1.0, 1.0)), source="test")
    assert set(scene.graph_view.positions) == before | {result.node_id}
    assert notices[-1] == (f"added {result.node_id}", "test")
    with pytest.raises(EditRefused, match="wall"):
        scene.apply_edit(Connect("T9", "T2"))
    assert len(notices) == 1
    scene.set_node_states({"T1": "visited", "T2": "assigned"})
    assert scene.graph_view.states["T1"] == "visited"
    scene.update_uav("uav1", (1.0, 0.0, 1.0), 0.5)
    scene.update_uav("uav1", (1.5, 0.0, 1.0), 0.5)
    assert scene.uav_view.trail("uav1")[-1] == (1.5, 0.0, 1.0)


@pytest.mark.integration
def test_map_view_loads_recentred_float32(scene: SceneServer) -> None:
    rng = np.random.default_rng(2)
    merged = rng.uniform([1000.0, 2000.0, 0.0], [1010.0, 2010.0, 3.0], size=(50_000, 3))
    view = MapView(scene.viser.scene)
    view.load(MissionMap("m1", merged, {"uav1": merged[:100]}, {"uav1": merged[:10]}, ["uav1", "uav2"]))
    assert view.layers == ["merged", "uav:uav1"]
    handle = view._clouds["merged"]
    assert handle.points.dtype == np.float32
    assert np.abs(handle.points).max() < 10.0  # re-centred: float32 keeps sub-millimetre detail
    assert np.allclose(handle.points.astype(np.float64) + handle.position, merged, atol=1e-3)
    view.set_point_size(0.05)
    view.set_color_mode("uav")
    assert handle.point_size == 0.05 and view.points_sent == 50_100
