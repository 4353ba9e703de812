"""``coopsar bench soak``: a scripted day of operations with the real processes, and its verdict.

One ``coopsar demo`` run (ground station, a SITL vehicle and an agent per UAV, each a
process on its real link) flies six missions back to back on sapience, each created
through the operator REST API once the previous one ended, with every fault the ground
station must survive injected along the way:

====  ========  =====================================================================
 #    mission   what happens
====  ========  =====================================================================
 0    mapping   the ground station is SIGKILLed 45 s in and restarted 3 s later on
                the same database, data directory and port
 1    delivery  -
 2    mapping   before it, a waypoint is added through ``POST /api/scenario/nodes``;
                30 s in, uav1's drone link goes silent for 10 s (loopback relay)
 3    delivery  -
 4    delivery  -
 5    mapping   uav2's agent is SIGKILLed once 3 tasks are done (it stays dead, so it
                is the last mission)
====  ========  =====================================================================

The result gives per mission the tasks done out of the total and those done twice, the
scans sent and acknowledged (agents), stored (the server's durable store, when it reports
one) and present in the map, the alerts seen during it, and collisions; per fault the
alerts credited to it; and a verdict on the issue's criteria. The per-mission scan
figures are windowed samples of the agents' 1 Hz counters (a few scans either way at the
edges); "every acknowledged scan is in the map" is judged exactly, per UAV over the whole
day, from the agents' exit summaries against every map the server holds (see
:meth:`coopsar.demo.runner.Demo._scan_totals`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from coopsar.demo.faults import Fault, LinkOutage, ServerKill
from coopsar.demo.report import DemoReport, MissionFigures

SEQUENCE = ("mapping", "delivery", "mapping", "delivery", "delivery", "mapping")


@dataclass(frozen=True)
class SoakConfig:
    """The scripted day (defaults: the table in the module docstring)."""

    scenario: str = "sapience"
    missions: tuple[str, ...] = SEQUENCE
    speed: float = 1.0
    policy: str = "learned"
    allocator: str | None = None
    run_dir: Path | None = None
    mission_timeout_s: float = 900.0
    server_kill: ServerKill | None = field(default_factory=lambda: ServerKill(at_s=45.0, pause_s=3.0, mission=0))
    link_outage: LinkOutage | None = field(default_factory=lambda: LinkOutage("uav1", 30.0, 10.0, mission=2))
    agent_kill: Fault | None = field(default_factory=lambda: Fault("uav2", after_tasks=3, index=5))
    edit_before: int | None = 2


def demo_config(cfg: SoakConfig) -> Any:
    """The :class:`coopsar.demo.runner.DemoConfig` that flies ``cfg``."""
    from coopsar.demo.runner import DemoConfig, GraphEditStep

    run_dir = cfg.run_dir or Path("runs/bench/soak") / time.strftime("%Y%m%d-%H%M%S")
    return DemoConfig(
        scenario=cfg.scenario,
        missions=cfg.missions,
        speed=cfg.speed,
        policy=cfg.policy,
        allocator=cfg.allocator,
        run_dir=run_dir,
        mission_timeout_s=cfg.mission_timeout_s,
        fault=cfg.agent_kill,
        server_kills=(cfg.server_kill,) if cfg.server_kill else (),
        link_outages=(cfg.link_outage,) if cfg.link_outage else (),
        edits=(GraphEditStep(cfg.edit_before),) if cfg.edit_before is not None else (),
        quiet=True,
    )


def run(cfg: SoakConfig, out: Any = None) -> dict[str, Any]:
    """Fly the day; the per-mission figures, the faults and the verdict as one dict."""
    import sys

    from coopsar.demo.runner import Demo

    say = out or (lambda s: print(s, file=sys.stderr, flush=True))
    report = Demo(demo_config(cfg), out=say).run()
    return summarise(report, cfg)


def _scans_kept(totals: dict[str, dict[str, Any]]) -> bool | None:
    """Every acknowledged scan in a map, and the maps hold nothing unexplained, per UAV.

    ``lost`` (acknowledged - in the maps) must be 0; below 0 only by scans whose ack the
    agent had not seen when it stopped (``pending_at_exit`` of its summary), or, for a
    killed agent, whose counters are its last trace, by any amount.
    """
    if not totals or any(t["lost"] is None for t in totals.values()):
        return None

    def kept(t: dict[str, Any]) -> bool:
        if not t["exact"]:
            return t["lost"] <= 0
        return 0 >= t["lost"] >= -int(t.get("pending_at_exit") or 0)

    return all(kept(t) for t in totals.values())


def mission_row(m: MissionFigures, faults: list[dict[str, Any]]) -> dict[str, Any]:
    """One mission's line of the soak report."""
    sc = m.scans
    return {
        "index": m.index,
        "mission_id": m.mission_id,
        "kind": m.kind,
        "state": m.state,
        "tasks_done": m.tasks_done,
        "tasks_total": m.tasks_total,
        "tasks_done_twice": m.tasks_done_twice,
        "scans_sent": sc.sent if sc else None,
        "scans_acked": sc.acked if sc else None,
        "scans_stored": sc.stored if sc else None,
        "scans_in_map": sc.in_map if sc else None,
        "map_points": m.map_points,
        "alerts": len(m.alerts),
        "alert_kinds": sorted({a["kind"] for a in m.alerts}),
        "faults": [f["kind"] for f in faults if f["mission"] == m.index],
        "collisions": m.collisions,
        "duration_s": m.duration_s,
    }


