"""Separation at flight time: which UAV must hover now so that two never meet.

Conflict detection (:mod:`gcs.conflicts`) plans the fleet's paths apart in *time*: a UAV
waits at a node or takes another route so that no two are at one place at once. That
plan holds only while every UAV flies to its timetable. A starved computer, a slow
take-off, a wait at an obstacle or an operator's hold puts one of them late, and two
UAVs then meet where the plan had them seconds apart (a third UAV in a building of
1 m branches met its neighbours twice in one mission this way). Nothing onboard sees
the other airframe in time: the scan is a plane at flight height, and a UAV climbing
below it is invisible.

This module is the runtime's last line: from the reported poses and velocities alone
it predicts each pair's closest approach over a short horizon and decides who hovers.

* **Geometry.** A UAV is a vertical cylinder: two are in conflict when their horizontal
  distance is under the sum of their radii plus ``margin_m`` *and* their heights are
  within ``vertical_m``. A UAV on its pad under a corridor flown at 1 m is not in the way;
  one climbing through it is.
* **Prediction.** Constant velocity over ``horizon_s``, sampled; the poses are first
  brought to the same instant (reports arrive at 5 Hz).
* **Who yields.** The airborne, moving UAV flying *into* the other (the larger closing
  speed). A UAV on the ground or hovering still is never asked to hold (it is going
  nowhere, and a hold would replace its planned start delay). If the other cannot be
  held (still, held already, landing), the mover holds only if it would really touch it.
* **Release.** A held UAV resumes when, going on toward its next waypoint, it would stay
  ``release_m`` beyond the conflict distance of every other UAV over the horizon, or its
  next waypoint leads away from the other and the other is not closing: the hysteresis
  and the look at where it *would* go keep it from flapping.
* **Stand-off.** Two UAVs that hold each other, both wanting to go where the other is (a
  head-on meeting in a corridor), cannot be untangled by hovering: that is reported as a
  stand-off, and they stay held until the mission or the operator moves one.

Everything here is a pure function of :class:`Track` values, so it is tested without a
server; :mod:`web.separation` feeds it the live telemetry and sends the holds.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field, replace

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class SeparationConfig:
    """The guard's distances and times (server settings ``separation_*``).

    Attributes:
        margin_m: horizontal room added to the two radii before a pair is in conflict.
        vertical_m: height difference under which two UAVs share a level.
        horizon_s: how far ahead the closest approach is predicted.
        release_m: extra clearance a held UAV needs before it resumes (hysteresis).
        min_hold_s: a hold lasts at least this long (no flapping at 5 Hz reports).
        resume_speed: the speed (m/s) a held UAV is assumed to go on at, toward its next
            waypoint, when the guard asks whether letting it go is safe.
        moving_mps: under this speed a UAV counts as still (it is not asked to hold).
        pass_m: room beyond the two radii at which a UAV may pass one that cannot be held
            (hovering at a refuge, landing), metres.
        samples: time samples over the horizon.
    """

    margin_m: float = 0.45
    vertical_m: float = 0.6
    horizon_s: float = 2.0
    release_m: float = 0.3
    min_hold_s: float = 1.0
    resume_speed: float = 0.6
    moving_mps: float = 0.1
    pass_m: float = 0.1
    samples: int = 11

    def __post_init__(self) -> None:
        for name in ("margin_m", "vertical_m", "horizon_s", "release_m", "min_hold_s", "resume_speed", "pass_m"):
            if getattr(self, name) < 0:
                raise ValueError(f"SeparationConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.samples < 2:
            raise ValueError(f"SeparationConfig.samples must be >= 2, got {self.samples}")


@dataclass(frozen=True)
class Track:
    """One UAV as the guard sees it, at a common instant.

    Attributes:
        uav_id: the UAV.
        position: metres, world frame.
        velocity: m/s.
        radius: its collision radius, metres.
        airborne: off the ground (only an airborne UAV is asked to hold).
        can_hold: it flies an open assignment that a hold pauses (not landing, not held
            by an operator, its link up).
        heading: unit vector toward its next waypoint, if it has one.
    """

    uav_id: str
    position: Vec3
    velocity: Vec3
    radius: float
    airborne: bool = True
    can_hold: bool = True
    heading: Vec3 | None = None


@dataclass(frozen=True)
class Encounter:
    """A pair predicted to come closer than their conflict distance.

    Attributes:
        a, b: the two UAVs.
        distance_m: their horizontal distance now.
        min_distance_m: the predicted least horizontal distance while on one level.
        in_s: when it is reached, seconds from now.
        limit_m: the conflict distance (radii + margin).
    """

    a: str
    b: str
    distance_m: float
    min_distance_m: float
    in_s: float
    limit_m: float


@dataclass
class Decision:
    """What the guard does now.

    Attributes:
        hold: UAVs to hold, each with the encounter that made it.
        release: UAVs held by the guard that may go on.
        standoffs: pairs that hold each other and both want the other's place.
    """

    hold: dict[str, Encounter] = field(default_factory=dict)
    release: set[str] = field(default_factory=set)
    standoffs: list[tuple[str, str]] = field(default_factory=list)


def _sub(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _horizontal(v: Vec3) -> float:
    return math.hypot(v[0], v[1])


def closing_speed(me: Track, other: Track) -> float:
    """How fast ``me`` flies toward ``other`` (m/s, horizontal; negative when flying away)."""
    d = _sub(other.position, me.position)
    n = _horizontal(d)
    if n < 1e-9:
        return _horizontal(me.velocity)
    return (me.velocity[0] * d[0] + me.velocity[1] * d[1]) / n


def wants_toward(me: Track, other: Track) -> bool:
    """Whether ``me``'s next waypoint leads toward ``other`` (unknown: assume it does)."""
    if me.heading is None:
        return True
    d = _sub(other.position, me.position)
    n = _horizontal(d)
    if n < 1e-9:
        return True
    return (me.heading[0] * d[0] + me.heading[1] * d[1]) / n > 0.2


