"""The separation guard's decisions, on hand-built encounters and on random pairs (Hypothesis)."""

from __future__ import annotations

import math

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from gcs.separation import (
    SeparationConfig,
    Track,
    closest_approach,
    closing_speed,
    decide,
    encounter,
    extent_m,
    within_reach,
)

CFG = SeparationConfig()
R = 0.4


def track(uid: str, p: tuple[float, float, float], v=(0.0, 0.0, 0.0), **kw) -> Track:
    return Track(uid, p, v, R, **kw)


def test_the_uav_flying_into_a_climbing_one_holds_and_the_climber_goes_on() -> None:
    # the deadends 5 case: uav3 climbs from its pad at C0 while uav1 flies through C0 at 1 m
    climber = track("uav3", (2.56, 4.37, 0.5), (0.0, 0.0, 0.3), heading=(0.0, 1.0, 0.0))
    through = track("uav1", (1.2, 4.37, 1.0), (0.8, 0.0, 0.0), heading=(1.0, 0.0, 0.0))
    d = decide([climber, through], {}, 0.0, CFG)
    assert set(d.hold) == {"uav1"}
    enc = d.hold["uav1"]
    assert enc.min_distance_m < enc.limit_m == pytest.approx(2 * R + CFG.margin_m)
    assert not d.release and not d.standoffs


def test_a_uav_on_its_pad_under_the_corridor_is_not_in_the_way() -> None:
    parked = track("uav2", (3.0, 0.0, 0.0), airborne=False)
    flier = track("uav1", (1.0, 0.0, 1.0), (1.0, 0.0, 0.0))
    assert encounter(parked, flier, CFG) is None
    assert not decide([parked, flier], {}, 0.0, CFG).hold


def test_a_uav_on_the_ground_is_never_the_one_held() -> None:
    # the flier cannot be held (an operator holds it), the other is still on its pad at flight height's reach
    grounded = track("uav2", (2.0, 0.0, 0.7), airborne=False)
    flier = track("uav1", (1.0, 0.0, 1.0), (0.5, 0.0, 0.0), can_hold=False)
    assert not decide([grounded, flier], {}, 0.0, CFG).hold


def test_head_on_the_faster_holds_and_passing_a_hovering_uav_at_the_margin_is_allowed() -> None:
    a = track("a", (0.0, 0.0, 1.0), (0.9, 0.0, 0.0))
    b = track("b", (3.0, 0.0, 1.0), (-0.4, 0.0, 0.0))
    d = decide([a, b], {}, 0.0, CFG)
    assert set(d.hold) == {"a"}
    # a hovers (held); b passes it 1.1 m to the side: inside the margin, not touching
    held_a = track("a", (0.0, 0.0, 1.0))
    passing = track("b", (2.0, 1.1, 1.0), (-0.8, 0.0, 0.0))
    assert encounter(held_a, passing, CFG) is not None
    assert not decide([held_a, passing], {"a": 0.0}, 0.5, CFG).hold
    # b flying straight into the hovering a is held too
    into = track("b", (2.0, 0.1, 1.0), (-0.8, 0.0, 0.0), heading=(-1.0, 0.0, 0.0))
    assert set(decide([held_a, into], {"a": 0.0}, 0.5, CFG).hold) == {"b"}


def test_release_waits_for_clearance_with_hysteresis_and_the_minimum_hold() -> None:
    held = track("a", (0.0, 0.0, 1.0), heading=(1.0, 0.0, 0.0))
    limit = 2 * R + CFG.margin_m
    leaving_near = track("b", (limit + 0.1, 0.0, 1.0), (0.5, 0.0, 0.0))
    assert not decide([held, leaving_near], {"a": 0.0}, 5.0, CFG).release  # inside the hysteresis
    leaving_far = track("b", (limit + CFG.release_m + 0.05, 0.0, 1.0), (0.8, 0.0, 0.0))
    assert decide([held, leaving_far], {"a": 0.0}, 5.0, CFG).release == {"a"}
    assert not decide([held, leaving_far], {"a": 4.5}, 5.0, CFG).release  # under min_hold_s
    # b is as far but slower than a would follow at: a would close in on it again, so it stays
    slow = track("b", (limit + CFG.release_m + 0.05, 0.0, 1.0), (0.3, 0.0, 0.0))
    assert not decide([held, slow], {"a": 0.0}, 5.0, CFG).release
    # its waypoint leads away from b and b is not closing: it may go even while near
    away = track("a", (0.0, 0.0, 1.0), heading=(-1.0, 0.0, 0.0))
    assert decide([away, track("b", (0.9, 0.0, 1.0))], {"a": 0.0}, 5.0, CFG).release == {"a"}


