"""The deployed stack's course evaluation: the agent's own loop flies the legs, counts add up."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from agents.guidance.training.courses import COURSES_DIR, parse_course
from agents.guidance.training.deployed import evaluate_deployed
from agents.lockstep import FlightConfig, load_policy
from tests.agents.guidance.training.test_evaluate import _course

ROOT = Path(__file__).resolve().parents[4]


@pytest.mark.slow
def test_the_loop_flies_an_open_course_goal_by_goal() -> None:
    course = parse_course(_course([]))
    policy, shape = load_policy("apf")
    res = evaluate_deployed(course, policy, shape, runs=1, cfg=FlightConfig(policy="apf"))
    assert (res.attempts, res.goals, res.crashes, res.timeouts) == (3, 3, 0, 0)
    assert set(res.per_goal) == {"p/0", "p/1", "p/2"}
    assert res.mean_path_m > 1.0 and res.min_margin_m is not None and res.min_margin_m > 0.5


def test_a_leg_that_times_out_restarts_at_its_goal() -> None:
    data = _course([])
    data["leg_time_s"] = 0.3  # too short for any leg: every goal is one timeout, each from a fresh start
    course = parse_course(data)
    policy, shape = load_policy("apf")
    res = evaluate_deployed(course, policy, shape, runs=2, cfg=FlightConfig(policy="apf"))
    assert (res.attempts, res.goals, res.crashes, res.timeouts) == (6, 0, 0, 6)
    assert res.per_goal == {"p/0": 0, "p/1": 0, "p/2": 0}


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "coopsar", "eval", "guidance", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=ROOT)


def test_cli_names_the_wrong_kind_of_file() -> None:
    r = _cli("--course", "scenarios/demo.json")
    assert r.returncode == 2 and "is a scenario file, not a course" in r.stderr and "pydantic" not in r.stderr
    r = _cli("--scenario", str(COURSES_DIR / "validation.json"))
    assert r.returncode == 2 and "is a guidance course file, not a scenario" in r.stderr


@pytest.mark.slow
def test_cli_deployed_stack_on_a_generated_building_prints_json() -> None:
    r = _cli("--scenario", "rooms:7", "--stack", "deployed", "--runs", "1", "--goals", "1", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["stack"] == "deployed" and out["scenario"] == "rooms:7"
    [row] = out["results"].values()
    assert row["attempts"] == 1 and row["goals"] + row["crashes"] + row["timeouts"] == 1


def test_late_ticks_fly_on_with_the_stale_setpoint_then_hover() -> None:
    """A starved agent (FlightConfig.late_tick_*): the vehicle flies the last setpoint for at most
    ``stale_hover_s``, then hovers, while the loop misses ticks; the leg is still flown and timed
    in vehicle time."""
    course = parse_course(_course([]))
    policy, shape = load_policy("apf")
    cfg = FlightConfig(policy="apf", late_tick_p=0.3, late_tick_max_s=1.3)
    on_time = evaluate_deployed(course, policy, shape, runs=1, cfg=FlightConfig(policy="apf"))
    late = evaluate_deployed(course, policy, shape, runs=1, cfg=cfg)
    assert (late.attempts, late.goals, late.crashes) == (3, 3, 0)
    assert late.mean_time_s > on_time.mean_time_s  # the missed ticks cost vehicle time, and it is counted


def test_late_tick_settings_are_checked() -> None:
    with pytest.raises(ValueError, match="late_tick_p"):
        FlightConfig(late_tick_p=1.5)
    with pytest.raises(ValueError, match="at least two control ticks"):
        FlightConfig(late_tick_p=0.2, late_tick_max_s=0.05)
    r = _cli("--scenario", "demo", "--stack", "deployed", "--late-ticks", "0.3")
    assert r.returncode == 2 and "expected P:MAX_S" in r.stderr
    r = _cli("--scenario", "demo", "--late-ticks", "0.3:1.0")
    assert r.returncode == 2 and "needs --stack deployed" in r.stderr
