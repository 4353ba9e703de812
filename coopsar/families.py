"""Procedural building families: rooms with doors, shelf aisles, pillar fields, low clutter,
mezzanines and dead ends (``coopsar scenario generate --family NAME --seed N``).

Each family builds one kind of indoor difficulty the hand-made test buildings of issue 18
hold and the original hall generator (:mod:`coopsar.generate`) does not: gaps of 0.9 to
1.6 m, obstacles below the scan plane, levels flown both over and under. The graph is
explicit: every edge through a gap (a door, an aisle, between two pillars, into a dead
end) is listed by the family along the gap's axis, and the open-space edges are the
line-of-sight pairs that keep :data:`OPEN_CLEARANCE` from every box, so no edge slants
through a narrow gap. :attr:`Building.gaps` lists each gap with its claimed width and a
point on its axis where the clearance is half that width (tests check it).

Held-out split (see ``docs/ARCHITECTURE.md``, "Procedural buildings"): a seed belongs to
the validation split when ``sha256(f"{family}:{seed}")`` has its first byte below 52 (about
20 % of seeds), and validation seeds, and only they, build the family's last layout
variant. Training therefore never sees a validation building nor its layout variant.
"""

from __future__ import annotations

import hashlib
import itertools
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from coopsar.geometry import Boxes, segment_clear
from coopsar.scenario import Scenario, ScenarioError, parse_scenario

FLIGHT_Z = 1.0
WALL_T = 0.1
RADIUS = 0.4
#: Line-of-sight edges in open space keep this much clearance (more than the UAV radius),
#: so that only the family's own axis edges pass through a narrow gap.
OPEN_CLEARANCE = 0.5
DOOR_RANGE = (0.9, 1.6)
AISLE_RANGE = (1.0, 1.6)
PILLAR_GAP_RANGE = (1.0, 1.6)
BRANCH_RANGE = (1.0, 1.6)
#: A seed is in the validation split when its hash's first byte is below this (52/256 ~ 20 %).
VALIDATION_BYTE = 52

Split = Literal["train", "validation"]
GapKind = Literal["door", "aisle", "pillars", "branch"]


@dataclass(frozen=True)
class Gap:
    """A narrow passage the building claims: its kind, width and a point mid-gap on its axis."""

    kind: GapKind
    width: float
    centre: tuple[float, float, float]


@dataclass
class Building:
    """One generated building: the validated scenario and what it claims about itself."""

    family: str
    variant: str
    seed: int
    split: Split
    scenario: Scenario
    gaps: list[Gap] = field(default_factory=list)


@dataclass
class _Plan:
    """What a family builder lays out: boxes, nodes, axis edges and claimed gaps."""

    width: float
    depth: float
    height: float = 2.4
    boxes: list[dict] = field(default_factory=list)
    nodes: list[dict] = field(default_factory=list)
    links: list[tuple[str, str]] = field(default_factory=list)
    gaps: list[Gap] = field(default_factory=list)
    homes: list[str] = field(default_factory=list)

    def box(self, kind: str, lo: list[float], hi: list[float]) -> None:
        self.boxes.append({"id": f"{kind}{len(self.boxes)}", "kind": kind, "min": lo, "max": hi})

    def wall(self, x0: float, y0: float, x1: float, y1: float, top: float | None = None) -> None:
        if x1 - x0 > 1e-6 and y1 - y0 > 1e-6:
            self.box("wall", [x0, y0, 0.0], [x1, y1, self.height if top is None else top])

    def node(self, ident: str, x: float, y: float, z: float = FLIGHT_Z, kind: str = "waypoint") -> str:
        self.nodes.append({"id": ident, "position": [round(x, 4), round(y, 4), round(z, 4)], "kind": kind})
        return ident

    def link(self, a: str, b: str) -> None:
        self.links.append((a, b))

    def chain(self, ids: list[str]) -> None:
        for a, b in itertools.pairwise(ids):
            self.link(a, b)

    def gap(self, kind: GapKind, width: float, x: float, y: float, z: float = FLIGHT_Z) -> None:
        self.gaps.append(Gap(kind, round(width, 4), (round(x, 4), round(y, 4), z)))


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return round(float(rng.uniform(lo, hi)), 3)


