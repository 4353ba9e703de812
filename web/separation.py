"""The separation guard on the live fleet: holds a UAV that is about to meet another.

:mod:`gcs.separation` decides from poses and velocities alone; this module feeds it the
runtime's live telemetry (each report carried forward to the same instant along its
velocity, for at most ``_EXTRAPOLATE_S``; a UAV silent for the link timeout left out: a
quiet link does not make the way clear before the mission drops it), sends the drone
link's ``hold`` and ``resume`` and tells the operator:

* ``separation_hold`` (info): the UAV hovers until the other is clear, with the other's
  id, the distance now and the predicted least distance;
* ``separation_resume`` (info): it goes on;
* a stand-off (two held UAVs each want the other's place: hovering will not solve it):
  the lower-priority one makes way (:mod:`gcs.mission.makeway`, event ``make_way``), or
  the other if it cannot; planned again at its refuge, it waits there while its new route
  comes near the other's remaining one (else both meet at the same place again); when
  neither has a node to go to, ``separation_standoff`` (critical, once per pair and hold)
  asks the operator to act;
* ``separation_override`` (warning): two UAVs held each other for ``_DEADLOCK_S``: the
  higher-priority one goes, allowed past the other at the collision distance itself (the
  two radii) instead of the margin, the other held until it is clear.

It guards fleets of three or more by default, and a fleet of two while a UAV flies a leg
whose conflicts the planner could not resolve (``Settings.separation_guard``, see
:attr:`SeparationGuard.enabled` for why). A UAV an operator holds is never resumed by
the guard, and a hold the guard sent is resumed only by the guard (or by the operator's
own resume). The guard acts only in a running mission, on UAVs flying an open assignment.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING

from coopsar import protocol as proto
from gcs.mission import MissionState
from gcs.mission.makeway import make_way
from gcs.mission.records import Event
from gcs.separation import Decision, SeparationConfig, Track, Vec3, decide, routes_apart
from web.poses import PoseTable

if TYPE_CHECKING:
    from coopsar.schema import UAV
    from web.runtime import Runtime

_AUTO_FLEET = 3
"""``separation_guard="auto"`` guards fleets of at least this many UAVs."""

_DEADLOCK_S = 8.0
"""Two UAVs holding each other this long are a deadlock the guard breaks (one passes)."""

_YIELD_MAX_S = 60.0
"""A UAV that made way waits at most this long for the other's route to part from its own."""

_STUCK_S = 30.0
"""A guard hold this long is reported to the operator (``separation_stuck``)."""

_EXTRAPOLATE_S = 0.5
"""A report is carried forward along its velocity for at most this long (then held in place)."""


