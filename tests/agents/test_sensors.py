"""The simulation sensor adapter over a real loopback channel: a reader that fell behind keeps the motion."""

from __future__ import annotations

import time

import numpy as np
import pytest

from agents.sensors import SimSensorSource
from sim.channel import SensorPublisher


def _tick(pub: SensorPublisher, seq: int, t: float, vz: float, complete: bool = True) -> None:
    pub.publish("imu", seq, t, {"vz": np.array([vz]), "attitude": np.zeros(3)})
    pub.publish("slam", seq, t, {"pose": np.array([1.0, 2.0, 0.5 + vz * t, 0.0])})
    pub.publish("truth", seq, t, {"pos": np.zeros(3)}, truth=True)
    if complete:
        pub.publish("depth", seq, t, {"depth": np.ones((4, 6), dtype=np.float32)})
        pub.publish("scan", seq, t, {"ranges": np.full(72, 3.0)})
        pub.publish("down", seq, t, {"depth": np.full((4, 6), 1.5, dtype=np.float32)})
    pub.end_tick(seq, t)


@pytest.fixture
def channel():
    pub = SensorPublisher("127.0.0.1", 0)
    src = SimSensorSource(pub.address, connect_timeout_s=5.0)
    deadline = time.monotonic() + 5
    while pub.subscribers == 0 and time.monotonic() < deadline:
        time.sleep(0.01)
    yield pub, src
    src.close()
    pub.close()


def _settle() -> None:
    time.sleep(0.3)  # loopback delivery to the subscriber's thread


def test_skipped_ticks_are_integrated_into_the_next_frame(channel) -> None:
    pub, src = channel
    _tick(pub, 0, 0.0, 0.3)
    first = src.read(5.0)
    assert first is not None and first.imu_dz is None  # nothing to integrate from yet
    for k in range(1, 10):  # 0.9 s the agent did not read: a late control tick
        _tick(pub, k, 0.1 * k, 0.3 if k < 5 else -0.2)
    _settle()
    frame = src.read(5.0)
    assert frame is not None and frame.t == pytest.approx(0.9)
    # trapezoid over the ten samples: 0.3 m/s for 0.4 s, one mixed step, -0.2 m/s for 0.4 s
    assert frame.imu_dz == pytest.approx(0.3 * 0.4 + 0.5 * (0.3 - 0.2) * 0.1 - 0.2 * 0.4)
    assert frame.imu_vz == pytest.approx(-0.2)
    assert src.skipped == 8
    _tick(pub, 10, 1.0, -0.2)
    _settle()
    nxt = src.read(5.0)
    assert nxt is not None and nxt.imu_dz == pytest.approx(-0.02)  # one interval, nothing counted twice


def test_an_incomplete_newest_tick_falls_back_to_the_last_complete_one(channel) -> None:
    pub, src = channel
    _tick(pub, 0, 0.0, 0.5)
    assert src.read(5.0) is not None
    _tick(pub, 1, 0.1, 0.5)
    _tick(pub, 2, 0.2, 0.5, complete=False)  # its motion belongs to the next frame
    _settle()
    frame = src.read(5.0)
    assert frame is not None and frame.t == pytest.approx(0.1) and frame.imu_dz == pytest.approx(0.05)
    assert src.incomplete == 1
    _tick(pub, 3, 0.3, 0.5)
    _settle()
    nxt = src.read(5.0)
    assert nxt is not None and nxt.t == pytest.approx(0.3) and nxt.imu_dz == pytest.approx(0.1)
