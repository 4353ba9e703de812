"""Fly a course with the deployed stack: ``coopsar eval guidance --stack deployed``.

The same protocol as the bare policy's evaluation (:func:`agents.guidance.training.evaluate.evaluate_course`):
every run flies every path of the course, each goal is one attempt with three outcomes
(goal, crash, timeout after ``leg_time_s``), and after a crash or a time-out the UAV starts
again hovering at the failed goal, facing the next one, so every run makes one attempt per
goal. What flies differs: the policy, the safety layer and the path follower, run by the
agent's own loop in lock step with the simulator (:class:`agents.lockstep.LockstepFlight`).
Each leg is one assignment of the two-node path ``start -> goal`` (a mapping task, flown
through as the server's mapping assignments are), and a goal counts when the loop reports
arrival (the path follower's pass radius, 0.4 m horizontally and its z tolerance), not the
bare evaluation's 0.3 m sphere.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from agents.guidance.training.courses import Course, Leg
from agents.guidance.training.evaluate import CourseResult
from agents.lockstep import FlightConfig, LockstepFlight


@dataclass
class _Tally:
    """Running sums of one evaluation, beside the :class:`CourseResult` counts."""

    times: list[float]
    paths: list[float]
    emergency_ticks: int = 0
    min_margin: float = math.inf


def evaluate_deployed(
    course: Course,
    policy: Any,
    depth_shape: tuple[int, int] | None,
    runs: int = 20,
    seed: int = 10_000,
    cfg: FlightConfig | None = None,
) -> CourseResult:
    """Fly ``runs`` runs of every path of ``course`` with the deployed stack."""
    cfg = cfg or FlightConfig()
    res = CourseResult()
    tally = _Tally([], [])
    for pname, legs in course.paths.items():
        res.attempts += runs * len(legs)
        for r in range(runs):
            k, restart = 0, 0
            while k < len(legs):
                run_seed = seed + 1000 * restart + 37 * r
                k = _fly_from(course, pname, legs, k, run_seed, policy, depth_shape, cfg, res, tally)
                restart += 1
    res.mean_time_s = float(np.mean(tally.times)) if tally.times else float("nan")
    res.mean_path_m = float(np.mean(tally.paths)) if tally.paths else float("nan")
    res.emergency_ticks = tally.emergency_ticks
    res.min_margin_m = round(tally.min_margin, 3)
    return res


def _fly_from(
    course: Course,
    pname: str,
    legs: list[Leg],
    k: int,
    seed: int,
    policy: Any,
    depth_shape: tuple[int, int] | None,
    cfg: FlightConfig,
    res: CourseResult,
    tally: _Tally,
) -> int:
    """Fly legs ``k, k+1, ...`` of one path from a fresh start at leg ``k``; the next leg to restart at."""
    rng = np.random.default_rng(seed)
    leg0 = legs[k]
    yaw = float(rng.uniform(-math.pi, math.pi)) if k == 0 else _heading(leg0.start, leg0.goal, leg0.start_yaw)
    flight = LockstepFlight(course.scenario, leg0.start, yaw, policy, depth_shape, seed, cfg)
    try:
        for j in range(k, len(legs)):
            key = f"{pname}/{j}"
            flight.assign([(f"{pname}/{j - 1}" if j else "start", legs[j].start), (key, legs[j].goal)], task=key)
            done, path_m, prev = len(flight.loop.tasks_done), 0.0, flight.position
            outcome, t0 = "timeout", flight.t
            while flight.t - t0 < course.leg_time_s - 0.5 * flight.dt:  # vehicle time: late ticks count too
                flight.tick()
                path_m += float(np.linalg.norm(flight.position - prev))
                prev = flight.position
                if flight.collided:
                    outcome = "crash"
                    break
                if len(flight.loop.tasks_done) > done:
                    outcome = "goal"
                    break
            res.per_goal.setdefault(key, 0)
            if outcome == "goal":
                res.goals += 1
                res.per_goal[key] += 1
                tally.times.append(flight.t - t0)
                tally.paths.append(path_m)
                continue
            if outcome == "crash":
                res.crashes += 1
            else:
                res.timeouts += 1
            return j + 1
        return len(legs)
    finally:
        tally.emergency_ticks += flight.emergency_ticks()
        tally.min_margin = min(tally.min_margin, flight.min_margin)


def _heading(a: tuple[float, float, float], b: tuple[float, float, float], default: float) -> float:
    dx, dy = b[0] - a[0], b[1] - a[1]
    return math.atan2(dy, dx) if dx * dx + dy * dy > 1e-9 else default
