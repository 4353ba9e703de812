"""Pre-start checks: the UAVs a mission would fly with, and what stops it starting.

A draft mission starts only when enough UAVs are connected with a believable position
estimate: one for a mapping mission or plain deliveries, and one per synchronised final
delivery (they land at distinct points at the same instant, so each needs its own UAV).
A connected UAV whose estimate is implausible (the ``pose_out_of_arena`` watchdog holds
for it) is not counted, and is named in the problems. :func:`preflight` answers
``GET /api/missions/{id}/preflight``; ``Runtime.mission_action("start")`` refuses with the
same problems.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from gcs.mission import Mission
    from web.runtime import Runtime


def needed_uavs(runtime: Runtime, mission: Mission) -> int:
    """How many usable UAVs ``mission`` needs to start (at most the scenario's UAVs)."""
    try:
        spec = mission.scenario.mission(mission.record.name)
    except KeyError:
        return 1
    sync = int(getattr(spec, "synchronised_final", 0) or 0)
    return max(1, min(sync, len(mission.scenario.uavs)))


def preflight(runtime: Runtime, mission: Mission) -> dict[str, Any]:
    """Which UAVs are connected, where they are, any implausible estimate, and the problems."""
    nodes = runtime.current_nodes()
    floor = runtime.scenario.arena.min[2]
    uavs: list[dict[str, Any]] = []
    usable = 0
    problems: list[str] = []
    for u in mission.scenario.uavs:
        live = runtime.live.get(u.id)
        tel = live.telemetry if live is not None else None
        connected = u.id in runtime.links
        watch = runtime.watch.state.get(u.id)
        implausible = None
        if tel is not None and watch is not None and watch.out_of_arena:
            p = tel.position
            implausible = f"position ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) m is outside the arena"
        if connected and implausible is None:
            usable += 1  # a link without telemetry yet counts: its first report comes with its hello
        elif connected:
            problems.append(f"{u.id}: implausible estimate, {implausible}")
        uavs.append(
            {
                "id": u.id,
                "connected": connected,
                "position": tuple(float(v) for v in tel.position) if tel is not None else None,
                "altitude_m": round(float(tel.position[2]) - floor, 3) if tel is not None else None,
                "node": nodes.get(u.id),
                "implausible": implausible,
                "telemetry_age_s": None
                if live is None or live.received_at is None
                else round(time.time() - live.received_at, 3),
            }
        )
    needs = needed_uavs(runtime, mission)
    if usable < needs:
        missing = [u["id"] for u in uavs if not u["connected"]]
        what = f"; not connected: {', '.join(missing)}" if missing else ""
        problems.insert(
            0,
            f"mission {mission.id} ({mission.record.name}) needs {needs} connected UAV"
            f"{'s' if needs > 1 else ''} with a plausible estimate, {usable} ready{what}",
        )
    ok = not problems
    return {"mission_id": mission.id, "ok": ok, "needs": needs, "uavs": uavs, "problems": problems}
