"""The course protocol: one attempt per goal per run, crash/timeout restarts, counts add up."""

from __future__ import annotations

import numpy as np
import pytest

from agents.guidance.training.courses import parse_course
from agents.guidance.training.evaluate import evaluate_course

WALL = {"id": "w", "kind": "wall", "min": [3.0, -2.0, 0.0], "max": [3.2, 2.0, 2.4]}


def _course(boxes: list[dict]) -> dict:
    nodes = [
        {"id": "S", "position": [1.0, 0.0, 1.0], "kind": "home"},
        {"id": "G1", "position": [2.2, 0.0, 1.0]},
        {"id": "G2", "position": [2.2, 2.6, 1.0]},
        {"id": "G3", "position": [1.0, 2.6, 1.0]},
    ]
    scenario = {
        "name": "tiny",
        "arena": {"min": [-1.0, -3.0, 0.0], "max": [6.0, 4.0, 3.0], "boxes": boxes},
        "uavs": [{"id": "u", "home": {"position": [1.0, 0.0, 0.0]}, "home_node": "S"}],
        "graph": {"nodes": nodes, "edges": [["S", "G1"], ["G1", "G2"], ["G2", "G3"]]},
    }
    return {
        "name": "tiny",
        "leg_time_s": 8.0,
        "scenario": scenario,
        "paths": [{"name": "p", "start": {"position": [1.0, 0.0, 1.0], "yaw": 0.0}, "goals": ["G1", "G2", "G3"]}],
    }


def test_teacher_reaches_every_goal_of_an_open_course() -> None:
    from agents.guidance.training.teacher import blend_teacher

    course = parse_course(_course([]))
    res = evaluate_course(blend_teacher, course, runs=2, depth_shape=(16, 16))
    assert res.attempts == 6
    assert res.goals == 6
    assert res.crashes == res.timeouts == 0
    assert res.mean_time_s > 0 and res.mean_path_m >= 1.0


def test_crash_is_counted_and_the_run_goes_on_from_the_failed_goal() -> None:
    """Full speed ahead into the wall: crash on the first leg, then restarts at the next legs."""
    course = parse_course(_course([WALL]))

    def ram(obs: dict) -> np.ndarray:
        return np.tile([1.0, 0.0, 0.0], (len(obs["state"]), 1))

    res = evaluate_course(ram, course, runs=2, depth_shape=(16, 16))
    assert res.attempts == 6
    assert res.crashes >= 2
    assert res.goals + res.crashes + res.timeouts == 6
    assert set(res.per_goal) == {"p/0", "p/1", "p/2"}


def test_hovering_times_out_every_goal() -> None:
    course = parse_course(_course([]))
    res = evaluate_course(lambda o: np.zeros((len(o["state"]), 3)), course, runs=1, depth_shape=(16, 16))
    assert res.timeouts == 3 and res.goals == 0 and res.success == pytest.approx(0.0)