def test_two_held_uavs_that_each_need_the_others_place_are_a_standoff() -> None:
    a = track("a", (0.0, 0.0, 1.0), heading=(1.0, 0.0, 0.0))
    b = track("b", (1.0, 0.0, 1.0), heading=(-1.0, 0.0, 0.0))
    d = decide([a, b], {"a": 0.0, "b": 0.0}, 5.0, CFG)
    assert d.standoffs == [("a", "b")] and not d.release
    # one of them can turn away: it goes, no stand-off
    b_away = track("b", (1.0, 0.0, 1.0), heading=(1.0, 0.0, 0.0))
    d = decide([a, b_away], {"a": 0.0, "b": 0.0}, 5.0, CFG)
    assert d.release == {"b"} and not d.standoffs
    # hovering 2 m apart, head-on: letting either go would bring them together again
    far_a = track("a", (0.0, 0.0, 1.0), heading=(1.0, 0.0, 0.0))
    far_b = track("b", (2.0, 0.0, 1.0), heading=(-1.0, 0.0, 0.0))
    d = decide([far_a, far_b], {"a": 0.0, "b": 0.0}, 5.0, CFG)
    assert not d.release and d.standoffs == [("a", "b")]


def test_focus_checks_only_that_uavs_pairs() -> None:
    a = track("a", (0.0, 0.0, 1.0), (1.0, 0.0, 0.0))
    b = track("b", (1.5, 0.0, 1.0))
    c = track("c", (10.0, 0.0, 1.0))
    assert set(decide([a, b, c], {}, 0.0, CFG, focus="c").hold) == set()
    assert set(decide([a, b, c], {}, 0.0, CFG, focus="a").hold) == {"a"}


def test_bad_settings_are_refused_by_name() -> None:
    with pytest.raises(ValueError, match="horizon_s"):
        SeparationConfig(horizon_s=-1.0)
    with pytest.raises(ValueError, match="samples"):
        SeparationConfig(samples=1)


coord = st.floats(-20, 20, allow_nan=False)
speed = st.floats(-1.5, 1.5, allow_nan=False)
height = st.floats(0.0, 3.0, allow_nan=False)


@given(coord, coord, height, speed, speed, coord, coord, height, speed, speed)
@example(0.0, 0.9375, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0)  # 0.9375 m: inside the margin, not touching
def test_random_pairs_obey_the_geometry(ax, ay, az, avx, avy, bx, by, bz, bvx, bvy) -> None:
    a = track("a", (ax, ay, az), (avx, avy, 0.0))
    b = track("b", (bx, by, bz), (bvx, bvy, 0.0))
    dmin, t = closest_approach(a, b, CFG)
    now = math.hypot(ax - bx, ay - by)
    if abs(az - bz) >= CFG.vertical_m:
        assert dmin == math.inf
    else:
        assert dmin <= now + 1e-9 and 0.0 <= t <= CFG.horizon_s
    enc = encounter(a, b, CFG)
    assert (enc is not None) == (dmin < 2 * R + CFG.margin_m)
    d = decide([a, b], {}, 0.0, CFG)
    moving = [t for t in (a, b) if math.hypot(*t.velocity) > CFG.moving_mps]
    if enc is None or not moving:
        assert not d.hold
    elif len(moving) == 1:
        touching = enc.min_distance_m < 2 * R + CFG.pass_m  # the room to pass one that cannot be held
        assert list(d.hold) == ([moving[0].uav_id] if touching else [])
    else:
        (who,) = d.hold
        me, other = (a, b) if who == "a" else (b, a)
        if abs(closing_speed(a, b) - closing_speed(b, a)) >= 0.05:
            # the one that holds is the one flying faster into the other
            assert closing_speed(me, other) > closing_speed(other, me)


