"""The demo's fault and mission-sequence specs: what parses, and the errors for what does not."""

from __future__ import annotations

import json
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from coopsar.demo.faults import (
    Fault,
    LinkOutage,
    ServerKill,
    parse_fault,
    parse_link_outage,
    parse_missions,
    parse_server_kill,
)
from coopsar.demo.runner import DemoConfig, GraphEditStep


def test_link_outage_parses() -> None:
    assert parse_link_outage("uav1@60:10") == LinkOutage("uav1", 60.0, 10.0, mission=0)
    assert parse_link_outage(" uav2 @ 1.5 : 0.25") == LinkOutage("uav2", 1.5, 0.25)


@pytest.mark.parametrize(
    ("spec", "says"),
    [
        ("uav9@x:y", "T must be a number of seconds, got 'x'"),
        ("uav9@5:y", "D must be a number of seconds, got 'y'"),
        ("uav9@5", "has no ':D' duration"),
        ("uav9", "expected UAV@T:D"),
        ("@5:3", "expected UAV@T:D"),
        ("uav1@5:0", "D must be more than 0 s"),
        ("uav1@-1:3", "finite number of seconds >= 0"),
        ("uav1@inf:3", "finite number of seconds >= 0"),
        ("uav1@5:nan", "finite number of seconds >= 0"),
    ],
)
def test_bad_link_outage_names_flag_and_form(spec: str, says: str) -> None:
    with pytest.raises(ValueError) as err:
        parse_link_outage(spec)
    msg = str(err.value)
    assert msg.startswith("--link-outage") and says in msg and "UAV@T:D" in msg


@given(
    uav=st.from_regex(r"uav[0-9]{1,3}", fullmatch=True),
    at=st.floats(0, 1e6, allow_nan=False),
    d=st.floats(1e-3, 1e6, allow_nan=False),
)
def test_link_outage_round_trips(uav: str, at: float, d: float) -> None:
    assert parse_link_outage(f"{uav}@{at!r}:{d!r}") == LinkOutage(uav, at, d)


@given(st.text(max_size=12))
def test_link_outage_never_crashes_otherwise(text: str) -> None:
    try:
        o = parse_link_outage(text)
    except ValueError as exc:
        assert str(exc).startswith("--link-outage")
    else:
        assert o.uav and math.isfinite(o.at_s) and o.duration_s > 0


def test_server_kill_parses_and_refuses() -> None:
    assert parse_server_kill("45", 2.0) == ServerKill(45.0, 2.0, mission=0)
    with pytest.raises(ValueError, match=r"--kill-server: T must be a number of seconds, got 'soon'"):
        parse_server_kill("soon")
    with pytest.raises(ValueError, match=r"--restart-pause must be a finite number"):
        parse_server_kill("4", -1.0)


def test_kill_agent_and_missions() -> None:
    assert parse_fault("uav2@3") == Fault("uav2", 3)
    with pytest.raises(ValueError, match="--kill-agent: fault task count must be a whole number, got 'x'"):
        parse_fault("uav2@x")
    assert parse_missions("mapping, mapping,delivery") == ("mapping", "mapping", "delivery")
    for bad in ("", "mapping,,delivery", ","):
        with pytest.raises(ValueError, match="--missions: expected mission ids"):
            parse_missions(bad)


def test_config_refuses_faults_outside_the_sequence() -> None:
    with pytest.raises(ValueError, match=r"server kill is anchored to mission 2, but the run has missions 0\.\.1"):
        DemoConfig(missions=("mapping", "delivery"), server_kills=(ServerKill(5.0, mission=2),))
    with pytest.raises(ValueError, match="graph edit before mission 0"):
        DemoConfig(missions=("mapping", "delivery"), edits=(GraphEditStep(0),))
    with pytest.raises(ValueError, match="missions must name at least one"):
        DemoConfig(missions=())


def test_demo_refuses_a_fault_on_an_unknown_uav(tmp_path) -> None:
    from coopsar.demo.runner import Demo, DemoError

    cfg = DemoConfig(missions=("mapping",), link_outages=(LinkOutage("uav9", 1.0, 1.0),), run_dir=tmp_path / "r")
    with pytest.raises(DemoError, match="fault names UAV 'uav9', but the flying UAVs are uav1, uav2"):
        Demo(cfg)
    assert not (tmp_path / "r").exists()


def _cli_config(*argv: str) -> DemoConfig:
    from coopsar.cli.main import build
    from coopsar.demo.cli import _config

    return _config(build().parser.parse_args(["demo", *argv]))


def test_command_line_builds_the_run() -> None:
    cfg = _cli_config(
        "--missions", "mapping,mapping,delivery", "--kill-server", "45", "--restart-pause", "5",
        "--link-outage", "uav1@30:10", "--link-outage", "uav2@90:5", "--kill-agent", "uav2@3",
    )  # fmt: skip
    assert cfg.missions == ("mapping", "mapping", "delivery")
    assert cfg.server_kills == (ServerKill(45.0, 5.0, mission=0),)
    assert cfg.link_outages == (LinkOutage("uav1", 30.0, 10.0), LinkOutage("uav2", 90.0, 5.0))
    assert cfg.fault == Fault("uav2", 3, mission="mapping", index=0)
    assert _cli_config().missions == ("mapping", "delivery")
    assert _cli_config("--mission", "delivery").missions == ("delivery",)
    with pytest.raises(ValueError, match="give --mission or --missions, not both"):
        _cli_config("--mission", "mapping", "--missions", "mapping,delivery")


def test_command_line_reports_a_bad_spec(capsys: pytest.CaptureFixture[str]) -> None:
    from coopsar.cli.main import build

    args = build().parser.parse_args(["demo", "--link-outage", "uav9@x:y", "--json"])
    assert args.func(args) == 1
    out, err = capsys.readouterr()
    report = json.loads(out)
    assert report["ok"] is False and report["missions"] == []
    assert report["failure"].startswith("--link-outage: T must be a number of seconds, got 'x'")
    assert "demo failed: --link-outage: T must be a number of seconds, got 'x'" in err


def test_autopilot_profile_reaches_the_vehicles() -> None:
    assert _cli_config().extra_vehicle_args == ("--firmware", "px4")
    assert _cli_config("--autopilot", "ardupilot").extra_vehicle_args == ("--firmware", "ardupilot")
    with pytest.raises(SystemExit):
        _cli_config("--autopilot", "betaflight")
