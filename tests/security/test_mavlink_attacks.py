"""MAVLink attacks on the ground station and the SITL vehicle, each one refused.

Spoofed heartbeats, replays from another UDP port, a second component of the vehicle's
system, a forgery signed with the wrong key (with unsigned traffic allowed), a wrong-key
packet with a far-future timestamp, and the events every refusal raises.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from coopsar import mavsign
from gcs.mavlink_ground import GroundStation, MavlinkRejection
from tests.security.helpers import MavSender, wait_for
from tests.sim.sitl.vehicle_proc import sitl_vehicle
from tests.web.conftest import Api, make_settings
from web.server import BackgroundServer

pytestmark = pytest.mark.integration

KEY = mavsign.signing_key("the fleet's key")
WRONG = mavsign.signing_key("an attacker's guess")
YEAR = 365 * 24 * 3600 * 100_000  # signing timestamp units (10 us)


@pytest.fixture
def station() -> Iterator[tuple[GroundStation, list[MavlinkRejection]]]:
    rejected: list[MavlinkRejection] = []
    with GroundStation(port=0, key=KEY, on_reject=rejected.append) as gs:
        yield gs, rejected


def _known(gs: GroundStation, sender: MavSender) -> None:
    sender.heartbeat()
    assert wait_for(lambda: 1 in gs.vehicles)
    assert gs.vehicles[1].address == ("127.0.0.1", sender.port)


def test_spoofed_heartbeat_on_a_default_server_does_not_redirect_commands(tmp_path: Path) -> None:
    """Old code: signing off by default, one unsigned heartbeat took system 1 over."""
    with BackgroundServer(make_settings(tmp_path)) as srv:
        api = Api(srv)
        port = api.get("/api/mavlink").json()["port"]
        key = mavsign.load_or_create_key(srv.settings.data_dir / "mavlink.key", create=False)
        real = MavSender(("127.0.0.1", port), sysid=1, key=key)
        spoofer = MavSender(("127.0.0.1", port), sysid=1)
        try:
            real.heartbeat()
            assert wait_for(lambda: api.get("/api/mavlink").json()["vehicles"])
            spoofer.heartbeat()
            runtime = srv.app.state.runtime
            assert wait_for(lambda: runtime.bus.recent(kind="mavlink_rejected"))
            assert api.post("/api/mavlink/command", {"command": "land"}).json()["sent_to"] == [1]
            got = real.receive()
            assert got and got[0].command == mavlink.MAV_CMD_NAV_LAND
            assert spoofer.receive(timeout=0.5) == []
            event = runtime.bus.recent(kind="mavlink_rejected")[0]
            assert event.data["reason"].startswith("unsigned") and event.data["address"].endswith(str(spoofer.port))
        finally:
            real.close()
            spoofer.close()


def test_a_signed_packet_replayed_from_another_port_is_refused(station) -> None:
    """Old code: one parser per address, so the replay had a fresh replay memory and re-pointed system 1."""
    gs, rejected = station
    real = MavSender(("127.0.0.1", gs.port), key=KEY)
    replayer = MavSender(("127.0.0.1", gs.port))
    try:
        _known(gs, real)
        replayer.send_raw(real.sent[-1])
        assert wait_for(lambda: rejected)
        assert gs.vehicles[1].address == ("127.0.0.1", real.port)
        assert "replayed" in rejected[0].reason and rejected[0].address.endswith(str(replayer.port))
    finally:
        real.close()
        replayer.close()


def test_another_component_never_changes_the_vehicle(station) -> None:
    """Old code: a camera's heartbeat (component 100, same system, even signed) overwrote state and address."""
    gs, _ = station
    autopilot = MavSender(("127.0.0.1", gs.port), compid=1, key=KEY)
    camera = MavSender(("127.0.0.1", gs.port), compid=100, key=KEY)
    try:
        _known(gs, autopilot)
        camera.heartbeat(custom_mode=99, autopilot=mavlink.MAV_AUTOPILOT_GENERIC)
        assert wait_for(lambda: gs.ignored >= 1)
        v = gs.vehicles[1]
        assert v.address == ("127.0.0.1", autopilot.port) and v.custom_mode == 0 and v.compid == 1
    finally:
        autopilot.close()
        camera.close()


def test_wrong_key_is_dropped_even_when_unsigned_is_allowed() -> None:
    """Old code: allow_unsigned also let a packet with a bad signature through."""
    rejected: list[MavlinkRejection] = []
    with GroundStation(port=0, key=KEY, allow_unsigned=True, on_reject=rejected.append) as gs:
        forger = MavSender(("127.0.0.1", gs.port), sysid=9, key=WRONG)
        try:
            forger.heartbeat()
            assert wait_for(lambda: rejected)
            assert 9 not in gs.vehicles and "bad signature" in rejected[0].reason
        finally:
            forger.close()


def test_wrong_key_with_a_future_timestamp_cannot_block_the_vehicle(station) -> None:
    """Old code: the forged timestamp was recorded before the signature check, then every valid packet was 'old'.

    The forgery comes from the vehicle's own address (UDP sources are trivial to spoof on a LAN).
    """
    gs, rejected = station
    now = mavsign.now_timestamp()
    forger = MavSender(("127.0.0.1", gs.port), key=WRONG, timestamp=now + 10 * YEAR)
    real = MavSender(("127.0.0.1", gs.port), key=KEY)
    try:
        real.send_raw(forger.frame(forger.tx.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, 12, 129, 0, 4)))
        assert wait_for(lambda: rejected)
        assert "bad signature" in rejected[0].reason
        _known(gs, real)
        before = gs.vehicles[1].messages
        real.heartbeat()
        assert wait_for(lambda: gs.vehicles[1].messages > before)
    finally:
        forger.close()
        real.close()


