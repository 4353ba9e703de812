"""Fly a policy through a course, the paper's way: R runs over the course's goals.

Protocol (``coopsar eval guidance``): every run flies every path of the course from its
start (random initial yaw, its own sensor-noise seed). Each goal is one attempt with three
outcomes: *goal* (within the course's goal radius), *crash* (the UAV's sphere touched a
box) or *timeout* (``leg_time_s`` without reaching it). After a crash or a time-out the UAV
is put back at the failed goal, hovering and facing the next one, and the run goes on, so
every run makes exactly one attempt per goal (20 runs x 16 goals = the paper's 320).

All runs of a course fly at once in :class:`sim.envs.BatchedGuidanceEnv` copies: one
batched env per restart point, so a crash costs only the rest of that run's legs.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np
from numpy.typing import NDArray

from agents.guidance.training.courses import Course, Leg

ActFn = Callable[[dict[str, NDArray[np.float32]]], NDArray[np.float64]]


@dataclass
class CourseResult:
    """Outcome counts and flight figures of one policy on one course.

    Attributes:
        attempts: goals attempted (runs x goals).
        goals, crashes, timeouts: outcome counts.
        mean_time_s: mean flight time of the reached legs, seconds.
        mean_path_m: mean flown path length of the reached legs, metres.
        per_goal: goals reached per goal index (summed over runs), keyed ``path/index``.
        emergency_ticks: deployed stack only: control ticks the safety layer's emergency
            back-off changed the command.
        min_margin_m: deployed stack only: the smallest distance between the UAV's sphere and a box.
    """

    attempts: int = 0
    goals: int = 0
    crashes: int = 0
    timeouts: int = 0
    mean_time_s: float = float("nan")
    mean_path_m: float = float("nan")
    per_goal: dict[str, int] = field(default_factory=dict)
    emergency_ticks: int | None = None
    min_margin_m: float | None = None

    @property
    def success(self) -> float:
        return self.goals / self.attempts if self.attempts else 0.0

    @property
    def crash_rate(self) -> float:
        return self.crashes / self.attempts if self.attempts else 0.0

    def to_dict(self) -> dict:
        d = asdict(self)
        d["success"] = self.success
        d["crash_rate"] = self.crash_rate
        return d


def _heading(a: tuple[float, float, float], b: tuple[float, float, float], default: float) -> float:
    dx, dy = b[0] - a[0], b[1] - a[1]
    return math.atan2(dy, dx) if dx * dx + dy * dy > 1e-9 else default


def evaluate_course(
    act: ActFn,
    course: Course,
    runs: int = 20,
    seed: int = 10_000,
    depth_shape: tuple[int, int] = (24, 32),
    sensor_noise: bool = True,
) -> CourseResult:
    """Fly ``runs`` runs of every path of ``course`` with ``act`` (batched observations -> actions)."""
    from sim.envs import BatchedGuidanceEnv, GoalSequence, GuidanceEnvConfig

    threads = _torch_threads()
    dt = 0.1
    leg_steps = round(course.leg_time_s / dt)
    res = CourseResult()
    times: list[float] = []
    paths: list[float] = []
    for pname, legs in course.paths.items():
        n_legs = len(legs)
        res.attempts += runs * n_legs
        # queue of (run, first leg index) still to fly
        pending: list[tuple[int, int]] = [(r, 0) for r in range(runs)]
        round_no = 0
        while pending:
            by_leg: dict[int, list[int]] = {}
            for r, k in pending:
                by_leg.setdefault(k, []).append(r)
            pending = []
            for k, run_ids in sorted(by_leg.items()):
                leg0: Leg = legs[k]
                yaw = None if k == 0 else _heading(leg0.start, leg0.goal, leg0.start_yaw)
                goals = tuple(leg.goal for leg in legs[k:])
                cfg = GuidanceEnvConfig(
                    scenario=course.scenario,
                    depth_shape=depth_shape,
                    dt=dt,
                    horizon=leg_steps * len(goals) + 1,
                    goal_tolerance=course.goal_radius,
                    goals=GoalSequence(start=leg0.start, goals=goals, start_yaw=yaw),
                    sensor_noise=sensor_noise,
                )
                env = BatchedGuidanceEnv(len(run_ids), cfg, autoreset_mode="Disabled")
                _restore_threads(threads)
                seeds = [seed + 1000 * round_no + 37 * r + 7919 * k for r in run_ids]
                obs, info = env.reset(seed=seeds)
                n = len(run_ids)
                alive = np.ones(n, bool)
                leg_t = np.zeros(n, np.int64)
                leg_len = np.zeros(n)
                cur = np.full(n, k)
                prev_pos = env.quad.pos.copy()
                while alive.any():
                    a = np.asarray(act(obs), np.float64)
                    a[~alive] = 0.0
                    obs, _r, term, trunc, info = env.step(a)
                    pos = env.quad.pos
                    leg_len += np.where(alive, np.linalg.norm(pos - prev_pos, axis=1), 0.0)
                    prev_pos = pos.copy()
                    leg_t += alive
                    for j in np.flatnonzero(alive):
                        key = f"{pname}/{cur[j]}"
                        if info["reached"][j]:
                            res.goals += 1
                            res.per_goal[key] = res.per_goal.get(key, 0) + 1
                            times.append(leg_t[j] * dt)
                            paths.append(float(leg_len[j]))
                            leg_t[j], leg_len[j] = 0, 0.0
                            cur[j] += 1
                            if cur[j] >= n_legs:
                                alive[j] = False
                        elif info["collided"][j] or leg_t[j] >= leg_steps or trunc[j]:
                            if info["collided"][j]:
                                res.crashes += 1
                            else:
                                res.timeouts += 1
                            res.per_goal.setdefault(key, 0)
                            alive[j] = False
                            if cur[j] + 1 < n_legs:
                                pending.append((run_ids[j], int(cur[j]) + 1))
                    if term.any():
                        alive &= ~term
                env.close()
            round_no += 1
    res.mean_time_s = float(np.mean(times)) if times else float("nan")
    res.mean_path_m = float(np.mean(paths)) if paths else float("nan")
    return res


def _torch_threads() -> int | None:
    import sys

    torch = sys.modules.get("torch")
    return torch.get_num_threads() if torch is not None else None


def _restore_threads(n: int | None) -> None:
    """Undo numba's OpenMP reset of the process-wide thread count (see ``agents.guidance.training.cli``)."""
    import sys

    torch = sys.modules.get("torch")
    if torch is not None and n is not None and torch.get_num_threads() != n:
        torch.set_num_threads(n)


