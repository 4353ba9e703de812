"""The ground MAVLink endpoint against a real UDP vehicle peer: telemetry, commands, signing."""

from __future__ import annotations

import socket
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs.mavlink_ground import GroundStation, signing_key

pytestmark = pytest.mark.integration

KEY = signing_key("correct horse battery staple")


class _Out:
    def __init__(self) -> None:
        self.buf = b""

    def write(self, data: bytes) -> None:
        self.buf += data


class Vehicle:
    """A minimal vehicle: sends heartbeat + position from its own UDP socket, reads commands."""

    def __init__(self, gcs_port: int, sysid: int, key: bytes | None, autopilot: int = mavlink.MAV_AUTOPILOT_PX4):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(2.0)
        self.gcs = ("127.0.0.1", gcs_port)
        self.out = _Out()
        self.tx = mavlink.MAVLink(self.out, srcSystem=sysid, srcComponent=1)
        self.rx = mavlink.MAVLink(None)
        self.autopilot = autopilot
        if key is not None:
            for m in (self.tx, self.rx):
                m.signing.secret_key = key
                m.signing.timestamp = int((time.time() - 1420070400) * 100_000)
            self.tx.signing.sign_outgoing = True
            self.tx.signing.link_id = 1

    def send(self, msg: object) -> None:
        self.out.buf = b""
        self.tx.send(msg)
        self.sock.sendto(self.out.buf, self.gcs)

    def hello(self) -> None:
        self.send(self.tx.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, self.autopilot, 129, 0, 4))
        self.send(self.tx.local_position_ned_encode(0, 1.0, 2.0, -3.0, 0.1, 0.2, -0.3))
        self.send(self.tx.sys_status_encode(0, 0, 0, 0, 12000, -1, 76, 0, 0, 0, 0, 0, 0))

    def receive(self) -> object:
        data, _ = self.sock.recvfrom(4096)
        return self.rx.parse_buffer(data)[0]

    def close(self) -> None:
        self.sock.close()


def _wait(pred, timeout: float = 3.0) -> bool:
    end = time.time() + timeout
    while time.time() < end:
        if pred():
            return True
        time.sleep(0.01)
    return False


def test_telemetry_in_enu_and_commands_out() -> None:
    with GroundStation(port=0) as gs:
        v = Vehicle(gs.port, sysid=7, key=None)
        try:
            v.hello()
            assert _wait(lambda: 7 in gs.vehicles and gs.vehicles[7].battery is not None)
            veh = gs.vehicles[7]
            assert veh.armed
            assert veh.position == pytest.approx((2.0, 1.0, 3.0))  # NED (1, 2, -3) -> ENU (2, 1, 3)
            assert veh.battery == pytest.approx(0.76)
            assert gs.command("land", 7) == [7]
            msg = v.receive()
            assert msg.get_type() == "COMMAND_LONG" and msg.command == mavlink.MAV_CMD_NAV_LAND
            assert msg.target_system == 7
            gs.command("hold")
            msg = v.receive()
            assert msg.command == mavlink.MAV_CMD_DO_SET_MODE and (msg.param2, msg.param3) == (4, 3)
            gs.command("rtl", 7)
            assert v.receive().command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH
            with pytest.raises(KeyError):
                gs.command("land", 99)
            with pytest.raises(ValueError):
                gs.command("flip", 7)  # type: ignore[arg-type]
        finally:
            v.close()


def test_two_vehicles_share_the_port() -> None:
    with GroundStation(port=0) as gs:
        a, b = Vehicle(gs.port, 1, None), Vehicle(gs.port, 2, None, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)
        try:
            a.hello()
            b.hello()
            assert _wait(lambda: {1, 2} <= set(gs.vehicles))
            assert sorted(gs.command("land")) == [1, 2]
            assert a.receive().target_system == 1
            assert b.receive().target_system == 2
            gs.command("hold", 2)
            assert b.receive().param2 == 17  # ArduPilot BRAKE
        finally:
            a.close()
            b.close()


def test_signing_accepts_the_key_and_rejects_others() -> None:
    with GroundStation(port=0, key=KEY) as gs:
        good = Vehicle(gs.port, 3, KEY)
        bad = Vehicle(gs.port, 4, signing_key("wrong key"))
        plain = Vehicle(gs.port, 5, None)
        try:
            for v in (good, bad, plain):
                v.hello()
            assert _wait(lambda: 3 in gs.vehicles)
            assert _wait(lambda: gs.rejected >= 6)
            assert 4 not in gs.vehicles and 5 not in gs.vehicles
            gs.command("land", 3)
            data, _ = good.sock.recvfrom(4096)
            assert len(data) > 13 and data[2] & mavlink.MAVLINK_IFLAG_SIGNED  # signed frame
            msg = good.rx.parse_buffer(data)[0]  # raises if the signature does not verify
            assert msg.command == mavlink.MAV_CMD_NAV_LAND
        finally:
            for v in (good, bad, plain):
                v.close()


def test_signing_key_forms() -> None:
    hexkey = "ab" * 32
    assert signing_key(hexkey) == bytes.fromhex(hexkey)
    assert len(signing_key("passphrase")) == 32
    with pytest.raises(ValueError):
        signing_key("  ")
    with pytest.raises(ValueError):
        GroundStation(port=0, key=b"short")
