"""Fusion across UAVs and the final map; the live search runs off the event loop."""

from __future__ import annotations

import asyncio
import math

import numpy as np

from coopsar.scenario import Clutter, Target, parse_scenario
from gcs.mapping.ingest import MapBuilder
from gcs.search.detect import Detection
from gcs.search.fusion import FINAL, TargetTracker
from gcs.search.live import LiveSearch
from tests.gcs.search.synthetic import scene_cloud
from tests.sim.sensors.test_targets import hall
from tests.web.test_integration import run_async


def _det(x: float, y: float, kind: str = "box", conf: float = 0.6) -> Detection:
    return Detection(kind, None, (x, y, 0.0), 0.0, (0.4, 0.3, 0.3), 100, conf)


def test_two_uavs_make_one_surer_target_and_the_final_map_places_it() -> None:
    tr = TargetTracker()
    ev = tr.update("uav1", [_det(2.0, 2.0)], 5.0)
    assert [e for e, _ in ev] == ["target_found"]
    ev = tr.update("uav2", [_det(2.2, 2.0), _det(6.0, 1.0, "mannequin")], 9.0)
    assert sorted(e for e, _ in ev) == ["target_found", "target_updated"]
    (box,) = [t for t in tr.current() if t.kind == "box"]
    assert box.seen_by == ["uav1", "uav2"] and box.first_seen == 5.0 and box.first_by == "uav1"
    assert math.isclose(box.confidence, 1 - 0.4 * 0.4)
    assert math.isclose(box.position[0], 2.1)
    tr.update(FINAL, [_det(2.05, 2.0, conf=0.9)], 20.0)
    assert box.position[0] == 2.05 and box.to_json()["on_final_map"]
    assert [t.id for t in tr.current(final_only=True)] == [box.id]


def test_a_source_that_stops_seeing_something_withdraws_it() -> None:
    tr = TargetTracker()
    tr.update("uav1", [_det(2.0, 2.0)], 1.0)
    tr.update("uav1", [], 2.0)  # its grown cloud no longer holds it (a transient)
    assert tr.current() == []


def test_the_live_search_finds_targets_in_a_streamed_cloud_without_blocking_the_loop() -> None:
    s = parse_scenario(hall())
    objs = [*s.targets, *s.clutter]
    pts, _ = scene_cloud(s, objs, 0.01, 3)
    live = LiveSearch(s, {"uav1": np.eye(4)}, min_new_points=100)
    builder = MapBuilder()
    origin = np.array([1.0, 1.0, 1.0])
    builder.add_scan("uav1", 0, (1.0, 1.0, 1.0, 0.0), (pts - origin).astype(np.float32))

    async def run() -> tuple[list, int]:
        ticks = 0
        done = asyncio.Event()

        async def ticker() -> None:
            nonlocal ticks
            while not done.is_set():
                ticks += 1
                await asyncio.sleep(0)

        task = asyncio.create_task(ticker())
        events = await live.update(builder, 12.0)
        done.set()
        await task
        return events, ticks

    events, ticks = run_async(run())
    assert ticks > 1  # the loop kept running while the search ran in its worker thread
    kinds = sorted((t.kind, t.pose) for e, t in events if e == "target_found")
    assert kinds == [("box", None), ("mannequin", "lying"), ("mannequin", "standing")]
    truth = {t.id: t for t in s.targets if isinstance(t, Target)}
    for _, tr in events:
        assert min(math.dist(tr.position, t.position) for t in truth.values()) < 0.08
    clutter = [o for o in objs if isinstance(o, Clutter)]
    assert not any(math.dist(o.position, tr.position) < 0.3 for o in clutter for _, tr in events)
    assert live.due(builder) == []  # nothing new since


def test_the_final_map_withdraws_what_only_a_prior_placed_cloud_showed() -> None:
    tr = TargetTracker()
    tr.update("uav1", [_det(2.0, 2.0), _det(5.0, 1.0)], 5.0)  # 5.0 is a misplaced wall strip
    tr.update("uav3", [_det(8.0, 4.0)], 6.0)  # uav3 was not registered: not in the final map
    tr.update(FINAL, [_det(2.02, 2.0, conf=0.9)], 30.0)
    events = tr.supersede(["uav1"])
    assert [(e, t.position[0]) for e, t in events] == [("target_withdrawn", 5.0)]
    kept = sorted(t.position[0] for t in tr.current())
    assert kept == [2.02, 8.0]
    assert next(t for t in tr.current() if t.position[0] == 2.02).seen_by == ["uav1"]  # who saw it is kept


def test_a_new_source_is_an_update_even_when_nothing_moved() -> None:
    tr = TargetTracker()
    tr.update("uav1", [_det(2.0, 2.0, conf=0.99)], 1.0)
    tr.update("uav2", [_det(2.0, 2.0, conf=0.99)], 2.0)
    ev = tr.update(FINAL, [_det(2.0, 2.0, conf=0.99)], 3.0)  # confidence ~1 already: only the source is new
    assert [e for e, _ in ev] == ["target_updated"] and ev[0][1].to_json()["on_final_map"]
    assert tr.update(FINAL, [_det(2.0, 2.0, conf=0.99)], 4.0) == []  # the same again: nothing new
