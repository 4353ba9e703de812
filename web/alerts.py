"""Operator alerts: the warning and critical events, who they concern, and their acknowledgement.

An alert is a stored event whose severity is ``warning`` or ``critical``
(:data:`gcs.mission.records.SEVERITY`; the severity is a function of the kind, so alerts of
earlier runs read back right). It is *open* until an operator acknowledges it; the
acknowledgement is kept in the store (``alert_acks``), so a restart does not bring back
alerts already seen. Each alert names the UAV it concerns when it has one: the event's own
``uav_id``, or for ``mavlink_rejected`` the UAV of its MAVLink system id.

:func:`uav_levels` folds the open alerts of each UAV together with what the live state
says right now (link age, battery) into one level per UAV, ``ok``, ``warning`` or
``critical``, with the reasons, for the dashboard's UAV cards.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from gcs.mission.records import SEVERITY, Event

if TYPE_CHECKING:
    from web.runtime import Runtime

ALERT_KINDS: tuple[str, ...] = tuple(sorted(k for k, v in SEVERITY.items() if v != "info"))
"""Event kinds that are alerts."""

RANK = {"ok": 0, "info": 0, "warning": 1, "critical": 2}

LINK_STALE_S = 1.0
"""Telemetry older than this (seconds) makes a connected UAV's card amber."""
LINK_LOST_S = 3.0
"""Telemetry older than this (seconds), or no link, makes the card red."""


class AlertNotFound(LookupError):
    """No alert has that sequence number (not stored, or not a warning/critical event)."""


@dataclass
class Alert:
    """One alert as the API shows it.

    Attributes:
        event: the stored event.
        uav_id: the UAV it concerns, if any.
        acked: acknowledgement ``(time, who, note)`` or None while open.
    """

    event: Event
    uav_id: str | None
    acked: tuple[float, str, str] | None

    def to_dict(self) -> dict[str, Any]:
        e = self.event
        return {
            "seq": e.seq,
            "t": e.t,
            "kind": e.kind,
            "severity": e.severity,
            "mission_id": e.mission_id,
            "uav_id": self.uav_id,
            "data": e.data,
            "open": self.acked is None,
            "acked_at": self.acked[0] if self.acked else None,
            "acked_by": self.acked[1] if self.acked else None,
            "ack_note": self.acked[2] if self.acked else None,
        }


def uav_of(runtime: Runtime, event: Event) -> str | None:
    """The UAV an alert concerns: its ``uav_id``, or the UAV of a rejected MAVLink frame's system id."""
    if event.uav_id:
        return event.uav_id
    sysid = event.data.get("sysid")
    if event.kind == "mavlink_rejected" and isinstance(sysid, int):
        by_sysid = {v: k for k, v in runtime.settings.mavlink_sysids.items()}
        ids = [u.id for u in runtime.scenario.uavs]
        if by_sysid:
            return by_sysid.get(sysid)
        return ids[sysid - 1] if 1 <= sysid <= len(ids) else None
    return None


class AlertBook:
    """The alerts of this database, kept in memory: loaded from the store once, then each new
    alert taken from the event bus (after the store gave it its seq), acks written through.

    So the dashboard's polls (``/api/uavs`` every second per tab) never scan the event table.

    Args:
        runtime: the server's runtime (its store, bus, settings and scenario).
        keep: how many recent alerts are held (older ones stay in the store).
    """

    def __init__(self, runtime: Runtime, keep: int = 5000) -> None:
        self.rt = runtime
        self.keep = keep
        self._events: list[Event] = []
        self._acks: dict[int, tuple[float, str, str]] = runtime.store.alert_acks()
        since = 0
        while True:
            batch = runtime.store.events(None, since, 5000, kinds=ALERT_KINDS)
            self._events = (self._events + batch)[-keep:]
            if len(batch) < 5000:
                break
            since = batch[-1].seq
        runtime.bus.subscribe(self._on_event)

    def _on_event(self, event: Event) -> None:
        if event.severity != "info" and event.seq > 0:
            self._events.append(event)
            if len(self._events) > 2 * self.keep:
                self._events = self._events[-self.keep :]

    def list(self, open_only: bool = False, limit: int = 500) -> list[Alert]:
        """The most recent alerts, newest first (``open_only``: those not acknowledged)."""
        out: list[Alert] = []
        for e in reversed(self._events):
            if open_only and e.seq in self._acks:
                continue
            out.append(Alert(e, uav_of(self.rt, e), self._acks.get(e.seq)))
            if len(out) >= limit:
                break
        return out

    def find(self, seq: int) -> Event | None:
        for e in reversed(self._events):
            if e.seq == seq:
                return e
        found = self.rt.store.events(None, seq - 1, 1, kinds=ALERT_KINDS) if seq > 0 else []
        return found[0] if found and found[0].seq == seq else None

    def ack(self, seq: int, by: str, note: str = "") -> Alert:
        """Acknowledge the alert ``seq`` (idempotent: the first ack stays) and publish ``alert_acknowledged``.

        Raises:
            AlertNotFound: ``seq`` is not a stored warning or critical event.
        """
        event = self.find(seq)
        if event is None:
            raise AlertNotFound(f"no alert with seq {seq} (only warning and critical events are alerts)")
        if seq not in self._acks:
            t = time.time()
            self.rt.store.ack_alert(seq, t, by, note)
            self._acks[seq] = (t, by, note)
            self.rt.bus.publish(
                "alert_acknowledged", event.mission_id, event.uav_id, seq=seq, alert=event.kind, by=by, note=note
            )
        return Alert(event, uav_of(self.rt, event), self._acks[seq])


