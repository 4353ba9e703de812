"""``coopsar sim vehicle`` refuses bad input clearly; ``coopsar bench sim --json`` prints one object."""

from __future__ import annotations

import json

import pytest

from coopsar.cli.main import main


def test_vehicle_unknown_uav(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["sim", "vehicle", "--scenario", "sapience", "--uav", "nope", "--sensors", "none"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "unknown UAV 'nope'" in err and "uav1" in err


def test_vehicle_bad_addresses_and_scenario(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "vehicle", "--scenario", "sapience", "--uav", "uav1", "--mavlink", "serial:/dev/x"]) == 2
    assert "MAVLink address" in capsys.readouterr().err
    assert main(["sim", "vehicle", "--scenario", "/nonexistent/f.json", "--uav", "uav1"]) == 2
    assert "cannot read file" in capsys.readouterr().err
    assert main(["sim", "vehicle", "--scenario", "sapience", "--uav", "uav1", "--speed", "0"]) == 2
    assert "speed" in capsys.readouterr().err
    with pytest.raises(SystemExit, match="depth-shape"):
        main(["sim", "vehicle", "--scenario", "sapience", "--uav", "uav1", "--depth-shape", "big"])


def test_bench_json(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["bench", "sim", "--json", "--envs", "2", "--steps", "2", "--async-envs", "2", "--async-steps", "2"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert {"a", "b", "c", "ratio_a_over_c"} <= set(out)