class SeparationGuard:
    """Holds and resumes UAVs on the runtime's behalf (see the module docstring)."""

    def __init__(self, runtime: Runtime, cfg: SeparationConfig, mode: str = "auto") -> None:
        self.rt = runtime
        self.cfg = cfg
        self.mode = mode
        self.held: dict[str, tuple[float, int | None]] = {}
        """UAVs the guard holds: the wall time each hold began and the assignment it paused."""
        self._standoffs: set[tuple[str, str]] = set()
        self._held_for: dict[str, str] = {}
        """Which UAV each guard hold is for."""
        self._passing: set[frozenset[str]] = set()
        """Pairs let past each other at the collision distance (a stand-off nothing else untangled)."""
        self._yields: dict[str, tuple[str, float]] = {}
        """UAVs that made way in a stand-off: the other UAV and when, until their routes part."""
        self._reported: set[tuple[str, int | None]] = set()
        """Holds already reported as ``separation_stuck`` (UAV, assignment)."""
        self._unresolved: dict[str, tuple[str, ...]] = {}
        """The last path planned for each UAV with a conflict left unresolved (``conflict_unresolved``)."""
        self._pose_table: PoseTable | None = None
        runtime.bus.subscribe(self._on_event)

    def _on_event(self, ev: Event) -> None:
        if ev.kind == "conflict_unresolved" and ev.uav_id is not None:
            self._unresolved[ev.uav_id] = tuple(str(n) for n in ev.data.get("path", ()))

    def evaluate(self, focus: str | None = None) -> Decision | None:
        """Decide on the live fleet now and act on it.

        Args:
            focus: the UAV whose report just came (only its pairs are checked for new
                holds); None, from the watchdog's tick, checks every pair.
        """
        if focus is None:
            self._table().refresh(self.rt.live)
        else:
            self._table().update(focus, self.rt.live.get(focus))
        m = self.rt.active
        enabled = self.enabled
        if m is not None and m.state == MissionState.RUNNING and not enabled:
            for uid in list(self.held):  # guarding ended (the unresolved leg is done): let them go
                self._release(uid, "separation: guard off", time.time())
        if not enabled or m is None or m.state != MissionState.RUNNING:
            self.held.clear()
            self._standoffs.clear()
            self._yields.clear()
            self._passing.clear()
            return None
        now = time.time()
        for uid in [u for u, (_t, aid) in self.held.items() if u in self.rt.held or self._aid(u) != aid]:
            # the operator took over, or the assignment ended: no longer the guard's hold
            del self.held[uid]
        tracks = self._tracks(now, focus)
        self._sequence(now, {t.uav_id: t for t in tracks})
        self._passing = {p for p in self._passing if p & set(self.held)}
        held_since = {u: t for u, (t, _a) in self.held.items()}
        decision = decide(tracks, held_since, now, self.cfg, focus, frozenset(self._passing))
        decision.release -= set(self._yields)  # a UAV that made way waits for the routes to part
        for uid, enc in decision.hold.items():
            other = enc.b if enc.a == uid else enc.a
            self._send(uid, proto.Hold(reason=f"separation: {other} ahead", assignment_id=self._aid(uid)))
            self.held[uid] = (now, self._aid(uid))
            self._held_for[uid] = other
            self.rt.bus.publish(
                "separation_hold",
                m.id,
                uid,
                other=other,
                distance_m=round(enc.distance_m, 3),
                predicted_m=round(enc.min_distance_m, 3),
                in_s=round(enc.in_s, 2),
                limit_m=round(enc.limit_m, 3),
            )
        for uid in decision.release:
            self._release(uid, "separation: clear", now)
        self._break_deadlocks(now)
        self._report_long_holds(now)
        self._standoffs &= {(a, b) for a in self.held for b in self.held}
        for a, b in decision.standoffs:
            if (a, b) not in self._standoffs:
                self._standoffs.add((a, b))
                self._untangle(a, b, {t.uav_id: t for t in tracks})
        return decision

    def _release(self, uid: str, reason: str, now: float, **extra: str) -> None:
        """Resume a UAV the guard holds, with ``separation_resume`` (``extra`` goes into its data)."""
        self._send(uid, proto.Resume(reason=reason, assignment_id=self._aid(uid)))
        held_s = now - self.held.pop(uid)[0]
        self.rt.bus.publish("separation_resume", self.rt.active.id, uid, held_s=round(held_s, 2), **extra)

    def _report_long_holds(self, now: float) -> None:
        """A guard hold past :data:`_STUCK_S` is an operator alert (``separation_stuck``, critical), once per hold.

        Make-way and the deadlock breaker resolve most holds within seconds; one that
        outlasts them (two UAVs head-on in a corridor neither can leave) would otherwise
        hover silently until the mission's time limit.
        """
        m = self.rt.active
        self._reported &= {(u, aid) for u, (_t, aid) in self.held.items()}
        for uid, (since, aid) in self.held.items():
            if now - since < _STUCK_S or (uid, aid) in self._reported:
                continue
            self._reported.add((uid, aid))
            other = self._held_for.get(uid)
            self.rt.bus.publish(
                "separation_stuck",
                m.id,
                uid,
                other=other,
                held_s=round(now - since, 1),
                reason=f"{uid} has been held for {other} for {now - since:.0f} s; move one of them or abort",
            )

    @property
    def enabled(self) -> bool:
        """``on``; or ``auto`` with 3 or more UAVs in the scenario, or while a UAV flies a leg
        planned with a conflict left unresolved.

        Measured: with two UAVs the timed conflict plan kept them apart on the shipped
        buildings and in the soaks, and the guard's holds only slowed them (in a loaded
        run, a hover it ordered beside a wall ended in contact); with three and four the
        plan alone let UAVs meet (issue 18's generated buildings). With two, after a
        ground-station restart the fallback plan sent both UAVs down one corridor with a
        conflict it could not resolve, and they came within 0.69 m five times (issue 19)."""
        if self.mode == "on":
            return True
        if self.mode != "auto":
            return False
        return len(self.rt.scenario.uavs) >= _AUTO_FLEET or self._flying_unresolved()

    def _flying_unresolved(self) -> bool:
        m = self.rt.active
        if m is None or not self._unresolved:
            return False
        for uid, path in list(self._unresolved.items()):
            a = m.current(uid) if uid in m.uavs else None
            if a is not None and tuple(a.nodes) == path:
                return True
            if a is not None:
                del self._unresolved[uid]  # that leg is over: its UAV flies a newer one
        return False

    def _untangle(self, a: str, b: str, tracks: dict[str, Track]) -> None:
        """A stand-off: the lower-priority UAV makes way if it can; otherwise the operator must act."""
        m = self.rt.active
        assert m is not None
        order = sorted((a, b), key=lambda u: m.priority.get(u, 0))
        base = tracks[a].radius + tracks[b].radius + self.cfg.pass_m
        # a refuge with room to spare first: the other's path is flown, not drawn, and passing
        # a refuge at exactly the passing distance would hold it again at every corner it cuts
        for yielder, clearance in ((y, base + extra) for extra in (0.5, 0.25, 0.0) for y in order):
            other = b if yielder == a else a
            with self.rt.store.transaction():
                commands = make_way(m, yielder, tracks[yielder].position, other, tracks[other].position, clearance)
            if commands:
                self.held.pop(yielder, None)
                self._yields[yielder] = (other, time.time())
                self.rt.send(commands)
                self.rt.after_mission_message(m)
                return
        reason = f"{a} and {b} hold each other, each needs the other's place, and neither has a node to make way at"
        for x, y in ((a, b), (b, a)):
            self.rt.bus.publish("separation_standoff", m.id, x, other=y, reason=reason)

    def _break_deadlocks(self, now: float) -> None:
        """Two UAVs holding each other longer than ``_DEADLOCK_S``: the higher-priority one goes,
        allowed past the other at the collision distance itself (warning ``separation_override``)."""
        m = self.rt.active
        assert m is not None
        for uid, (since, _aid) in list(self.held.items()):
            other = self._held_for.get(uid)
            if other is None or other not in self.held or now - since < _DEADLOCK_S:
                continue
            pair = frozenset((uid, other))
            if pair in self._passing:
                continue
            first = max(pair, key=lambda u: (m.priority.get(u, 0), u))
            self._passing.add(pair)
            self._yields.pop(first, None)
            self._send(first, proto.Resume(reason="separation: passing", assignment_id=self._aid(first)))
            held_s = now - self.held.pop(first)[0]
            behind = next(iter(pair - {first}))
            reason = (
                f"{first} and {behind} held each other for {held_s:.0f} s; {first} passes at the collision distance"
            )
            self.rt.bus.publish(
                "separation_override", m.id, first, other=behind, held_s=round(held_s, 2), reason=reason
            )

    def _sequence(self, now: float, tracks: dict[str, Track]) -> None:
        """After a stand-off: the UAV that made way, once planned again, waits at its refuge
        while its new route comes near the other's remaining one (they would meet again at
        the same place), and goes on once they part, the other is done, or after
        ``_YIELD_MAX_S`` (then the ordinary rules apply)."""
        m = self.rt.active
        assert m is not None
        for uid, (other, since) in list(self._yields.items()):
            a = m.current(uid)
            if a is not None and a.method == "make-way":
                continue  # still on its way out
            mine, theirs = tracks.get(uid), tracks.get(other)
            clear = mine is None or theirs is None or a is None or m.current(other) is None
            if not clear:
                limit = mine.radius + theirs.radius + self.cfg.pass_m
                clear = routes_apart(self._route(uid, mine), self._route(other, theirs), limit)
            if clear or now - since > _YIELD_MAX_S:
                del self._yields[uid]
                if uid in self.held:
                    self._release(uid, f"separation: {other} passed", now, after=other)
            elif uid not in self.held and mine is not None and mine.can_hold:
                self._send(uid, proto.Hold(reason=f"separation: waiting for {other} to pass", assignment_id=a.id))
                self.held[uid] = (now, a.id)
                self._held_for[uid] = other
                self.rt.bus.publish("separation_hold", m.id, uid, other=other, waiting_for_pass=True)

    def _route(self, uav_id: str, track: Track) -> list[tuple[float, float, float]]:
        """Where the UAV is, then the nodes of its open assignment it has yet to reach."""
        m = self.rt.active
        a = m.current(uav_id) if m is not None else None
        pts = [track.position]
        if a is not None and m is not None:
            pts += [tuple(m.graph.position(n)) for n in a.nodes[1:] if n not in a.reached and n in m.graph.index]
        return pts  # type: ignore[return-value]

    def _aid(self, uav_id: str) -> int | None:
        m = self.rt.active
        a = m.current(uav_id) if m is not None else None
        return a.id if a is not None else None

    def _send(self, uav_id: str, msg: proto.Hold | proto.Resume) -> None:
        link = self.rt.links.get(uav_id)
        if link is not None:
            self.rt.send_text(link, proto.encode(msg))

    def _pose(self, u: UAV, now: float) -> tuple[UAV, proto.Telemetry, Vec3] | None:
        """The UAV, its report and its position brought to ``now``; None without a fresh report."""
        live = self.rt.live.get(u.id)
        if live is None or live.telemetry is None or live.received_at is None:
            return None
        age = now - live.received_at
        if age > self.rt.settings.link_timeout_s:
            return None  # gone: the mission drops it (a stale pose must not hold others for ever)
        tel = live.telemetry
        ahead = min(age, _EXTRAPOLATE_S)
        p, v = tel.position, tel.velocity
        return u, tel, (p[0] + v[0] * ahead, p[1] + v[1] * ahead, p[2] + v[2] * ahead)

    def _table(self) -> PoseTable:
        """The pose table of the scenario's UAVs (made again, from the live state, after an edit)."""
        uavs = self.rt.scenario.uavs
        if self._pose_table is None or self._pose_table.uavs is not uavs:
            self._pose_table = PoseTable(uavs)
            self._pose_table.refresh(self.rt.live)
        return self._pose_table

    def _rows(self, now: float, focus: str | None) -> list[int]:
        """Which UAVs (scenario rows) to build tracks for: all, or with ``focus`` those within
        its reach and those in a make-way sequence (:meth:`_sequence` judges their waits).
        A decision on ``focus`` is the same without the rest (see :mod:`web.poses`)."""
        table = self._table()
        near = (
            None if focus is None else table.near(focus, now, self.rt.settings.link_timeout_s, _EXTRAPOLATE_S, self.cfg)
        )
        if near is None:
            return list(range(len(table.uavs)))
        waiting = set(self._yields) | {other for other, _ in self._yields.values()}
        return sorted(set(near) | {table.index[u] for u in waiting if u in table.index})

    def _tracks(self, now: float, focus: str | None = None) -> list[Track]:
        """The guard's view of the fleet at ``now``; with ``focus``, only the UAVs near it."""
        m = self.rt.active
        assert m is not None
        uavs = self._table().uavs
        out = []
        for row in self._rows(now, focus):
            pose = self._pose(uavs[row], now)
            if pose is None:
                continue
            u, tel, pos = pose
            heading = self._heading(u.id, pos)
            velocity = tel.velocity
            a = m.current(u.id)
            if a is not None and a.method == "make-way" and heading is not None:
                # its way out was checked clear of the other; it is turning onto it, and its
                # momentary velocity (still at the other) would only hold it where it stands
                sp = max(math.hypot(velocity[0], velocity[1]), self.cfg.resume_speed)
                velocity = (heading[0] * sp, heading[1] * sp, velocity[2])
            out.append(
                Track(
                    uav_id=u.id,
                    position=pos,  # type: ignore[arg-type]
                    velocity=velocity,
                    radius=u.radius,
                    airborne=not tel.landed,
                    can_hold=self._can_hold(u.id, tel),
                    heading=heading,
                )
            )
        return out

    def _can_hold(self, uav_id: str, tel: proto.Telemetry) -> bool:
        m = self.rt.active
        if m is None or uav_id not in m.uavs or uav_id in self.rt.held or uav_id not in self.rt.links:
            return False
        if tel.mode.upper() in ("LAND", "AUTO.LAND", "RTL", "AUTO.RTL"):
            return False
        return m.current(uav_id) is not None and m.uavs[uav_id].phase in ("assigned", "returning")

    def _heading(self, uav_id: str, pos: tuple[float, float, float]) -> tuple[float, float, float] | None:
        """Unit vector from the UAV toward the first node of its path it has not reached."""
        m = self.rt.active
        a = m.current(uav_id) if m is not None else None
        if a is None:
            return None
        # a make-way leg is flown from its first node back (the agent returns to it first)
        first = 0 if a.method == "make-way" else 1
        ahead = [n for n in a.nodes[first:] if n not in a.reached and n in m.graph.index]
        for node in ahead:
            target = m.graph.position(node)
            d = (target[0] - pos[0], target[1] - pos[1], 0.0)
            n = math.hypot(d[0], d[1])
            if n > (0.5 if first == 0 and node == a.nodes[0] else 0.2):
                return (d[0] / n, d[1] / n, 0.0)
        return None
