"""The server's watchdogs: conditions an operator must hear about, raised as events with a severity.

Each watchdog publishes on the runtime's event bus (kinds and severities in
:data:`gcs.mission.records.SEVERITY`), once when its condition starts and, where it
matters, once when it ends, so a persisting condition is one alert, not a flood:

* ``pose_out_of_arena`` (critical): a UAV's reported position (its altitude estimate
  included) is outside the arena by more than ``Settings.arena_margin_m``;
  ``pose_in_arena`` (info) when it is back within half that margin.
* ``no_progress`` (warning): a UAV holding an assignment in a running mission has reached
  no node for ``Settings.progress_timeout_s`` mission seconds (start delays, synchronised
  waits and delivery landings excepted).
* ``tick_overrun`` (warning): the agent's control loop reported ticks over 3 budgets
  (the ``health`` message's cumulative ``tick_overruns`` grew).
* ``link_silent`` (warning): a connected link has carried no frame for
  ``Settings.silent_link_s`` wall seconds (the agent's loop is stuck while its websocket
  thread lives on); ``link_active`` (info) when frames come again.
* ``scan_buffer_overflow`` (warning): scans were lost from a bounded buffer. Agents report
  their count in ``health.scans_dropped``; any other part of the server that learns of a
  loss calls :meth:`Watchdogs.scan_overflow` (``runtime.watch.scan_overflow(uav, total)``).
* ``uav_collision`` (critical): two UAVs' reported positions (both fresh, under a second
  old) are closer than the sum of their collision radii; one alert per UAV of the pair,
  ``uav_separated`` (info) once they are half as far again apart.
* planning fallbacks are raised by the missions themselves (``allocator_fallback``,
  ``allocator_error``, ``conflict_unresolved``, ``task_unreachable``).

Everything runs on the app's event loop: :meth:`Watchdogs.on_telemetry` and
:meth:`Watchdogs.on_health` from the link handler, :meth:`Watchdogs.tick` from the
runtime's watchdog task.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from coopsar import protocol as proto
from gcs.mission import MissionState

if TYPE_CHECKING:
    from web.runtime import Runtime


@dataclass
class _UavWatch:
    """What the watchdogs remember about one UAV."""

    out_of_arena: bool = False
    tick_overruns: int = 0
    scans_dropped: int = 0
    stalled_assignment: int | None = None
    link_received: int = -1
    link_changed_at: float = 0.0
    silent: bool = False
    autopilot_losses: int = 0
    autopilot_lost: bool = False
    offboard_losses: int = 0
    touching: frozenset[str] = frozenset()
    """UAVs this one is within collision distance of (alerted once per pair)."""


class Watchdogs:
    """The runtime's watchdogs (see the module docstring)."""

    def __init__(self, runtime: Runtime) -> None:
        self.rt = runtime
        self.state: dict[str, _UavWatch] = {}
        self._radius: dict[str, float] = {}
        self._radii_of: object = None

    def _radii(self) -> dict[str, float]:
        """Collision radius per UAV of the current scenario (cached: this runs per telemetry message)."""
        scenario = self.rt.scenario
        if self._radii_of is not scenario:
            self._radius = {u.id: u.radius for u in scenario.uavs}
            self._radii_of = scenario
        return self._radius

    def _of(self, uav_id: str) -> _UavWatch:
        return self.state.setdefault(uav_id, _UavWatch())

    def _mission_id(self) -> str | None:
        m = self.rt.active
        return m.id if m is not None else None

    # ------------------------------------------------------------------ pose
    def on_telemetry(self, uav_id: str, msg: proto.Telemetry) -> None:
        """Check the reported pose against the arena's bounds."""
        arena = self.rt.scenario.arena
        margin = self.rt.settings.arena_margin_m
        p = msg.position
        outside = [
            f"{axis} {p[i]:.2f} not in [{arena.min[i] - margin:.2f}, {arena.max[i] + margin:.2f}]"
            for i, axis in enumerate("xyz")
            if not arena.min[i] - margin <= p[i] <= arena.max[i] + margin
        ]
        w = self._of(uav_id)
        if not outside and w.out_of_arena:
            # Hysteresis: back in only half the margin inside it, or a pose hovering at the
            # margin (an estimate 0.5 m under the floor) flaps out and in at every report.
            back = margin / 2
            if not all(arena.min[i] - back <= p[i] <= arena.max[i] + back for i in range(3)):
                return
        if outside and not w.out_of_arena:
            w.out_of_arena = True
            self.rt.bus.publish(
                "pose_out_of_arena",
                self._mission_id(),
                uav_id,
                position=list(p),
                arena_min=list(arena.min),
                arena_max=list(arena.max),
                margin_m=margin,
                reason="; ".join(outside),
            )
        elif not outside and w.out_of_arena:
            w.out_of_arena = False
            self.rt.bus.publish("pose_in_arena", self._mission_id(), uav_id, position=list(p))
        self._check_separation(uav_id, p)

    def _check_separation(self, uav_id: str, p: tuple[float, float, float]) -> None:
        """``uav_collision`` for each UAV of a pair closer than their summed radii (see the module docstring)."""
        radius = self._radii()
        if uav_id not in radius:
            return
        now = time.time()
        mine = self._of(uav_id)
        for other, live in list(self.rt.live.items()):
            if other == uav_id or other not in radius or live.telemetry is None or live.received_at is None:
                continue
            if now - live.received_at > 1.0:
                continue
            limit = radius[uav_id] + radius[other]
            d = math.dist(p, live.telemetry.position)
            if d < limit and other not in mine.touching:
                theirs = self._of(other)
                mine.touching, theirs.touching = mine.touching | {other}, theirs.touching | {uav_id}
                for a, b in ((uav_id, other), (other, uav_id)):
                    self.rt.bus.publish(
                        "uav_collision",
                        self._mission_id(),
                        a,
                        other=b,
                        distance_m=round(d, 3),
                        limit_m=round(limit, 3),
                        reason=f"{a} and {b} are {d:.2f} m apart, under their {limit:.2f} m collision distance",
                    )
            elif d > 1.5 * limit and other in mine.touching:
                theirs = self._of(other)
                mine.touching, theirs.touching = mine.touching - {other}, theirs.touching - {uav_id}
                self.rt.bus.publish("uav_separated", self._mission_id(), uav_id, other=other, distance_m=round(d, 3))

    # ------------------------------------------------------------------ onboard health
    def on_health(self, uav_id: str, msg: proto.Health) -> None:
        """Alerts for onboard counters that grew since the last report (a restarted agent starts again at 0)."""
        w = self._of(uav_id)
        if msg.tick_overruns < w.tick_overruns or msg.scans_dropped < w.scans_dropped:
            w.tick_overruns, w.scans_dropped = 0, 0  # a restarted agent: its counters began again
        if msg.tick_overruns > w.tick_overruns:
            self.rt.bus.publish(
                "tick_overrun",
                self._mission_id(),
                uav_id,
                new=msg.tick_overruns - w.tick_overruns,
                total=msg.tick_overruns,
                tick_max_ms=msg.tick_max_ms,
            )
            w.tick_overruns = msg.tick_overruns
        if msg.scans_dropped > w.scans_dropped:
            self.scan_overflow(uav_id, msg.scans_dropped, "agent scan buffer full")
        self._autopilot(uav_id, w, msg)

    def _autopilot(self, uav_id: str, w: _UavWatch, msg: proto.Health) -> None:
        """``autopilot_lost`` (critical) for each new loss, ``autopilot_restored`` when it is back."""
        if _grew(w, "autopilot_losses", msg.autopilot_losses):
            self.rt.bus.publish(
                "autopilot_lost",
                self._mission_id(),
                uav_id,
                total=msg.autopilot_losses,
                message=f"{uav_id}: no heartbeat from its autopilot; the agent stopped commanding it",
            )
        elif w.autopilot_lost and not msg.autopilot_lost:
            self.rt.bus.publish("autopilot_restored", self._mission_id(), uav_id, total=msg.autopilot_losses)
        w.autopilot_losses, w.autopilot_lost = msg.autopilot_losses, msg.autopilot_lost
        if new := _grew(w, "offboard_losses", msg.offboard_losses):
            self.rt.bus.publish(
                "offboard_lost",
                self._mission_id(),
                uav_id,
                new=new,
                total=msg.offboard_losses,
                message=f"{uav_id}: its autopilot left offboard control (a setpoint-stream gap or a mode change)",
            )
        w.offboard_losses = msg.offboard_losses

    def scan_overflow(self, uav_id: str, total: int, where: str = "", **details: Any) -> None:
        """Report scans lost from a bounded buffer: ``total`` is the cumulative count for that UAV.

        Raises one ``scan_buffer_overflow`` warning for the increase since the last report
        (nothing when ``total`` did not grow).
        """
        w = self._of(uav_id)
        if total <= w.scans_dropped:
            return
        self.rt.bus.publish(
            "scan_buffer_overflow",
            self._mission_id(),
            uav_id,
            new=total - w.scans_dropped,
            total=total,
            where=where,
            **details,
        )
        w.scans_dropped = total

    # ------------------------------------------------------------------ periodic checks
    def tick(self) -> None:
        """The periodic checks: silent links and UAVs without progress."""
        self._check_silent(time.time())
        self._check_progress()

    def _check_silent(self, now: float) -> None:
        limit = self.rt.settings.silent_link_s
        for uid, link in list(self.rt.links.items()):
            w = self._of(uid)
            if link.received != w.link_received:
                if w.silent:
                    self.rt.bus.publish(
                        "link_active", self._mission_id(), uid, silent_s=round(now - w.link_changed_at, 2)
                    )
                w.link_received, w.link_changed_at, w.silent = link.received, now, False
                continue
            if not w.silent and now - max(w.link_changed_at, link.connected_at) > limit:
                w.silent = True
                self.rt.bus.publish(
                    "link_silent",
                    self._mission_id(),
                    uid,
                    silent_s=round(now - max(w.link_changed_at, link.connected_at), 2),
                    limit_s=limit,
                    reason="link connected but no frame received",
                )
        for uid, w in self.state.items():
            if uid not in self.rt.links:
                w.link_received, w.silent = -1, False

    def _check_progress(self) -> None:
        m = self.rt.active
        if m is None or m.state != MissionState.RUNNING:
            return
        now = m.clock()
        limit = self.rt.settings.progress_timeout_s
        for uid, rec in m.uavs.items():
            w = self._of(uid)
            a = m.current(uid)
            if a is None or not rec.active or rec.phase in ("ready", "landing") or uid not in m.online:
                w.stalled_assignment = None
                continue
            since = max(m.progress_at.get(uid, a.created), a.created + a.hold_s)
            if now - since <= limit:
                if w.stalled_assignment == a.id:
                    w.stalled_assignment = None
                continue
            if w.stalled_assignment == a.id:
                continue
            w.stalled_assignment = a.id
            self.rt.bus.publish(
                "no_progress",
                m.id,
                uid,
                assignment_id=a.id,
                task=a.task,
                node=rec.node,
                path=a.nodes,
                idle_s=round(now - since, 2),
                limit_s=limit,
            )


def _grew(w: _UavWatch, name: str, total: int) -> int:
    """How much an agent's cumulative counter grew since the watch last saw it (0: not at all).

    A smaller total than seen means the agent restarted: its counters began again at 0.
    """
    seen = getattr(w, name)
    return total - seen if total >= seen else total