# ---------------------------------------------------------------------- families
def _rooms(rng: np.random.Generator, variant: str) -> _Plan:
    """Rooms in a row, off a corridor through one door each, or (``enfilade``) door to door."""
    n = int(rng.integers(3, 5))
    rw, rd = _u(rng, 3.0, 4.0), _u(rng, 3.0, 4.0)
    corridor = 0.0 if variant == "enfilade" else _u(rng, 1.7, 2.2)
    y_room = corridor + WALL_T if corridor else 0.0
    p = _Plan(width=n * rw, depth=y_room + rd)
    for i in range(n):
        p.node(f"R{i}", i * rw + rw / 2, y_room + rd / 2, kind="task")
    if corridor:
        for i in range(1, n):
            p.wall(i * rw - WALL_T / 2, y_room, i * rw + WALL_T / 2, p.depth)
        p.homes = [p.node("C0", 0.9, corridor / 2), p.node(f"C{n + 1}", p.width - 0.9, corridor / 2)]
        for i in range(n):
            d, x0 = _u(rng, *DOOR_RANGE), i * rw
            dx = _u(rng, x0 + d / 2 + 0.6, x0 + rw - d / 2 - 0.6)
            p.wall(x0, corridor, dx - d / 2, y_room)
            p.wall(dx + d / 2, corridor, x0 + rw, y_room)
            p.gap("door", d, dx, corridor + WALL_T / 2)
            p.link(p.node(f"C{i + 1}", dx, corridor / 2), p.node(f"D{i}", dx, y_room + 0.8))
        return p
    p.homes = [p.node("H0", 0.9, 0.9), p.node("H1", 0.9, rd - 0.9)]
    for i in range(1, n):  # a door in every partition
        d, x = _u(rng, *DOOR_RANGE), i * rw
        dy = _u(rng, d / 2 + 0.6, rd - d / 2 - 0.6)
        p.wall(x - WALL_T / 2, 0.0, x + WALL_T / 2, dy - d / 2)
        p.wall(x - WALL_T / 2, dy + d / 2, x + WALL_T / 2, rd)
        p.gap("door", d, x, dy)
        p.link(p.node(f"E{i}a", x - 0.8, dy), p.node(f"E{i}b", x + 0.8, dy))
    return p