def summarise(report: DemoReport, cfg: SoakConfig) -> dict[str, Any]:
    """The soak result: rows, faults, edits, and the verdict on every criterion."""
    faults = [
        {
            "kind": f.kind,
            "target": f.target,
            "mission": f.mission,
            "injected": f.injected,
            "at_s": f.at_s,
            "duration_s": f.duration_s,
            "recovered": f.recovered,
            "alerts": len(f.alerts),
            "alert_kinds": sorted({a["kind"] for a in f.alerts}),
        }
        for f in report.faults
    ]
    rows = [mission_row(m, faults) for m in report.missions]
    checks = {
        "missions_completed": len(rows) == len(cfg.missions) and all(r["state"] == "completed" for r in rows),
        "tasks_lost": sum(r["tasks_total"] - r["tasks_done"] for r in rows),
        "tasks_done_twice": sum(len(r["tasks_done_twice"]) for r in rows),
        "scans_acked_in_map": _scans_kept(report.scans_by_uav),
        "faults_with_alert": sum(1 for f in faults if f["injected"] and f["alerts"] > 0),
        "faults": len(faults),
        "collisions": sum(r["collisions"] for r in rows),
        "edits_accepted": sum(1 for e in report.edits if e.status == 201),
    }
    ok = (
        checks["missions_completed"]
        and checks["tasks_lost"] == 0
        and checks["tasks_done_twice"] == 0
        and checks["scans_acked_in_map"] is True
        and checks["faults_with_alert"] == checks["faults"]
        and checks["collisions"] == 0
        and checks["edits_accepted"] == (1 if cfg.edit_before is not None else 0)
        and report.failure is None
    )
    return {
        "scenario": report.scenario,
        "uavs": report.uavs,
        "speed": report.speed,
        "policy": report.policy,
        "missions": rows,
        "faults": faults,
        "edits": [vars(e) for e in report.edits],
        "scans_by_uav": report.scans_by_uav,
        "deaths": [{"name": d.name, "code": d.code, "mission": d.mission} for d in report.deaths],
        "failure": report.failure,
        "problems": report.problems,
        "notes": report.notes,
        "verdict": {**checks, "ok": bool(ok)},
        "run_dir": report.run_dir,
    }


def _v(x: Any) -> str:
    return "n/a" if x is None else str(x)


def render(result: dict[str, Any]) -> str:
    """The soak result as plain-text tables."""
    lines = [
        f"coopsar bench soak: {result['scenario']}, {result['uavs']} UAVs, speed x{result['speed']:g}, "
        f"policy {result['policy']}",
        "",
        f"{'#':>2} {'mission':<10} {'kind':<9} {'state':<10} {'tasks':>7} {'twice':>5} {'sent':>6} {'acked':>6} "
        f"{'stored':>6} {'in map':>6} {'alerts':>6} {'coll':>4}  faults",
    ]
    for r in result["missions"]:
        lines.append(
            f"{r['index']:>2} {r['mission_id']:<10} {r['kind']:<9} {r['state']:<10} "
            f"{str(r['tasks_done']) + '/' + str(r['tasks_total']):>7} {len(r['tasks_done_twice']):>5} "
            f"{_v(r['scans_sent']):>6} {_v(r['scans_acked']):>6} {_v(r['scans_stored']):>6} "
            f"{_v(r['scans_in_map']):>6} {r['alerts']:>6} {r['collisions']:>4}  "
            f"{', '.join(r['faults']) or '-'}"
        )
    lines.append("")
    for f in result["faults"]:
        rec = ", ".join(f"{k} {v}" for k, v in f["recovered"].items())
        lines.append(
            f"fault {f['kind']} ({f['target']}, mission {f['mission']}): "
            + (
                f"at {_v(f['at_s'])} s for {_v(f['duration_s'])} s; {f['alerts']} alert(s) "
                f"{f['alert_kinds']}" + (f"; {rec}" if rec else "")
                if f["injected"]
                else "NOT injected"
            )
        )
    for uav, t in result["scans_by_uav"].items():
        lines.append(
            f"{uav} over the day: scans sent {_v(t['sent'])}, acknowledged {_v(t['acked'])}, in the maps "
            f"{_v(t['in_maps'])} (+{_v(t['duplicates'])} duplicates), acknowledged but in no map {_v(t['lost'])}"
            + (f", in flight at exit {t['pending_at_exit']}" if t.get("pending_at_exit") else "")
            + ("" if t["exact"] else " (agent killed: counters from its last trace)")
        )
    for e in result["edits"]:
        lines.append(f"graph edit before mission {e['before_mission']}: {e['request']} -> {e['status']} {e['summary']}")
    for d in result["deaths"]:
        lines.append(f"unexpected exit: {d['name']} (code {d['code']}) in mission {d['mission']}")
    v = result["verdict"]
    lines += [
        "",
        f"missions completed {v['missions_completed']}; tasks lost {v['tasks_lost']}; done twice "
        f"{v['tasks_done_twice']}; scans acknowledged = in map {_v(v['scans_acked_in_map'])}; faults with an alert "
        f"{v['faults_with_alert']}/{v['faults']}; collisions {v['collisions']}; edits accepted {v['edits_accepted']}",
        f"result: {'OK' if v['ok'] else 'FAILED'}" + (f" ({result['failure']})" if result["failure"] else ""),
    ]
    lines += [f"  problem: {p}" for p in result["problems"]] + [f"  note: {n}" for n in result["notes"]]
    lines.append(f"logs: {result['run_dir']}")
    return "\n".join(lines)