def apf_act(obs: dict[str, NDArray[np.float32]]) -> NDArray[np.float64]:
    """The APF controller on batched observations."""
    from agents.guidance.policy import ApfPolicy

    return ApfPolicy().act_batch(obs["depth"], obs["scan"], obs["state"])


def policy_act(policy: object) -> ActFn:
    """Wrap a :class:`agents.guidance.policy.GuidancePolicy` for :func:`evaluate_course`."""

    def act(obs: dict[str, NDArray[np.float32]]) -> NDArray[np.float64]:
        return policy.act_batch(obs["depth"], obs["scan"], obs["state"])  # type: ignore[attr-defined]

    return act


def format_results(rows: dict[str, CourseResult], course: str, runs: int) -> str:
    lines = [
        f"course {course}: {runs} runs",
        f"{'controller':24s} {'attempts':>8s} {'goals':>6s} {'crashes':>7s} {'timeouts':>8s} "
        f"{'success':>8s} {'crash %':>7s} {'time s':>7s} {'path m':>7s}",
    ]
    for name, r in rows.items():
        lines.append(
            f"{name:24s} {r.attempts:8d} {r.goals:6d} {r.crashes:7d} {r.timeouts:8d} "
            f"{100 * r.success:7.1f}% {100 * r.crash_rate:6.2f}% {r.mean_time_s:7.2f} {r.mean_path_m:7.2f}"
        )
    return "\n".join(lines)