def closest_approach(a: Track, b: Track, cfg: SeparationConfig) -> tuple[float, float]:
    """The least horizontal distance of ``a`` and ``b`` on one level within the horizon, and when.

    Instants when their heights differ by ``vertical_m`` or more do not count; if there
    is none, the distance is infinite.
    """
    best, when = math.inf, 0.0
    for i in range(cfg.samples):
        t = cfg.horizon_s * i / (cfg.samples - 1)
        pa = tuple(p + v * t for p, v in zip(a.position, a.velocity, strict=True))
        pb = tuple(p + v * t for p, v in zip(b.position, b.velocity, strict=True))
        if abs(pa[2] - pb[2]) >= cfg.vertical_m:
            continue
        d = math.hypot(pa[0] - pb[0], pa[1] - pb[1])
        if d < best:
            best, when = d, t
    return best, when


def encounter(a: Track, b: Track, cfg: SeparationConfig, extra_m: float = 0.0) -> Encounter | None:
    """The pair's predicted conflict, or None when they stay apart over the horizon.

    ``extra_m`` widens the conflict distance (the release hysteresis).
    """
    limit = a.radius + b.radius + cfg.margin_m + extra_m
    reach = cfg.horizon_s * (_horizontal(a.velocity) + _horizontal(b.velocity))
    if _horizontal(_sub(a.position, b.position)) >= limit + reach:
        return None  # too far apart to meet within the horizon (most pairs, cheaply)
    dmin, t = closest_approach(a, b, cfg)
    if dmin >= limit:
        return None
    now = _horizontal(_sub(a.position, b.position))
    return Encounter(a.uav_id, b.uav_id, now, dmin, t, limit)


