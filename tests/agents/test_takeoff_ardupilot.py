"""The onboard loop's GUIDED take-off on the SITL's ArduCopter-like profile, checked against ground truth.

A real vehicle process (``coopsar sim vehicle --firmware ardupilot``, sensors on), the real
sensor source and altitude filter, a scripted ground station. The take-off must end at the
requested height (truth, not the agent's own estimate), without the altitude filter inventing
a floor level on the way, and the UAV must then reach its first node: in the demo the old
blocking take-off (0.5 m on the vehicle's drifting SLAM estimate, the loop frozen meanwhile)
left a UAV 0.3 m off its cruise height, unable to reach any node.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest
from pydantic import BaseModel

from agents.altitude import AltitudeFilter
from agents.autopilot import Autopilot, AutopilotConfig
from agents.guidance.policy import ApfPolicy
from agents.link import GcsLink, LinkConfig
from agents.loop import EventLog, LoopConfig, OnboardLoop
from agents.safety import SafetyLayer
from agents.sensors import SimSensorSource
from coopsar import protocol as P
from sim.channel import SensorSubscriber
from tests.agents.ws_server import ScriptedServer

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]

CRUISE_Z = 1.0
TOLERANCE = 0.15
"""Truth height error allowed once airborne, metres (the loop calls a take-off done within 0.1)."""


class TruthLog:
    """Reads the vehicle's ground-truth position off its sensor channel (evaluation only)."""

    def __init__(self, address: str) -> None:
        self.sub = SensorSubscriber(address, connect_timeout_s=10.0)
        self.samples: list[tuple[float, np.ndarray]] = []
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            b = self.sub.read_bundle(0.2, latest=True)
            if b is None:
                continue
            truth = b.messages.get("truth")
            if truth is not None:
                self.samples.append((float(b.stamp), np.asarray(truth.arrays["pos"], dtype=np.float64).copy()))

    def z_since(self, t: float) -> list[float]:
        return [float(p[2]) for s, p in list(self.samples) if s >= t]

    def close(self) -> None:
        self._stop.set()
        self.thread.join(2)
        self.sub.close()


@pytest.fixture
def vehicle() -> Iterator[dict]:
    argv = [sys.executable, "-m", "coopsar", "sim", "vehicle", "--scenario", "sapience", "--uav", "uav1"]
    argv += ["--mavlink", "udpin:127.0.0.1:0", "--sensors", "127.0.0.1:0", "--firmware", "ardupilot", "--seed", "3"]
    argv += ["--mavlink-unsigned"]  # this test is about the take-off, not signing (tests/security covers it)
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, text=True, start_new_session=True)
    try:
        yield json.loads(proc.stdout.readline())
    finally:
        proc.terminate()
        proc.wait(10)


def test_guided_take_off_reaches_the_requested_height_and_the_first_node(vehicle: dict) -> None:
    mav_port = vehicle["mavlink"]["port"]
    sensors_at = f"{vehicle['sensors']['host']}:{vehicle['sensors']['port']}"
    truth = TruthLog(sensors_at)
    server = ScriptedServer()
    pending = [
        P.Assignment(
            assignment_id=1,
            mission_id="m",
            task="T1",
            path=[
                P.PathPoint(node="H1", position=(0.0, 0.0, CRUISE_Z)),
                P.PathPoint(node="T1", position=(2.6, 0.15, CRUISE_Z)),
            ],
            speed=0.5,
        )
    ]

    def reply(msg: BaseModel) -> list[BaseModel]:
        if isinstance(msg, P.TaskRequest) and pending:
            return [pending.pop(0).model_copy(update={"request_id": msg.request_id})]
        return []

    server.reply = reply
    ap = Autopilot(AutopilotConfig(address=f"udpout:127.0.0.1:{mav_port}", heartbeat_timeout_s=30))
    sensors = SimSensorSource(sensors_at)
    link = GcsLink(LinkConfig(url=server.url, uav_id="uav1", token="secret", backoff_max_s=0.3))
    events = EventLog("uav1", stream=open("/dev/null", "w"))  # noqa: SIM115
    altitude = AltitudeFilter(home_floor_z=0.0)
    loop = None
    try:
        ap.connect(10)
        assert ap.firmware == "ardupilot"
        link.start()
        loop = OnboardLoop(LoopConfig(uav_id="uav1"), ap, link, sensors, ApfPolicy(), SafetyLayer(), altitude, events)
        thread = threading.Thread(target=loop.run, daemon=True)
        thread.start()

        def first(kind: str) -> dict | None:
            return next((e for e in events.events if e["event"] == kind), None)

        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and first("arrived") is None and first("takeoff_failed") is None:
            time.sleep(0.2)
        kinds = [e["event"] for e in events.events]
        assert first("takeoff_failed") is None, kinds
        (nav,) = [e for e in events.events if e["event"] == "guided_takeoff"]
        assert abs(nav["altitude"] - CRUISE_Z) < 0.1  # the whole climb, from a rest height near 0
        airborne = first("airborne")
        assert airborne is not None, kinds
        settled = truth.z_since(airborne["t"] + 1.0)[:20]  # the second after the hand-over to velocity control
        assert settled and max(abs(z - CRUISE_Z) for z in settled) < TOLERANCE, settled
        assert altitude.level_changes == 0 and altitude.floor_z == 0.0  # no floor invented on the way up
        assert first("arrived") is not None and first("arrived")["node"] == "T1", kinds
    finally:
        if loop is not None:
            loop.stop()
        link.close()
        ap.close()
        sensors.close()
        truth.close()
        server.close()