def alerts(runtime: Runtime, open_only: bool = False, limit: int = 500) -> list[Alert]:
    """The most recent alerts, newest first (``open_only``: those not acknowledged)."""
    return runtime.alert_book.list(open_only, limit)


def acknowledge(runtime: Runtime, seq: int, by: str, note: str = "") -> Alert:
    """Acknowledge the alert ``seq``; see :meth:`AlertBook.ack`."""
    return runtime.alert_book.ack(seq, by, note)


def uav_levels(runtime: Runtime, open_alerts: list[Alert] | None = None) -> dict[str, dict[str, Any]]:
    """Per UAV: ``level`` (ok/warning/critical) and ``reasons`` (sentences), from its open
    alerts, its link age and its battery."""
    open_alerts = alerts(runtime, open_only=True) if open_alerts is None else open_alerts
    floor = runtime.settings.low_battery
    out: dict[str, dict[str, Any]] = {}
    for u in runtime.scenario.uavs:
        found: list[tuple[str, str]] = []
        raise_to = lambda sev, why, found=found: found.append((sev, why))  # noqa: E731

        live = runtime.live.get(u.id)
        connected = u.id in runtime.links
        age = None if live is None or live.received_at is None else time.time() - live.received_at
        if not connected:
            raise_to("critical", "no drone link")
        elif age is None or age > LINK_LOST_S:
            raise_to("critical", "no telemetry" if age is None else f"telemetry {age:.1f} s old")
        elif age > LINK_STALE_S:
            raise_to("warning", f"telemetry {age:.1f} s old")
        tel = live.telemetry if live is not None else None
        if tel is not None:
            if tel.battery < floor:
                raise_to("critical", f"battery {tel.battery * 100:.0f}% under the {floor * 100:.0f}% floor")
            elif tel.battery < 2 * floor:
                raise_to("warning", f"battery {tel.battery * 100:.0f}% low")
        for a in open_alerts:
            if a.uav_id == u.id:
                raise_to(a.event.severity, describe_kind(a.event.kind))
        level = max((sev for sev, _ in found), key=RANK.__getitem__, default="ok")
        out[u.id] = {"level": level, "reasons": list(dict.fromkeys(why for _, why in found))}
    return out


_KIND_TEXT = {
    "no_progress": "stalled: no progress",
    "pose_out_of_arena": "implausible position estimate",
    "uav_collision": "collision: another UAV within its radius",
    "separation_standoff": "stand-off: two UAVs hold each other",
    "separation_override": "passed another UAV at the collision distance",
    "separation_stuck": "held for another UAV too long",
    "tick_overrun": "control loop overruns",
    "scan_buffer_overflow": "scans lost",
    "link_silent": "link silent",
    "link_down": "link went down",
    "uav_dropped": "dropped from the mission",
    "conflict_unresolved": "unresolved conflict",
    "autopilot_lost": "autopilot lost",
    "offboard_lost": "autopilot left offboard",
    "mavlink_rejected": "MAVLink frames rejected",
    "edge_blocked": "reported a blocked edge",
    "task_unreachable": "task unreachable",
    "uav_failsafe": "its failsafe gave up the task",
    "planner_fallback": "planner fell back",
    "allocator_fallback": "allocator fell back",
    "allocator_error": "allocator error",
    "scan_refused": "scan refused",
    "scan_storage_failed": "scan storage failed",
    "link_overflow": "link closed: not reading",
    "link_outbox_overflow": "control messages lost",
}


def describe_kind(kind: str) -> str:
    """A short phrase for an alert kind (the dashboard's reasons)."""
    return _KIND_TEXT.get(kind, kind.replace("_", " "))