def _aisles(rng: np.random.Generator, variant: str) -> _Plan:
    """Shelf rows along x with aisles between them; ``cross`` splits the rows by a cross aisle."""
    n_shelves = int(rng.integers(3, 5))
    length = _u(rng, 6.0, 9.0)
    end, strip = _u(rng, 1.8, 2.4), _u(rng, 1.6, 2.0)
    cross = _u(rng, 1.8, 2.2) if variant == "cross" else 0.0
    depths = [_u(rng, 0.6, 1.0) for _ in range(n_shelves)]
    aisles = [_u(rng, *AISLE_RANGE) for _ in range(n_shelves - 1)]
    width = 2 * end + length + cross
    depth = 2 * strip + sum(depths) + sum(aisles)
    p = _Plan(width=width, depth=depth)
    spans = [(end, end + length)] if not cross else [(end, end + length / 2), (end + length / 2 + cross, width - end)]
    y = strip
    for k, sd in enumerate(depths):
        for x0, x1 in spans:
            p.box("obstacle", [x0, y, 0.0], [x1, y + sd, 2.0])
        y += sd
        if k < len(aisles):
            a = aisles[k]
            yc = y + a / 2
            for s, (x0, x1) in enumerate(spans):
                p.gap("aisle", a, (x0 + x1) / 2, yc)
                n_in = max(2, int(np.ceil((x1 - x0) / 2.5)) + 1)
                xs = np.linspace(x0 - 0.7, x1 + 0.7, n_in + 2)  # the mouths 0.7 m outside
                ids = [p.node(f"A{k}_{s}_{j}", float(x), yc) for j, x in enumerate(xs)]
                p.nodes[-(len(ids) // 2) - 1]["kind"] = "task"
                p.chain(ids)
            y += a
    for label, yy in (("S", strip / 2), ("N", depth - strip / 2)):
        for j, x in enumerate(np.linspace(0.9, width - 0.9, 4)):
            p.node(f"{label}{j}", float(x), yy, kind="task" if j == 2 else "waypoint")
    p.homes = ["S0", "N0"]
    return p


def _pillars(rng: np.random.Generator, variant: str) -> _Plan:
    """A field of square pillars with gaps of 1.0 to 1.6 m; ``colonnade`` is one long row."""
    nx = int(rng.integers(4, 7)) if variant == "colonnade" else int(rng.integers(3, 5))
    ny = 1 if variant == "colonnade" else int(rng.integers(2, 4))
    side = _u(rng, 0.3, 0.5)
    gx = [_u(rng, *PILLAR_GAP_RANGE) for _ in range(nx - 1)]
    gy = [_u(rng, *PILLAR_GAP_RANGE) for _ in range(ny - 1)]
    margin = 1.8
    xs_lo = margin + np.concatenate([[0.0], np.cumsum(np.array(gx) + side)])
    ys_lo = margin + np.concatenate([[0.0], np.cumsum(np.array(gy) + side)]) if gy else np.array([margin])
    p = _Plan(width=float(xs_lo[-1] + side + margin), depth=float(ys_lo[-1] + side + margin))
    for x0 in xs_lo:
        for y0 in ys_lo:
            p.box("obstacle", [float(x0), float(y0), 0.0], [float(x0 + side), float(y0 + side), p.height])
    lane = 0.9  # outer lanes this far from the pillar faces
    nodes_x = [xs_lo[0] - lane, *(xs_lo[1:] - np.array(gx) / 2), xs_lo[-1] + side + lane]
    nodes_y = [ys_lo[0] - lane, *(ys_lo[1:] - np.array(gy) / 2), ys_lo[-1] + side + lane]
    grid = [[p.node(f"P{i}_{j}", float(x), float(y)) for j, y in enumerate(nodes_y)] for i, x in enumerate(nodes_x)]
    for i in range(len(nodes_x)):
        for j in range(len(nodes_y)):
            if i + 1 < len(nodes_x):
                p.link(grid[i][j], grid[i + 1][j])
            if j + 1 < len(nodes_y):
                p.link(grid[i][j], grid[i][j + 1])
    for i in range(1, len(nodes_x) - 1):  # between pillar columns i-1 and i, crossed by the y edges
        for j in range(len(ys_lo)):
            p.gap("pillars", gx[i - 1], float(nodes_x[i]), float(ys_lo[j] + side / 2))
    for j in range(1, len(nodes_y) - 1):
        for i in range(len(xs_lo)):
            p.gap("pillars", gy[j - 1], float(xs_lo[i] + side / 2), float(nodes_y[j]))
    far_x, far_y = len(nodes_x) - 1, len(nodes_y) - 1
    for i, j in ((far_x, far_y), (far_x // 2, far_y), (far_x, 0)):
        p.nodes[i * len(nodes_y) + j]["kind"] = "task"
    if ny > 1:
        p.nodes[(far_x // 2) * len(nodes_y) + far_y // 2]["kind"] = "task"
    p.homes = [grid[0][0], grid[0][-1]]
    return p


def _clutter(rng: np.random.Generator, variant: str) -> _Plan:
    """A hall strewn with boxes below the scan plane (0.2 to 0.55 m) and crates up to 0.85 m."""
    p = _Plan(width=_u(rng, 9.0, 13.0), depth=_u(rng, 7.0, 9.0))
    if variant == "rows":  # pallets in rows across the hall
        for x in np.arange(2.2, p.width - 1.5, 2.4):
            y = 1.2
            while y < p.depth - 1.8:
                ly, top = _u(rng, 0.8, 1.6), _u(rng, 0.2, 0.85)
                p.box("obstacle", [float(x), y, 0.0], [float(x) + _u(rng, 0.6, 1.0), y + ly, top])
                y += ly + _u(rng, 0.9, 1.6)
    else:
        for _ in range(int(rng.integers(8, 14))):
            sx, sy = _u(rng, 0.4, 1.2), _u(rng, 0.4, 1.2)
            cx, cy = _u(rng, 1.2, p.width - 1.2), _u(rng, 1.2, p.depth - 1.2)
            top = _u(rng, 0.2, 0.55) if rng.random() < 0.6 else _u(rng, 0.7, 0.85)
            p.box("obstacle", [cx - sx / 2, cy - sy / 2, 0.0], [cx + sx / 2, cy + sy / 2, top])
    boxes = _boxes(p.boxes + _hall(p))
    pts: list[tuple[float, float]] = []
    for x in np.arange(0.8, p.width - 0.7, 1.4):
        for y in np.arange(0.8, p.depth - 0.7, 1.4):
            q = np.array([[x + _u(rng, -0.2, 0.2), y + _u(rng, -0.2, 0.2), FLIGHT_Z]])
            if segment_clear(q, q, boxes, OPEN_CLEARANCE)[0]:
                pts.append((float(q[0, 0]), float(q[0, 1])))
    for k, (x, y) in enumerate(pts):
        p.node(f"N{k}", x, y, kind="task" if k % 5 == 2 else "waypoint")
    p.homes = [f"N{0}", f"N{len(pts) - 1}"]
    return p


def _mezzanine(rng: np.random.Generator, variant: str) -> _Plan:
    """A hall with a raised slab flown over and under; ``stage`` adds a 0.6 to 1.0 m stage."""
    p = _Plan(width=_u(rng, 10.0, 14.0), depth=_u(rng, 7.0, 9.0), height=4.4)
    xs = round(p.width * _u(rng, 0.45, 0.6), 3)
    bottom = _u(rng, 2.0, 2.2)
    top = bottom + 0.2
    p.box("platform", [xs, 0.0, bottom], [p.width, p.depth, top])
    ys = np.linspace(1.2, p.depth - 1.2, 3)
    for j, y in enumerate(float(v) for v in ys):
        p.node(f"G0_{j}", 1.0, y)
        p.node(f"G1_{j}", xs - 1.2, y)
        p.node(f"M{j}", (xs + p.width) / 2, y)  # under the slab
        p.node(f"U{j}", p.width - 1.2, y, kind="task" if j != 1 else "waypoint")
        p.node(f"L{j}", xs - 1.2, y, top + FLIGHT_Z)  # beside the slab, at the upper level
        p.node(f"O{j}", p.width - 1.2, y, top + FLIGHT_Z, kind="task")  # on top of it
    if variant == "stage":
        sh = _u(rng, 0.6, 1.0)
        sw, sd = _u(rng, 2.0, min(3.5, xs - 2.4)), _u(rng, 2.0, 3.0)
        p.box("platform", [0.0, p.depth - sd, 0.0], [sw, p.depth, sh])
        p.node("ST0", sw / 2, p.depth - sd / 2, sh + FLIGHT_Z, kind="task")
        p.node("ST1", sw + 1.0, p.depth - sd / 2, sh + FLIGHT_Z)
        p.nodes = [n for n in p.nodes if n["id"] != "G0_2"]
    p.homes = ["G0_0", "G1_0"]
    return p


def _deadends(rng: np.random.Generator, variant: str) -> _Plan:
    """A corridor with dead-end branches on one side (``comb``) or both (``fishbone``)."""
    n = int(rng.integers(3, 5))
    cw = _u(rng, 1.6, 2.0)
    widths = [_u(rng, *BRANCH_RANGE) for _ in range(n)]
    lengths = [_u(rng, 2.5, 4.0) for _ in range(n)]
    pitch = max(widths) + _u(rng, 1.0, 1.6)
    both = variant == "fishbone"
    reach = max(lengths) + 0.6
    y0 = reach if both else 0.0  # the corridor's south side
    p = _Plan(width=1.2 + n * pitch + 1.2, depth=y0 + cw + reach)
    xs = [1.2 + (k + 0.5) * pitch for k in range(n)]
    yc = y0 + cw / 2
    sides = [(+1, y0 + cw)] + ([(-1, y0)] if both else [])
    corridor = [p.node(f"C{k}", x, yc) for k, x in enumerate(xs)]
    for sign, face in sides:
        far = p.depth if sign > 0 else 0.0
        lo_x = 0.0
        for k, x in enumerate(xs):
            w, length = widths[k], lengths[(k + (sign < 0)) % n]
            a, b = sorted((face, far))
            p.wall(lo_x, a, x - w / 2, b)
            end = face + sign * length
            lo, hi = sorted((end, far))
            p.wall(x - w / 2, lo, x + w / 2, hi)
            lo_x = x + w / 2
            p.gap("branch", w, x, face + sign * 0.5)
            tag = "N" if sign > 0 else "S"
            ids = [
                corridor[k],
                p.node(f"B{tag}{k}", x, face + sign * 0.8),
                p.node(f"E{tag}{k}", x, end - sign * 0.7, kind="task"),
            ]
            p.chain(ids)
        a, b = sorted((face, far))
        p.wall(lo_x, a, p.width, b)
    p.homes = [p.node("H0", 0.7, yc), p.node("H1", p.width - 0.7, yc)]
    return p


#: Family -> (builder, layout variants). The last variant of each is reserved for validation.
FAMILIES: dict[str, tuple[Callable[[np.random.Generator, str], _Plan], tuple[str, ...]]] = {
    "rooms": (_rooms, ("corridor", "enfilade")),
    "aisles": (_aisles, ("long", "cross")),
    "pillars": (_pillars, ("hall", "colonnade")),
    "clutter": (_clutter, ("scattered", "rows")),
    "mezzanine": (_mezzanine, ("slab", "stage")),
    "deadends": (_deadends, ("comb", "fishbone")),
}


def split_of(family: str, seed: int) -> Split:
    """The split a ``(family, seed)`` belongs to: validation for about 20 % of seeds, by hash."""
    byte = hashlib.sha256(f"{family}:{seed}".encode()).digest()[0]
    return "validation" if byte < VALIDATION_BYTE else "train"


def seeds_of(family: str, split: Split, count: int, start: int = 0) -> list[int]:
    """The first ``count`` seeds from ``start`` up that fall in ``split`` for ``family``."""
    out, s = [], start
    while len(out) < count:
        if split_of(family, s) == split:
            out.append(s)
        s += 1
    return out


def variant_of(family: str, seed: int) -> str:
    """The layout variant a seed builds: the reserved one exactly for validation seeds."""
    variants = _family(family)[1]
    if split_of(family, seed) == "validation":
        return variants[-1]
    train = variants[:-1]
    return train[seed % len(train)]


def _family(name: str) -> tuple[Callable[[np.random.Generator, str], _Plan], tuple[str, ...]]:
    if name not in FAMILIES:
        raise ValueError(f"unknown building family {name!r} (known: {', '.join(FAMILIES)})")
    return FAMILIES[name]


def _hall(p: _Plan) -> list[dict]:
    t, z, w, h = WALL_T, p.height, p.width, p.depth
    return [
        {"id": "hall_s", "kind": "wall", "min": [-t, -t, 0.0], "max": [w + t, 0.0, z]},
        {"id": "hall_n", "kind": "wall", "min": [-t, h, 0.0], "max": [w + t, h + t, z]},
        {"id": "hall_w", "kind": "wall", "min": [-t, 0.0, 0.0], "max": [0.0, h, z]},
        {"id": "hall_e", "kind": "wall", "min": [w, 0.0, 0.0], "max": [w + t, h, z]},
    ]


def _boxes(dicts: list[dict]) -> Boxes:
    return Boxes(
        np.array([b["min"] for b in dicts], float).reshape(-1, 3),
        np.array([b["max"] for b in dicts], float).reshape(-1, 3),
        np.array([b["kind"] == "platform" for b in dicts], bool),
    )


def _edges(p: _Plan, boxes: Boxes) -> list[list[str]]:
    """The family's axis edges plus every open-space pair clear by :data:`OPEN_CLEARANCE`."""
    pos = np.array([n["position"] for n in p.nodes], float)
    iu, ju = np.triu_indices(len(pos), k=1)
    ok = segment_clear(pos[iu], pos[ju], boxes, OPEN_CLEARANCE)
    pairs = {(p.nodes[i]["id"], p.nodes[j]["id"]) for i, j in zip(iu[ok], ju[ok], strict=True)}
    pairs |= {tuple(sorted(link)) for link in p.links}  # type: ignore[misc]
    return [list(e) for e in sorted(pairs)]


def _assemble(family: str, variant: str, seed: int, p: _Plan, n_uavs: int) -> dict:
    box_dicts = _hall(p) + p.boxes
    boxes = _boxes(box_dicts)
    kinds = {n["id"]: n for n in p.nodes}
    homes = [h for h in p.homes if h in kinds][: max(1, n_uavs)]
    while len(homes) < n_uavs:  # more UAVs than the family's homes: any other ground node
        extra = next(n["id"] for n in p.nodes if n["id"] not in homes and n["position"][2] == FLIGHT_Z)
        homes.append(extra)
    uavs = []
    for i, h in enumerate(homes):
        kinds[h]["kind"] = "home"
        x, y, z = kinds[h]["position"]
        uavs.append(
            {"id": f"uav{i + 1}", "home": {"position": [x, y, round(z - FLIGHT_Z, 4)], "yaw": 0.0}, "radius": RADIUS}
            | {"home_node": h}
        )
    return {
        "version": 1,
        "name": f"{family}-{variant}-{seed}",
        "description": f"Procedural building: family {family}, layout {variant}, seed {seed} "
        f"({split_of(family, seed)} split)",
        "arena": {
            "min": [-0.5, -0.5, 0.0],
            "max": [p.width + 0.5, p.depth + 0.5, max(p.height, 3.0)],
            "boxes": box_dicts,
        },
        "uavs": uavs,
        "graph": {"nodes": p.nodes, "edges": _edges(p, boxes)},
        "missions": [{"type": "mapping", "id": "mapping", "return_home": True}],
    }


def generate_building(family: str, seed: int, n_uavs: int = 2, attempts: int = 20) -> Building:
    """The building of ``family`` for ``seed``: always the same, always valid and connected.

    Raises:
        ValueError: for an unknown family.
        ScenarioError: when no valid layout came out of ``attempts`` draws (a generator bug).
    """
    build, _variants = _family(family)
    variant = variant_of(family, seed)
    rng = np.random.default_rng([seed, sorted(FAMILIES).index(family)])
    last: ScenarioError | None = None
    for _ in range(attempts):
        plan = build(rng, variant)
        data = _assemble(family, variant, seed, plan, n_uavs)
        try:
            scenario = parse_scenario(data, f"generated building {family}:{seed}")
        except ScenarioError as exc:
            last = exc
            continue
        return Building(family, variant, seed, split_of(family, seed), scenario, plan.gaps)
    assert last is not None
    raise last
