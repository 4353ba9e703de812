"""The agent's autopilot client flying the SITL's ArduCopter-like profile (a real process).

ArduCopter ignores velocity setpoints on the ground, so the client follows GUIDED with a
NAV_TAKEOFF; it sends SET_GPS_GLOBAL_ORIGIN on connect (non-GPS flight needs an EKF origin).
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator

import numpy as np
import pytest

from agents.autopilot import Autopilot, AutopilotConfig

pytestmark = pytest.mark.integration

ORIGIN = (10.0, 20.0, 100.0)


@pytest.fixture
def ardupilot() -> Iterator[Autopilot]:
    argv = [sys.executable, "-m", "coopsar", "sim", "vehicle", "--scenario", "sapience", "--uav", "uav1"]
    argv += ["--mavlink", "udpin:127.0.0.1:0", "--sensors", "none", "--firmware", "ardupilot", "--speed", "2"]
    argv += ["--mavlink-unsigned"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, text=True, start_new_session=True)
    try:
        port = json.loads(proc.stdout.readline())["mavlink"]["port"]
        ap = Autopilot(
            AutopilotConfig(
                address=f"udpout:127.0.0.1:{port}", heartbeat_timeout_s=30, time_scale=2.0, gps_origin=ORIGIN
            )
        )
        try:
            yield ap
        finally:
            ap.close()
    finally:
        proc.terminate()
        proc.wait(10)


def test_guided_take_off_fly_and_land(ardupilot: Autopilot) -> None:
    ap = ardupilot
    seen: list[object] = []
    ap.on_message(lambda m: seen.append(m) if m.get_type() in ("GPS_GLOBAL_ORIGIN", "GLOBAL_POSITION_INT") else None)
    ap.connect()
    assert ap.firmware == "ardupilot"
    start = ap.wait_for(lambda t: bool(np.all(np.isfinite(t.position))), 10.0, "a position").position
    ap.arm()
    ap.start_offboard()  # GUIDED, then NAV_TAKEOFF (velocity alone would not lift it)
    tel = ap.telemetry()
    assert tel.mode == "GUIDED" and tel.in_air and tel.position[2] > start[2] + 0.4
    ap.set_velocity((0.5, 0.0, 0.3), 0.0)
    ap.wait_for(lambda t: t.position[0] > start[0] + 0.8, 15.0, "flying east in GUIDED")
    ap.land()
    ap.wait_for(lambda t: t.landed, 30.0, "touchdown")
    origins = [m for m in seen if m.get_type() == "GPS_GLOBAL_ORIGIN"]
    assert origins and origins[-1].latitude == round(ORIGIN[0] * 1e7)  # the default may come first
    gp = [m for m in seen if m.get_type() == "GLOBAL_POSITION_INT"][-1]
    assert abs(gp.lat - 100_000_000) < 1000 and abs(gp.lon - 200_000_000) < 1000