def test_unsigned_allowed_frames_cannot_move_a_vehicle() -> None:
    """With allow_unsigned, an unsigned frame from another address is refused, not followed."""
    rejected: list[MavlinkRejection] = []
    with GroundStation(port=0, key=KEY, allow_unsigned=True, on_reject=rejected.append) as gs:
        real = MavSender(("127.0.0.1", gs.port), key=KEY)
        spoofer = MavSender(("127.0.0.1", gs.port))
        try:
            _known(gs, real)
            spoofer.heartbeat()
            assert wait_for(lambda: rejected)
            assert gs.vehicles[1].address == ("127.0.0.1", real.port)
        finally:
            real.close()
            spoofer.close()


def test_rejections_are_coalesced_not_silent(station) -> None:
    """A flood of bad frames yields one report per reason and address per second, with the count."""
    gs, rejected = station
    forger = MavSender(("127.0.0.1", gs.port), key=WRONG)
    try:
        for _ in range(200):
            forger.heartbeat()
        assert wait_for(lambda: gs.rejected == 200)
        assert 1 <= len(rejected) <= 3 and 9 not in gs.vehicles
    finally:
        forger.close()


def test_the_sitl_vehicle_signs_and_ignores_unsigned_commands(tmp_path: Path) -> None:
    """Old code: the SITL link had no signing, so a signed ground station never heard it."""
    key_file = tmp_path / "mavlink.key"
    key = mavsign.load_or_create_key(key_file)
    with sitl_vehicle("--mavlink-key-file", str(key_file)) as info:
        assert info["mavlink"]["signed"] is True
        dest = ("127.0.0.1", info["mavlink"]["port"])
        gcs = MavSender(dest, sysid=255, compid=190, key=key)
        stranger = MavSender(dest, sysid=255, compid=190)
        try:
            stranger.heartbeat(autopilot=mavlink.MAV_AUTOPILOT_INVALID)
            assert stranger.receive_raw(timeout=1.5) is None  # not a peer: no telemetry for strangers
            gcs.heartbeat(autopilot=mavlink.MAV_AUTOPILOT_INVALID)
            data = gcs.receive_raw(timeout=20.0)
            assert data is not None and data[0] == 0xFD and data[2] & mavlink.MAVLINK_IFLAG_SIGNED
            verifier = mavlink.MAVLink(None)
            mavsign.install(verifier, key)
            assert verifier.parse_buffer(data)[0].get_type() != "BAD_DATA"  # verifies with the key
            wrong = mavlink.MAVLink(None)
            wrong.robust_parsing = True
            mavsign.install(wrong, WRONG)
            assert wrong.parse_buffer(data)[0].get_type() == "BAD_DATA"
        finally:
            gcs.close()
            stranger.close()


def test_a_signed_agent_commands_a_signed_vehicle_and_a_keyless_one_cannot(tmp_path: Path) -> None:
    """The agent's Autopilot signs from its first frame; without the key it hears nothing at all."""
    from agents.autopilot import Autopilot, AutopilotConfig, AutopilotError

    key_file = tmp_path / "mavlink.key"
    key = mavsign.load_or_create_key(key_file)
    with sitl_vehicle("--mavlink-key-file", str(key_file)) as info:
        address = f"udpout:127.0.0.1:{info['mavlink']['port']}"
        stranger = Autopilot(AutopilotConfig(address=address, heartbeat_timeout_s=3.0))
        with stranger, pytest.raises(AutopilotError, match="no autopilot heartbeat"):
            stranger.connect()
        with Autopilot(AutopilotConfig(address=address, signing_key=key, heartbeat_timeout_s=30.0)) as ap:
            ap.connect()
            ap.arm()
            assert ap.wait_for(lambda t: t.armed, 10.0, "armed").armed


def test_garbage_datagrams_are_each_refused_and_counted() -> None:
    """Random bytes, truncated and bit-flipped frames: no exception, every datagram refused and counted."""
    import random

    rejected: list[MavlinkRejection] = []
    gs = GroundStation(port=0, key=KEY, on_reject=rejected.append)
    try:
        good = MavSender(("127.0.0.1", gs.port), key=KEY)
        frame = good.frame(good.tx.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, 12, 129, 0, 4))
        good.close()
        r = random.Random(3)
        datagrams = []
        for i in range(3000):
            kind = i % 3
            if kind == 0:
                datagrams.append(bytes(r.randrange(256) for _ in range(r.randrange(1, 300))))
            elif kind == 1:
                datagrams.append(frame[: r.randrange(1, len(frame))])
            else:
                flipped = bytearray(frame)
                flipped[r.randrange(len(flipped))] ^= 1 << r.randrange(8)
                datagrams.append(bytes(flipped))
        for d in datagrams:
            assert gs.feed(d, ("127.0.0.1", 9)) == []
        assert gs.rejected >= len(datagrams) and gs.vehicles == {}
        assert rejected and sum(x.count for x in rejected) <= gs.rejected
    finally:
        gs.stop()
