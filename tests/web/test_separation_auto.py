"""``separation_guard="auto"`` with two UAVs: on only while a UAV flies a leg planned with an unresolved conflict."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

from coopsar import protocol as proto
from coopsar.graph import WaypointGraph
from coopsar.scenario import Scenario
from gcs.separation import SeparationConfig
from tests.gcs.mission.conftest import Rig
from web.separation import SeparationGuard


def test_two_uavs_are_guarded_while_one_flies_an_unresolved_leg(sapience: Scenario, tmp_path: Path) -> None:
    rig = Rig(sapience, WaypointGraph(sapience), tmp_path / "gcs.db")
    m = rig.mission("mapping")
    runtime = SimpleNamespace(bus=rig.bus, active=m, scenario=sapience, held=set())
    guard = SeparationGuard(runtime, SeparationConfig(), mode="auto")  # type: ignore[arg-type]
    for u in ("uav1", "uav2"):
        m.set_online(u, True)
    first = dict(m.start())
    assert not guard.enabled  # two UAVs, every conflict resolved

    leg = m.current("uav2")
    rig.bus.publish("conflict_unresolved", m.id, "uav2", remaining=["vertex conflict"], hold_s=0.0, path=leg.nodes)
    assert guard.enabled
    rig.bus.publish("conflict_unresolved", m.id, "uav1", remaining=["x"], hold_s=0.0, path=["H1", "T9"])
    assert guard.enabled  # uav1 never flew that path; uav2's leg still counts

    m.handle_reached("uav2", proto.Reached(assignment_id=leg.id, node=leg.nodes[-1]))
    assert m.current("uav2") is None or m.current("uav2").id != first["uav2"].assignment_id
    assert not guard.enabled  # that leg is over

    off = SeparationGuard(runtime, SeparationConfig(), mode="off")  # type: ignore[arg-type]
    rig.bus.publish("conflict_unresolved", m.id, "uav1", remaining=["x"], hold_s=0.0, path=m.current("uav1").nodes)
    assert guard.enabled and not off.enabled


def test_a_hold_is_let_go_when_guarding_ends(sapience: Scenario, tmp_path: Path) -> None:
    """The unresolved leg ends while the guard holds the other UAV: it is resumed, not left hovering."""
    rig = Rig(sapience, WaypointGraph(sapience), tmp_path / "gcs.db")
    m = rig.mission("mapping")
    sent: list[tuple[str, str]] = []
    runtime = SimpleNamespace(
        bus=rig.bus,
        active=m,
        scenario=sapience,
        held=set(),
        live={},
        links={"uav1": "link1", "uav2": "link2"},
        send_text=lambda link, text: sent.append((link, text)),
    )
    guard = SeparationGuard(runtime, SeparationConfig(), mode="auto")  # type: ignore[arg-type]
    for u in ("uav1", "uav2"):
        m.set_online(u, True)
    m.start()
    leg = m.current("uav2")
    rig.bus.publish("conflict_unresolved", m.id, "uav2", remaining=["x"], hold_s=0.0, path=leg.nodes)
    guard.held["uav1"] = (0.0, m.current("uav1").id)  # as if it had held uav1 for uav2
    m.handle_reached("uav2", proto.Reached(assignment_id=leg.id, node=leg.nodes[-1]))

    guard.evaluate()
    assert [proto.parse_server_message(text).type for link, text in sent if link == "link1"] == ["resume"]
    assert guard.held == {}
    assert [e.uav_id for e in rig.kinds("separation_resume")] == ["uav1"]


def test_a_hold_that_lasts_is_a_critical_alert_once(sapience: Scenario, tmp_path: Path) -> None:
    """Two UAVs head-on in a corridor neither can leave: the guard's hold must not hover silently."""
    import time

    from web.separation import _STUCK_S

    rig = Rig(sapience, WaypointGraph(sapience), tmp_path / "gcs.db")
    m = rig.mission("mapping")
    runtime = SimpleNamespace(
        bus=rig.bus, active=m, scenario=sapience, held=set(), live={}, links={}, send_text=lambda *_: None
    )
    guard = SeparationGuard(runtime, SeparationConfig(), mode="on")  # type: ignore[arg-type]
    for u in ("uav1", "uav2"):
        m.set_online(u, True)
    m.start()
    guard.held["uav1"] = (time.time() - _STUCK_S - 1.0, m.current("uav1").id)  # held that long for uav2
    guard._held_for["uav1"] = "uav2"
    guard.evaluate()
    guard.evaluate()
    (stuck,) = rig.kinds("separation_stuck")
    assert stuck.severity == "critical" and stuck.uav_id == "uav1" and stuck.data["other"] == "uav2"
    assert stuck.data["held_s"] >= _STUCK_S and "abort" in stuck.data["reason"]
