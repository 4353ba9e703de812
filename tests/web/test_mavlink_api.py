"""MAVLink beside the drone link: vehicle telemetry in /api/uavs, commands over MAVLink from REST."""

from __future__ import annotations

import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from coopsar.mavsign import load_or_create_key
from tests.gcs.test_mavlink_ground import Vehicle
from tests.web.conftest import Api

pytestmark = pytest.mark.integration


def test_vehicle_telemetry_and_commands(api: Api) -> None:
    port = api.get("/api/mavlink").json()["port"]
    # Signed by default: the server made its key file in the data directory on start.
    key = load_or_create_key(api.srv.settings.data_dir / "mavlink.key", create=False)
    v = Vehicle(port, sysid=1, key=key)
    try:
        v.hello()
        uav1 = None
        end = time.time() + 5
        while time.time() < end:
            uav1 = {u["id"]: u for u in api.get("/api/uavs").json()}["uav1"]
            if uav1["mavlink"] and uav1["mavlink"]["battery"] is not None:
                break
            time.sleep(0.05)
        assert uav1 and uav1["mavlink"]["position"] == pytest.approx([2.0, 1.0, 3.0])
        r = api.post("/api/uavs/uav1/command", {"command": "return_home", "via": "mavlink"})
        assert r.status_code == 200 and r.json()["mavlink"] is True
        assert v.receive().command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH
        r = api.post("/api/mavlink/command", {"command": "hold"})
        assert r.json()["sent_to"] == [1]
        assert v.receive().command == mavlink.MAV_CMD_DO_SET_MODE
        r = api.post("/api/uavs/land-all", {"confirm": "LAND ALL", "via": "mavlink"})
        assert r.json()["mavlink"] == [1]
        assert v.receive().command == mavlink.MAV_CMD_NAV_LAND
        assert api.post("/api/mavlink/command", {"command": "land", "sysid": 42}).status_code == 404
    finally:
        v.close()