def extent_m(radius: float, velocity: Vec3, cfg: SeparationConfig) -> float:
    """How far from where it is a UAV can reach another within the horizon: its radius plus
    the distance it covers at its speed or at ``resume_speed``, whichever is more (a held
    UAV is judged as if it went on at ``resume_speed``, a make-way leg at least as fast)."""
    return radius + cfg.horizon_s * max(_horizontal(velocity), cfg.resume_speed)


def within_reach(pa: Vec3, extent_a: float, pb: Vec3, extent_b: float, cfg: SeparationConfig) -> bool:
    """Whether two UAVs (positions and :func:`extent_m`) are near enough for any rule here.

    Farther apart, every :func:`encounter` of theirs, at any speed a rule assumes and with
    the release hysteresis, is None: such a pair is never held, never blocks a release and
    is never a stand-off, so a guard may leave it out without changing a decision.
    """
    return _horizontal(_sub(pa, pb)) < extent_a + extent_b + cfg.margin_m + cfg.release_m


def _pairs(tracks: list[Track], focus: str | None) -> list[tuple[Track, Track]]:
    """Every pair in list order, or only the pairs with ``focus`` (in the same order)."""
    if focus is None:
        return list(itertools.combinations(tracks, 2))
    at = next((i for i, t in enumerate(tracks) if t.uav_id == focus), None)
    if at is None:
        return []
    f = tracks[at]
    return [(t, f) for t in tracks[:at]] + [(f, t) for t in tracks[at + 1 :]]


def intended(t: Track, cfg: SeparationConfig) -> Track:
    """``t`` as it would move if it went on now: at ``resume_speed`` toward its next waypoint."""
    if t.heading is None:
        return t
    h, v = t.heading, cfg.resume_speed
    return replace(t, velocity=(h[0] * v, h[1] * v, 0.0))


def _clear(a: Track, b: Track, b_held: bool, cfg: SeparationConfig) -> bool:
    """Whether held ``a`` may go on as far as ``b`` is concerned.

    It may when, going on toward its next waypoint (and ``b`` too if held), the pair keeps
    ``release_m`` more than the conflict distance over the horizon; or when its way leads
    away from ``b`` and ``b`` is not closing on it.
    """
    other = intended(b, cfg) if b_held else b
    if encounter(intended(a, cfg), other, cfg, extra_m=cfg.release_m) is None:
        return True
    return not wants_toward(a, b) and closing_speed(b, a) <= 0.05


def _speed(t: Track) -> float:
    return math.sqrt(sum(v * v for v in t.velocity))


def _yielder(a: Track, b: Track, enc: Encounter, held: set[str], cfg: SeparationConfig) -> str | None:
    """Which of an encounter's pair holds: the airborne one flying into the other.

    Only a moving UAV is asked to hold: one that is still (hovering out a planned start
    delay, dwelling at its goal) is not going anywhere, and a hold would replace the
    reason it waits. When only one of them can be held (the other is still, held already,
    on the ground, or not holdable), that one holds only if it would really touch the
    other: it may pass a hovering UAV at the margin (two parallel corridors).
    """
    options = [t for t in (a, b) if t.airborne and t.can_hold and t.uav_id not in held and _speed(t) > cfg.moving_mps]
    if not options:
        return None
    if len(options) == 1:
        touching = enc.min_distance_m < a.radius + b.radius + cfg.pass_m
        return options[0].uav_id if touching else None
    ca, cb = closing_speed(a, b), closing_speed(b, a)
    if abs(ca - cb) >= 0.05:
        return a.uav_id if ca > cb else b.uav_id
    # as fast into each other (both climbing, or crossing): the faster, then the one whose
    # waypoint leads into the other, then the id, decide
    sa, sb = _speed(a), _speed(b)
    if abs(sa - sb) >= 0.05:
        return a.uav_id if sa > sb else b.uav_id
    ta, tb = wants_toward(a, b), wants_toward(b, a)
    if ta != tb:
        return a.uav_id if ta else b.uav_id
    return min(a.uav_id, b.uav_id)