def test_routes_apart_sees_crossings_near_passes_and_single_points() -> None:
    from gcs.separation import routes_apart, segment_distance

    assert segment_distance((0, 0, 1), (2, 0, 1), (1, -1, 1), (1, 1, 1)) == 0.0  # crossing
    assert segment_distance((0, 0, 1), (2, 0, 1), (3, 0.5, 1), (3, 2, 1)) == pytest.approx(math.hypot(1, 0.5))
    mine = [(0.0, 0.0, 1.0), (4.0, 0.0, 1.0)]
    assert not routes_apart(mine, [(2.0, 3.0, 1.0), (2.0, -3.0, 1.0)], 0.9)
    assert not routes_apart(mine, [(2.0, 0.5, 1.0)], 0.9)  # a UAV hovering beside the route
    assert routes_apart(mine, [(2.0, 1.0, 1.0), (6.0, 1.0, 1.0)], 0.9)
    assert routes_apart([(0.0, 5.0, 1.0)], mine, 0.9)


def test_a_passing_pair_is_held_only_short_of_contact() -> None:
    # a hovers; b would go by 0.85 m from it: inside the margin, clear of the two radii
    a = track("a", (0.0, 0.0, 1.0))
    b = track("b", (1.5, 0.85, 1.0), (-0.8, 0.0, 0.0), heading=(-1.0, 0.0, 0.0))
    assert set(decide([a, b], {"a": 0.0}, 5.0, CFG).hold) == {"b"}
    passing = frozenset({frozenset({"a", "b"})})
    assert not decide([a, b], {"a": 0.0}, 5.0, CFG, passing=passing).hold
    into = track("b", (1.5, 0.5, 1.0), (-0.8, 0.0, 0.0), heading=(-1.0, 0.0, 0.0))
    assert set(decide([a, into], {"a": 0.0}, 5.0, CFG, passing=passing).hold) == {"b"}
    # a passing pair held both ways is no stand-off any more (the deadlock breaker let one go)
    both = decide(
        [track("a", (0.0, 0.0, 1.0), heading=(1.0, 0.0, 0.0)), track("b", (1.0, 0.0, 1.0), heading=(-1.0, 0.0, 0.0))],
        {"a": 0.0, "b": 0.0},
        5.0,
        CFG,
        passing=passing,
    )
    assert not both.standoffs


@st.composite
def fleets(draw: st.DrawFn) -> tuple[list[Track], dict[str, float]]:
    """Up to 8 UAVs about one level in a 5 m square (so that pairs meet), some held."""
    n = draw(st.integers(2, 8))
    tracks = []
    for i in range(n):
        p = (draw(st.floats(0, 5)), draw(st.floats(0, 5)), draw(st.floats(0.8, 1.3)))
        v = (draw(speed), draw(speed), draw(st.floats(-0.3, 0.3)))
        heading = draw(st.one_of(st.none(), st.sampled_from([(1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.6, 0.8, 0.0)])))
        airborne, can_hold = (
            draw(st.sampled_from([True, True, True, False])),
            draw(st.sampled_from([True, True, False])),
        )
        tracks.append(Track(f"u{i}", p, v, R, airborne, can_hold, heading))
    held = {t.uav_id: draw(st.floats(-3.0, 0.0)) for t in tracks if draw(st.booleans())}
    return tracks, held


@settings(max_examples=300)
@given(st.data())
def test_a_focused_decision_needs_only_the_uavs_within_reach(data: st.DataObject) -> None:
    """The guard builds tracks only near the reporting UAV (web.separation); that must not
    change a decision, and a focused decision concerns only the pairs of the focus."""
    tracks, held = data.draw(fleets())
    focus = data.draw(st.sampled_from([t.uav_id for t in tracks]))
    me = next(t for t in tracks if t.uav_id == focus)
    ext = extent_m(me.radius, me.velocity, CFG)
    near = [t for t in tracks if within_reach(me.position, ext, t.position, extent_m(t.radius, t.velocity, CFG), CFG)]
    full = decide(tracks, held, 0.0, CFG, focus=focus)
    assert decide(near, held, 0.0, CFG, focus=focus) == full
    assert all(focus in (enc.a, enc.b) for enc in full.hold.values())
    assert full.release <= {focus} and all(focus in pair for pair in full.standoffs)
