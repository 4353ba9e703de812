"""Random targets and clutter for a scenario (``coopsar scenario generate --targets N --clutter M``).

Objects go where a search would find them and the fleet can still fly: on the ground or a
platform top, within :data:`SEEN_WITHIN` metres (horizontally) of a graph node so that the
mapping flight passes near them, clear of the structure and of each other, and outside the
clearance of every node and edge the waypoint graph flies (:class:`coopsar.validation.
ObjectCheck`, the same test the validator applies), so the graph's corridors stay open.
The result is parsed again, so it always passes full validation.
"""

from __future__ import annotations

import math

import numpy as np

from coopsar.geometry import segment_hits_box
from coopsar.objects import DEFAULT_SIZES, object_envelope
from coopsar.schema import Clutter, Scenario, ScenarioError, Target
from coopsar.validation import ObjectCheck

#: An object is placed within this horizontal distance of some graph node (the flight sees it)
#: with a clear line from that node to the object's top.
SEEN_WITHIN = 3.0
#: Objects keep this gap between their envelopes (things that touch are one cluster to any
#: detector that segments by distance; a search area rarely stacks people against furniture).
SPACING = 0.3

_CLUTTER_KINDS = ("debris", "table", "chair", "cabinet")


def place_objects(scenario: Scenario, seed: int, n_targets: int, n_clutter: int, tries: int = 2000) -> Scenario:
    """``scenario`` with ``n_targets`` random targets and ``n_clutter`` clutter objects added.

    Targets are mannequins (lying or standing) and boxes in equal odds, the kind drawn before
    the place (so kinds that are harder to fit are not under-represented); every object gets
    a random quarter-turn yaw. Existing targets and clutter are kept.

    Raises:
        ScenarioError: when an object finds no free place in ``tries`` draws (path ``$.targets``
            or ``$.clutter``, naming how many were placed).
        ValueError: a negative count.
    """
    if n_targets < 0 or n_clutter < 0:
        raise ValueError(f"--targets and --clutter must be >= 0, got {n_targets} and {n_clutter}")
    from coopsar.scenario import parse_scenario

    rng = np.random.default_rng([seed, 25])
    check = ObjectCheck.of(scenario)
    check.spacing = SPACING
    for obj in [*scenario.targets, *scenario.clutter]:
        check.add(obj)
    targets, clutter = list(scenario.targets), list(scenario.clutter)
    lo, hi = np.array(scenario.arena.min[:2]), np.array(scenario.arena.max[:2])
    for group, count in (("targets", n_targets), ("clutter", n_clutter)):
        into: list = targets if group == "targets" else clutter
        for made in range(count):
            ident = f"{group.removesuffix('s')}{len(into) + 1}"
            obj = _place(rng, check, group, ident, lo, hi, tries)
            if obj is None:
                raise ScenarioError(
                    [(f"$.{group}", f"placed {made} of {count}: no free place found for another in {tries} draws")],
                    f"placement(seed={seed})",
                )
            check.add(obj)
            into.append(obj)
    data = scenario.model_dump(mode="json", exclude_none=True)
    data["targets"] = [t.model_dump(mode="json", exclude_none=True) for t in targets]
    data["clutter"] = [c.model_dump(mode="json", exclude_none=True) for c in clutter]
    note = f" Objects: {n_targets} targets, {n_clutter} clutter (seed {seed})."
    data["description"] = (data.get("description", "") + note).strip()
    return parse_scenario(data, f"placement(seed={seed})")


def _place(
    rng: np.random.Generator, check: ObjectCheck, group: str, ident: str, lo: np.ndarray, hi: np.ndarray, tries: int
) -> Target | Clutter | None:
    if group == "targets":
        kind = "mannequin" if rng.random() < 0.5 else "box"
        pose = ("standing" if rng.random() < 0.3 else "lying") if kind == "mannequin" else None
        key = f"mannequin/{pose}" if pose else kind
    else:
        kind = key = str(rng.choice(_CLUTTER_KINDS))
        pose = None
    half = np.array(DEFAULT_SIZES[key][:2]) / 2
    for _ in range(tries):
        yaw = float(rng.integers(0, 4)) * math.pi / 2
        xy = rng.uniform(lo, hi)
        foot = np.abs(half[::-1]) if round(yaw / (math.pi / 2)) % 2 else half
        z = check.support(np.array([*(xy - foot), np.inf]), np.array([*(xy + foot), np.inf]))
        if z > check.ground and not _on_platform(check, xy, foot, z):
            continue  # only floors: the ground or a platform top, not an obstacle's roof
        position = (round(float(xy[0]), 3), round(float(xy[1]), 3), round(z, 3))
        obj: Target | Clutter
        if group == "targets":
            obj = Target(id=ident, kind=kind, position=position, yaw=yaw, pose=pose)  # type: ignore[arg-type]
        else:
            obj = Clutter(id=ident, kind=kind, position=position, yaw=yaw)  # type: ignore[arg-type]
        if _in_sight(check, obj) and check.problem(obj) is None:
            return obj
    return None


def _in_sight(check: ObjectCheck, obj: Target | Clutter) -> bool:
    """True when some node within :data:`SEEN_WITHIN` has a line to the object's top that no
    structure cuts (so it is in the building, not behind its outer wall)."""
    lo, hi = object_envelope(obj)
    top = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, hi[2] + 0.05])
    near = check.node_pos[np.hypot(*(check.node_pos[:, :2] - top[:2]).T) <= SEEN_WITHIN]
    if near.shape[0] == 0 or len(check.boxes) == 0:
        return near.shape[0] > 0
    blocked = segment_hits_box(near, np.broadcast_to(top, near.shape), check.boxes).any(axis=-1)
    return bool(not blocked.all())


def _on_platform(check: ObjectCheck, xy: np.ndarray, foot: np.ndarray, z: float) -> bool:
    """True when the surface at height ``z`` under the footprint is a platform's whole top."""
    b = check.boxes
    inside = np.all(b.lo[:, :2] <= xy - foot, axis=1) & np.all(b.hi[:, :2] >= xy + foot, axis=1)
    return bool(np.any(inside & b.is_floor & np.isclose(b.hi[:, 2], z)))
