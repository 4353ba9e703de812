"""The mapping speed-up benchmark's graph bound, against brute force on a small mission."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest

from coopsar.graph import WaypointGraph
from coopsar.scenario import load_scenario, parse_scenario, shipped_scenario
from gcs.allocation.instance import AllocationInstance, from_scenario
from gcs.allocation.registry import make_allocator
from gcs.allocation.training.rollout import rollout
from gcs.mission.speedup import minmax_split, render, time_bound

TASKS = ["T1", "T3", "T5", "T7", "T8"]


def _scenario(final_swap: bool, return_home: bool = True):
    data = json.loads(Path(shipped_scenario("demo")).read_text())
    for m in data["missions"]:
        if m["type"] == "mapping":
            m["tasks"] = TASKS
            m["return_home"] = return_home
            if not final_swap:
                m.pop("final_nodes", None)
    return parse_scenario(data)


def _route(dist: np.ndarray, start: int, order: tuple[int, ...], end: int | None) -> float:
    pts = [start, *order] + ([] if end is None else [end])
    return float(sum(dist[a, b] for a, b in itertools.pairwise(pts)))


def _brute(sc, n_uavs: int, closed: bool) -> float:
    g = WaypointGraph(sc)
    mission = next(m for m in sc.missions if m.type == "mapping")
    tasks = [g.index[t] for t in TASKS]
    homes = [g.index[g.home_node(u.id)] for u in sc.uavs[:n_uavs]]
    finals = [g.index[mission.final_nodes.get(u.id, g.home_node(u.id))] for u in sc.uavs[:n_uavs]]
    best = np.inf
    for labels in itertools.product(range(n_uavs), repeat=len(tasks)):
        worst = 0.0
        for u in range(n_uavs):
            mine = [t for t, lab in zip(tasks, labels, strict=True) if lab == u]
            end = finals[u] if closed else None
            if not mine:
                worst = max(worst, _route(g.dist, homes[u], (), end) if closed else 0.0)
                continue
            worst = max(worst, min(_route(g.dist, homes[u], p, end) for p in itertools.permutations(mine)))
        best = min(best, worst)
    return float(best)


@pytest.mark.parametrize("final_swap", [False, True])
@pytest.mark.parametrize("closed", [False, True])
@pytest.mark.parametrize("n_uavs", [1, 2])
def test_minmax_split_is_the_brute_force_optimum(final_swap: bool, closed: bool, n_uavs: int) -> None:
    sc = _scenario(final_swap)
    assert minmax_split(sc, n_uavs, closed) == pytest.approx(_brute(sc, n_uavs, closed))


def test_two_uavs_never_need_longer_than_one() -> None:
    sc = load_scenario(shipped_scenario("sapience"))
    for closed in (False, True):
        assert minmax_split(sc, 2, closed) <= minmax_split(sc, 1, closed)
    assert minmax_split(sc, 3, False) is None  # beyond the exact DP


def test_render_names_the_target_and_the_misses() -> None:
    run = {
        "state": "completed",
        "tasks_done": 5,
        "tasks_total": 5,
        "tasks_done_s": 40.0,
        "mission_s": 50.0,
        "makespan_graph_m": 10.0,
        "flown_max_m": 11.0,
        "collisions": 0,
    }
    result = {
        "policy": "learned",
        "speed": 1.0,
        "allocator": "gat",
        "scenarios": {
            "demo": {
                "runs": {"1": run, "2": {**run, "tasks_done_s": 24.0, "mission_s": 30.0}},
                "bounds_m": {"1": {"open": 20.0, "closed": 24.0}, "2": {"open": 10.0, "closed": 14.0}},
                "ratio_tasks_done": 0.6,
                "ratio_mission": 0.6,
                "ratio_bound_open": 0.5,
                "ratio_bound_closed": 0.58,
                "target": 0.5,
            }
        },
    }
    text = render(result)
    assert "tasks done 60.0%" in text and "MISSED" in text and "warning" not in text
    result["scenarios"]["demo"]["one_uav_route_vs_bound"] = 1.9
    assert "flew 1.90x the best route" in render(result) and "not judged" in render(result)
    result["scenarios"]["demo"]["ratio_tasks_done"] = 0.45
    assert "met" in render(result)


def test_the_time_bound_is_the_exact_split_in_seconds_and_judges_the_team_against_it() -> None:
    sc = load_scenario(shipped_scenario("demo"))
    one, two = time_bound(sc, 1), time_bound(sc, 2)
    assert one is not None and two is not None and two < one  # (from two homes, under half is possible)
    inst = from_scenario(sc, costs="time")
    keep = [0, *range(inst.n_uavs, len(inst.dist))]  # uav1 alone with every task
    lone = rollout(make_allocator("greedy"), AllocationInstance(inst.dist[np.ix_(keep, keep)], 1, "lone"))
    assert one <= lone.makespan + 1e-9  # no single-UAV route beats the bound
    run = {
        "state": "completed",
        "tasks_done": 8,
        "tasks_total": 8,
        "mission_s": 50.0,
        "makespan_graph_m": 10.0,
        "flown_max_m": 11.0,
        "collisions": 0,
    }
    scen = {
        "runs": {"1": {**run, "tasks_done_s": 40.0}, "2": {**run, "tasks_done_s": 24.0}},
        "bounds_m": {"1": {"open": 20.0, "closed": 24.0}, "2": {"open": 10.0, "closed": 14.0}},
        "bounds_time_s": {"1": one, "2": two},
        "ratio_time_bound": two / one,
        "ratio_tasks_done": 0.6,
        "ratio_mission": 0.6,
        "ratio_bound_open": 0.5,
        "ratio_bound_closed": 0.58,
        "target": 0.5,
    }
    text = render({"policy": "learned", "speed": 1.0, "allocator": "auto", "scenarios": {"demo": scen}})
    points = 100 * (0.6 - two / one)
    assert f"tasks done {points:+.1f} points" in text
    assert ("MISSED" if points > 5 else "(target <= +5: met)") in text.split("time bound")[1]