def decide(
    tracks: list[Track],
    held: dict[str, float],
    now: float,
    cfg: SeparationConfig,
    focus: str | None = None,
    passing: frozenset[frozenset[str]] = frozenset(),
) -> Decision:
    """The holds and releases for this instant.

    Args:
        tracks: every UAV with a fresh report, at one instant.
        held: UAVs the guard holds now, each with the time its hold began.
        now: the instant (same clock as ``held``).
        cfg: the distances and times.
        focus: only this UAV's pairs are checked, for holds, its own release and
            stand-offs (a report from it changed nothing else); None checks everything.
        passing: pairs let past each other at the collision distance itself (the radii,
            no margin): a stand-off that hovering and making way did not untangle.
    """
    out = Decision()
    contact = replace(cfg, margin_m=0.0, pass_m=0.0)
    holding = set(held)
    by_id = {t.uav_id: t for t in tracks}
    for a, b in _pairs(tracks, focus):
        rules = contact if frozenset((a.uav_id, b.uav_id)) in passing else cfg
        enc = encounter(a, b, rules)
        if enc is None:
            continue
        who = _yielder(a, b, enc, holding, rules)
        if who is not None:
            out.hold[who] = enc
            holding.add(who)
    for uid, since in held.items():
        me = by_id.get(uid)
        if me is None or now - since < cfg.min_hold_s or (focus is not None and uid != focus):
            continue
        others = [t for t in tracks if t.uav_id != uid]
        if all(_clear(me, o, o.uav_id in held, cfg) for o in others):
            out.release.add(uid)
    for uid in sorted(held):
        for other in sorted(held):
            if uid < other and uid in by_id and other in by_id and focus in (None, uid, other):
                a, b = by_id[uid], by_id[other]
                both_held = uid not in out.release and other not in out.release
                both_held = both_held and frozenset((uid, other)) not in passing
                meet = encounter(intended(a, cfg), intended(b, cfg), cfg) is not None
                if both_held and meet and wants_toward(a, b) and wants_toward(b, a):
                    out.standoffs.append((uid, other))
    return out


def _cross(o: Vec3, a: Vec3, b: Vec3) -> float:
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def _point_segment(p: Vec3, a: Vec3, b: Vec3) -> float:
    ab = (b[0] - a[0], b[1] - a[1])
    n = ab[0] ** 2 + ab[1] ** 2
    s = 0.0 if n < 1e-12 else min(1.0, max(0.0, ((p[0] - a[0]) * ab[0] + (p[1] - a[1]) * ab[1]) / n))
    return math.hypot(p[0] - a[0] - s * ab[0], p[1] - a[1] - s * ab[1])


def segment_distance(a: Vec3, b: Vec3, c: Vec3, d: Vec3) -> float:
    """Horizontal distance between segments ``a``-``b`` and ``c``-``d`` (0 when they cross)."""
    d1, d2 = _cross(c, d, a), _cross(c, d, b)
    d3, d4 = _cross(a, b, c), _cross(a, b, d)
    if ((d1 > 0) != (d2 > 0)) and ((d3 > 0) != (d4 > 0)) and d1 * d2 != 0 and d3 * d4 != 0:
        return 0.0
    return min(_point_segment(a, c, d), _point_segment(b, c, d), _point_segment(c, a, b), _point_segment(d, a, b))


def routes_apart(mine: list[Vec3], theirs: list[Vec3], clearance: float) -> bool:
    """Whether two routes (polylines, horizontal) keep ``clearance`` everywhere.

    A single point is a route too (a UAV with no leg left). Used after a stand-off: the UAV
    that made way waits until the other's remaining route no longer comes near its own.
    """
    a = mine if len(mine) > 1 else mine * 2
    b = theirs if len(theirs) > 1 else theirs * 2
    return all(
        segment_distance(p, q, r, s) >= clearance for p, q in itertools.pairwise(a) for r, s in itertools.pairwise(b)
    )
