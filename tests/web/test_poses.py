"""The pose table finds exactly the UAVs within reach of a report (Hypothesis, against the
pure rule :func:`gcs.separation.within_reach` it vectorises)."""

from __future__ import annotations

from dataclasses import dataclass

from hypothesis import given, settings
from hypothesis import strategies as st

from coopsar import protocol as proto
from coopsar.schema import UAV, Pose
from gcs.separation import SeparationConfig, extent_m, within_reach
from web.poses import PoseTable

CFG = SeparationConfig()
TIMEOUT_S, AHEAD_S, NOW = 5.0, 0.5, 100.0


@dataclass
class Live:
    telemetry: proto.Telemetry | None
    received_at: float | None


def _carried(live: Live) -> tuple[float, float, float]:
    assert live.telemetry is not None and live.received_at is not None
    ahead = min(NOW - live.received_at, AHEAD_S)
    return tuple(p + v * ahead for p, v in zip(live.telemetry.position, live.telemetry.velocity, strict=True))  # type: ignore[return-value]


@st.composite
def fleets(draw: st.DrawFn) -> tuple[list[UAV], dict[str, Live]]:
    n = draw(st.integers(1, 12))
    uavs = [UAV(id=f"u{i}", home=Pose(position=(0.0, 0.0, 0.0)), radius=draw(st.floats(0.1, 0.8))) for i in range(n)]
    live: dict[str, Live] = {}
    for u in uavs:
        kind = draw(st.sampled_from(["fresh", "fresh", "fresh", "stale", "none"]))
        if kind == "none":
            continue
        xy = st.floats(0.0, 12.0)
        v = st.floats(-1.5, 1.5)
        tel = proto.Telemetry(t=0.0, position=(draw(xy), draw(xy), 1.0), velocity=(draw(v), draw(v), 0.0))
        age = draw(st.floats(0.0, 2.0)) if kind == "fresh" else TIMEOUT_S + draw(st.floats(0.1, 10.0))
        live[u.id] = Live(tel, NOW - age)
    return uavs, live


@settings(max_examples=200)
@given(fleets(), st.data())
def test_near_is_within_reach_of_the_carried_poses(
    fleet: tuple[list[UAV], dict[str, Live]], data: st.DataObject
) -> None:
    uavs, live = fleet
    table = PoseTable(uavs)
    table.refresh(live)  # type: ignore[arg-type]
    focus = data.draw(st.sampled_from(uavs))
    rows = table.near(focus.id, NOW, TIMEOUT_S, AHEAD_S, CFG)
    me = live.get(focus.id)
    if me is None or NOW - me.received_at > TIMEOUT_S:  # type: ignore[operator]
        assert rows is None
        return
    ext = extent_m(focus.radius, me.telemetry.velocity, CFG)  # type: ignore[union-attr]
    expected = [
        i
        for i, u in enumerate(uavs)
        if (o := live.get(u.id)) is not None
        and NOW - o.received_at <= TIMEOUT_S  # type: ignore[operator]
        and (
            u.id == focus.id
            or within_reach(_carried(me), ext, _carried(o), extent_m(u.radius, o.telemetry.velocity, CFG), CFG)
        )  # type: ignore[union-attr]
    ]
    assert rows == expected


def test_a_report_updates_only_its_row_and_unknown_uavs_are_ignored() -> None:
    uavs = [UAV(id=u, home=Pose(position=(0.0, 0.0, 0.0))) for u in ("a", "b")]
    table = PoseTable(uavs)
    table.update("a", Live(proto.Telemetry(t=0.0, position=(1.0, 2.0, 1.0)), NOW))  # type: ignore[arg-type]
    table.update("ghost", Live(proto.Telemetry(t=0.0, position=(5.0, 5.0, 1.0)), NOW))  # type: ignore[arg-type]
    assert table.near("a", NOW, TIMEOUT_S, AHEAD_S, CFG) == [0]  # b has never reported
    assert table.near("b", NOW, TIMEOUT_S, AHEAD_S, CFG) is None
    table.update("b", Live(proto.Telemetry(t=0.0, position=(1.5, 2.0, 1.0)), NOW))  # type: ignore[arg-type]
    assert table.near("a", NOW, TIMEOUT_S, AHEAD_S, CFG) == [0, 1]
    table.update("b", Live(None, None))  # type: ignore[arg-type]
    assert table.near("a", NOW, TIMEOUT_S, AHEAD_S, CFG) == [0]
