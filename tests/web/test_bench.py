"""``coopsar bench server --dashboards K`` against a real ``coopsar serve`` process."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from web.bench import main, run_fleet


@pytest.mark.slow  # a server process, a scene (viser) and 2 s of load: about a minute on the shared box
def test_dashboards_read_the_live_feed_while_the_links_load_the_server(tmp_path: Path) -> None:
    r = run_fleet(2, 2.0, 10.0, 1.0, tmp_path, dashboards=2)
    assert r.error is None, r.error
    assert r.dashboards == 2 and r.dashboard_errors == []
    # Two events websockets get every telemetry frame and event: far more than nothing.
    assert r.dashboard_events_msg_s > 1.0
    assert r.requests > 0 and r.held_ratio > 0.5


def test_negative_dashboards_is_refused_before_anything_starts(capsys) -> None:
    args = argparse.Namespace(uavs="2", duration=1.0, rate=1.0, request_period=1.0, json=True, dashboards=-1)
    assert main(args) == 2
    assert "--dashboards must be 0 or more, got -1" in capsys.readouterr().err
