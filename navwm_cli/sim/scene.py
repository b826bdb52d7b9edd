"""Procedural apartments: rooms, doorways, coloured furniture (their MJCF is ``sim/mjcf.py``).

An apartment is a rectangle cut into two rows of rooms. Neighbouring rooms are joined by
doorways chosen as a random spanning tree (plus a few extra doors), so every room is
reachable. Every wall face belongs to one room and carries that room's colour. Furniture
is placed by rejection sampling with one rule that keeps the free space connected: any
gap between an object and a wall or another object is either closed (flush) or wide
enough for the robot to pass.

Coordinates: metres, x right / y up on the floor plan, z up; yaw 0 faces +x.
"""

from __future__ import annotations

import math
import re
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from navwm_cli.errors import SimError

WALL_HEIGHT = 2.5  # metres, floor to ceiling
WALL_HALF_THICKNESS = 0.05  # each room's wall face is this thick; two back to back make 0.1 m
DOOR_HEIGHT = 2.1  # metres; a lintel fills the wall above a doorway
MIN_PASSAGE = 0.75  # metres; a narrower gap must be closed (0.36 m robot + planning margins)
FLUSH = 0.03  # metres; a gap at most this wide counts as closed

#: Named colours for furniture (names appear in language instructions).
PALETTE: dict[str, tuple[float, float, float]] = {
    "red": (0.78, 0.12, 0.12),
    "blue": (0.15, 0.3, 0.8),
    "green": (0.15, 0.6, 0.2),
    "yellow": (0.92, 0.8, 0.15),
    "white": (0.93, 0.93, 0.9),
    "black": (0.08, 0.08, 0.08),
    "brown": (0.45, 0.28, 0.12),
    "grey": (0.5, 0.5, 0.5),
    "orange": (0.95, 0.5, 0.1),
    "purple": (0.5, 0.2, 0.65),
    "pink": (0.95, 0.55, 0.7),
    "teal": (0.1, 0.55, 0.55),
}

#: Furniture classes: (depth range, width range, height range) in metres.
#: Depth is along the object's facing direction (local x), width across it (local y).
FURNITURE: dict[str, tuple[tuple[float, float], tuple[float, float], tuple[float, float]]] = {
    "sofa": ((0.8, 0.95), (1.6, 2.2), (0.8, 0.9)),
    "armchair": ((0.75, 0.85), (0.75, 0.9), (0.8, 0.9)),
    "table": ((0.8, 1.0), (1.1, 1.6), (0.72, 0.78)),
    "chair": ((0.45, 0.5), (0.45, 0.5), (0.85, 0.95)),
    "bed": ((1.9, 2.1), (1.3, 1.7), (0.9, 1.1)),
    "cabinet": ((0.45, 0.6), (0.6, 1.2), (0.8, 1.0)),
    "shelf": ((0.3, 0.4), (0.8, 1.2), (1.6, 2.0)),
    "plant": ((0.4, 0.5), (0.4, 0.5), (0.9, 1.4)),
    "lamp": ((0.35, 0.4), (0.35, 0.4), (1.4, 1.7)),
    "tv stand": ((0.4, 0.5), (1.2, 1.7), (1.05, 1.2)),
    "wardrobe": ((0.55, 0.65), (1.0, 1.5), (1.9, 2.1)),
    "desk": ((0.6, 0.7), (1.1, 1.4), (0.74, 0.78)),
    "fridge": ((0.65, 0.7), (0.65, 0.75), (1.7, 1.9)),
}

#: Classes that stand with their back against a wall; the others stand free.
WALL_BACKED = {"sofa", "bed", "cabinet", "shelf", "tv stand", "wardrobe", "desk", "fridge",
               "plant", "lamp"}

#: Which furniture each kind of room draws from.
ROOM_FURNITURE: dict[str, tuple[str, ...]] = {
    "living room": ("sofa", "armchair", "tv stand", "table", "plant", "lamp", "shelf"),
    "kitchen": ("fridge", "table", "chair", "cabinet", "plant"),
    "bedroom": ("bed", "wardrobe", "lamp", "plant", "cabinet", "desk"),
    "bathroom": ("cabinet", "plant", "shelf"),
    "office": ("desk", "chair", "shelf", "plant", "lamp", "cabinet"),
    "hall": ("cabinet", "plant", "shelf", "lamp"),
    "dining room": ("table", "chair", "cabinet", "plant", "shelf"),
}

#: Room kinds in the order they are handed out (largest room first).
ROOM_ORDER = ("living room", "kitchen", "bedroom", "bathroom", "office", "hall", "dining room")

#: Floor finish per room kind.
FLOOR_STYLE = {
    "living room": "wood", "kitchen": "tile", "bedroom": "carpet", "bathroom": "small tile",
    "office": "wood", "hall": "stone", "dining room": "wood",
}


@dataclass(frozen=True)
class Room:
    """A rectangular room: ``rect`` is (xmin, ymin, xmax, ymax) of its floor."""

    name: str
    rect: tuple[float, float, float, float]
    floor_style: str  # wood | tile | small tile | carpet | stone
    floor_rgb: tuple[float, float, float]  # base colour of the floor texture
    wall_rgb: tuple[float, float, float]  # colour of this room's wall faces

    def contains(self, xy: Any) -> bool:
        """True if the point lies on this room's floor."""
        x0, y0, x1, y1 = self.rect
        return bool(x0 <= xy[0] <= x1 and y0 <= xy[1] <= y1)


@dataclass(frozen=True)
class Wall:
    """An axis-aligned wall box standing on the floor."""

    center: tuple[float, float]
    half_size: tuple[float, float]  # half extents along x and y
    room: str  # the room whose face this is (sets its colour)


@dataclass(frozen=True)
class Door:
    """A doorway gap of ``width`` in the wall between two rooms."""

    center: tuple[float, float]
    width: float
    axis: str  # "x" if the wall runs along x (door crossed moving in y), else "y"
    rooms: tuple[str, str]


@dataclass(frozen=True)
class SceneObject:
    """A piece of furniture. ``half_size`` is (depth, width, height) / 2 in its own frame."""

    name: str  # unique in the scene, e.g. "red sofa"
    cls: str  # furniture class, e.g. "sofa"
    colour: str  # palette name, e.g. "red"
    rgb: tuple[float, float, float]
    center: tuple[float, float]
    half_size: tuple[float, float, float]
    yaw: float  # radians, a multiple of pi/2; the object's front faces this direction
    room: str

    @property
    def half_xy(self) -> tuple[float, float]:
        """World-axis half extents of the footprint (axis-aligned yaw)."""
        quarter_turns = int(round(self.yaw / (math.pi / 2))) % 2
        hx, hy = self.half_size[0], self.half_size[1]
        return (hy, hx) if quarter_turns else (hx, hy)


@dataclass
class ApartmentSpec:
    """Everything needed to build, render and plan in one apartment."""

    name: str
    seed: int
    bounds: tuple[float, float, float, float]  # (xmin, ymin, xmax, ymax)
    rooms: list[Room] = field(default_factory=list)
    walls: list[Wall] = field(default_factory=list)
    doors: list[Door] = field(default_factory=list)
    objects: list[SceneObject] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dictionary of the whole spec."""
        return asdict(self)

    def room_at(self, xy: Any) -> Room | None:
        """The room whose floor contains ``xy``, or None."""
        for room in self.rooms:
            if room.contains(xy):
                return room
        return None

    def object_named(self, name: str) -> SceneObject:
        """Look an object up by its unique name."""
        for obj in self.objects:
            if obj.name == name:
                return obj
        raise SimError(f"scene {self.name!r} has no object named {name!r}")

    def obstacle_boxes(self) -> np.ndarray:
        """All collision footprints as an (N, 4) array of (cx, cy, hx, hy)."""
        boxes = [(*w.center, *w.half_size) for w in self.walls]
        boxes += [(*o.center, *o.half_xy) for o in self.objects]
        return np.asarray(boxes, dtype=np.float64).reshape(-1, 4)


_SCENE_NAME = re.compile(r"^apartment-(\d+)$")


def parse_scene_name(name: str) -> int:
    """``"apartment-7"`` -> 7; anything else raises ``SimError``."""
    match = _SCENE_NAME.match(str(name).strip())
    if match is None:
        raise SimError(
            f"unknown scene name {name!r}: expected 'apartment-<seed>', e.g. 'apartment-7'"
        )
    return int(match.group(1))


# --------------------------------------------------------------------------- layout


def _split(rng: np.random.Generator, length: float, parts: int, min_part: float) -> list[float]:
    """Cut [0, length] into ``parts`` pieces of at least ``min_part``; return the cut points."""
    slack = length - parts * min_part
    weights = rng.dirichlet(np.full(parts, 2.0))
    sizes = min_part + slack * weights
    return [float(round(c, 2)) for c in np.cumsum(sizes)[:-1]]


def _room_rects(rng: np.random.Generator) -> tuple[tuple[float, float], list[tuple[float, ...]]]:
    """Pick the apartment size and cut it into two rows of rooms."""
    width = float(round(rng.uniform(8.0, 11.0), 2))
    depth = float(round(rng.uniform(6.0, 8.5), 2))
    counts = [(1, 2), (2, 1), (2, 2), (2, 2), (2, 3), (3, 2), (1, 3), (3, 1)]
    n_bottom, n_top = counts[int(rng.integers(len(counts)))]
    y_cut = float(round(depth * rng.uniform(0.4, 0.6), 2))
    rects: list[tuple[float, ...]] = []
    for n, (y0, y1) in ((n_bottom, (0.0, y_cut)), (n_top, (y_cut, depth))):
        cuts = [0.0, *_split(rng, width, n, 2.6), width]
        rects += [(cuts[i], y0, cuts[i + 1], y1) for i in range(n)]
    return (width, depth), rects


def _shared_edge(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[str, float, float, float] | None:
    """The wall segment two room rects share: (axis, fixed coord, lo, hi), or None.

    Axis "x" is a wall running along x at y = fixed; axis "y" runs along y at x = fixed.
    Segments shorter than 1.5 m (too short for a doorway) count as not shared.
    """
    candidates = []
    for fixed in (a[3], a[1]):  # a's top or bottom edge against b's bottom or top edge
        if math.isclose(fixed, b[1]) or math.isclose(fixed, b[3]):
            candidates.append(("x", fixed, max(a[0], b[0]), min(a[2], b[2])))
    for fixed in (a[2], a[0]):  # a's right or left edge against b's left or right edge
        if math.isclose(fixed, b[0]) or math.isclose(fixed, b[2]):
            candidates.append(("y", fixed, max(a[1], b[1]), min(a[3], b[3])))
    for axis, fixed, lo, hi in candidates:
        if hi - lo >= 1.5:
            return axis, fixed, lo, hi
    return None


def _pick_doors(
    rng: np.random.Generator, rects: list[tuple[float, ...]], names: list[str]
) -> list[Door]:
    """A random spanning tree over neighbouring rooms, plus a few extra doors."""
    edges = [
        (i, j, edge)
        for i in range(len(rects))
        for j in range(i + 1, len(rects))
        if (edge := _shared_edge(rects[i], rects[j])) is not None
    ]
    order = rng.permutation(len(edges))
    parent = list(range(len(rects)))

    def root(i: int) -> int:
        while parent[i] != i:
            i = parent[i]
        return i

    doors = []
    for k in order:
        i, j, (axis, fixed, lo, hi) = edges[k]
        joins = root(i) != root(j)
        if joins or rng.random() < 0.3:
            parent[root(i)] = root(j)
            width = float(round(rng.uniform(0.95, 1.1), 2))
            if hi - lo < 0.6 + width:  # a short shared wall (>= 1.5 m): narrow the door to fit
                width = float(round(hi - lo - 0.6, 2))
            margin = 0.3 + width / 2
            s = float(round(rng.uniform(lo + margin, hi - margin), 2))
            center = (s, fixed) if axis == "x" else (fixed, s)
            doors.append(Door(center, width, axis, (names[i], names[j])))
    return doors


def _room_walls(room: Room, doors: list[Door]) -> list[Wall]:
    """The four inner wall faces of a room, with gaps cut for its doors."""
    x0, y0, x1, y1 = room.rect
    t = WALL_HALF_THICKNESS
    walls = []
    # (axis, fixed coord of the face centre, lo, hi, boundary coordinate)
    sides = [("x", y0 + t / 2, x0, x1, y0), ("x", y1 - t / 2, x0, x1, y1),
             ("y", x0 + t / 2, y0, y1, x0), ("y", x1 - t / 2, y0, y1, x1)]
    for axis, fixed, lo, hi, boundary in sides:
        gaps = sorted(
            (d.center[0] if axis == "x" else d.center[1], d.width)
            for d in doors
            if d.axis == axis and math.isclose(d.center[1] if axis == "x" else d.center[0], boundary)
            and room.name in d.rooms
        )
        start = lo
        for centre, width in [*gaps, (hi + 1e9, 0.0)]:
            end = min(centre - width / 2, hi)
            if end - start > 1e-6:
                mid, half = (start + end) / 2, (end - start) / 2
                center = (mid, fixed) if axis == "x" else (fixed, mid)
                half_size = (half, t / 2) if axis == "x" else (t / 2, half)
                walls.append(Wall(_r2(center), _r2(half_size, 4), room.name))
            start = centre + width / 2
    return walls


def _r2(values: Any, digits: int = 3) -> tuple[float, ...]:
    """Round a pair (or triple) of floats for a tidy, exactly reproducible spec."""
    return tuple(float(round(v, digits)) for v in values)


# ------------------------------------------------------------------------ furniture


def _gaps(box: tuple[float, float, float, float], inner: tuple[float, ...]) -> list[float]:
    """Distances from a footprint (cx, cy, hx, hy) to the four sides of a rect."""
    cx, cy, hx, hy = box
    return [cx - hx - inner[0], cy - hy - inner[1], inner[2] - cx - hx, inner[3] - cy - hy]


def _box_gap(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    """Clearance between two footprints (cx, cy, hx, hy); negative if they overlap."""
    dx = abs(a[0] - b[0]) - a[2] - b[2]
    dy = abs(a[1] - b[1]) - a[3] - b[3]
    if dx > 0 and dy > 0:
        return math.hypot(dx, dy)
    return max(dx, dy)


def _door_zones(doors: list[Door]) -> list[tuple[float, float, float, float]]:
    """Footprints in front of each doorway that furniture must keep clear."""
    zones = []
    for d in doors:
        along, across = d.width / 2 + 0.2, 1.0
        zones.append((*d.center, along, across) if d.axis == "x" else (*d.center, across, along))
    return zones


def _place_object(
    rng: np.random.Generator,
    cls: str,
    room: Room,
    placed: list[tuple[float, float, float, float]],
    zones: list[tuple[float, float, float, float]],
) -> tuple[tuple[float, float], tuple[float, float, float], float] | None:
    """Find a spot for one object in a room, or None after a few tries."""
    (d_lo, d_hi), (w_lo, w_hi), (h_lo, h_hi) = FURNITURE[cls]
    half = _r2((rng.uniform(d_lo, d_hi) / 2, rng.uniform(w_lo, w_hi) / 2, rng.uniform(h_lo, h_hi) / 2))
    t = WALL_HALF_THICKNESS + 0.01
    inner = (room.rect[0] + t, room.rect[1] + t, room.rect[2] - t, room.rect[3] - t)
    for _ in range(40):
        quarter = int(rng.integers(4))
        yaw = quarter * math.pi / 2
        hx, hy = (half[1], half[0]) if quarter % 2 else (half[0], half[1])
        if cls in WALL_BACKED:
            # The back touches the wall opposite the facing direction.
            if quarter == 0:
                cx, cy = inner[0] + hx, rng.uniform(inner[1] + hy, inner[3] - hy)
            elif quarter == 2:
                cx, cy = inner[2] - hx, rng.uniform(inner[1] + hy, inner[3] - hy)
            elif quarter == 1:
                cx, cy = rng.uniform(inner[0] + hx, inner[2] - hx), inner[1] + hy
            else:
                cx, cy = rng.uniform(inner[0] + hx, inner[2] - hx), inner[3] - hy
        else:
            lo_x, hi_x = inner[0] + hx + MIN_PASSAGE, inner[2] - hx - MIN_PASSAGE
            lo_y, hi_y = inner[1] + hy + MIN_PASSAGE, inner[3] - hy - MIN_PASSAGE
            if lo_x > hi_x or lo_y > hi_y:
                return None
            cx, cy = rng.uniform(lo_x, hi_x), rng.uniform(lo_y, hi_y)
        box = (*_r2((cx, cy)), hx, hy)
        gaps = _gaps(box, inner)
        if min(gaps) < -1e-6 or any(FLUSH < g < MIN_PASSAGE for g in gaps):
            continue
        if (gaps[0] <= FLUSH and gaps[2] <= FLUSH) or (gaps[1] <= FLUSH and gaps[3] <= FLUSH):
            continue  # would span the room and cut it in two
        if any(_box_gap(box, z) < 0 for z in zones):
            continue
        if any(_box_gap(box, p) < MIN_PASSAGE for p in placed):
            continue
        return (box[0], box[1]), half, yaw
    return None


def _furnish(rng: np.random.Generator, rooms: list[Room], doors: list[Door]) -> list[SceneObject]:
    """Place furniture until the scene has at least 8 objects of at least 5 classes."""
    zones = _door_zones(doors)
    placed: list[tuple[float, float, float, float]] = []
    objects: list[SceneObject] = []
    used_colours: dict[str, set[str]] = {}

    def add(cls: str, room: Room) -> bool:
        spot = _place_object(rng, cls, room, placed, zones)
        if spot is None:
            return False
        free_colours = [c for c in PALETTE if c not in used_colours.setdefault(cls, set())]
        if not free_colours:
            return False
        colour = free_colours[int(rng.integers(len(free_colours)))]
        used_colours[cls].add(colour)
        center, half, yaw = spot
        obj = SceneObject(f"{colour} {cls}", cls, colour, PALETTE[colour], center, half, yaw, room.name)
        objects.append(obj)
        placed.append((*center, *obj.half_xy))
        return True

    for room in rooms:
        choices = ROOM_FURNITURE[room.name]
        area = (room.rect[2] - room.rect[0]) * (room.rect[3] - room.rect[1])
        wanted = int(np.clip(round(area / 5.0), 2, 5))
        # The room's signature piece first (sofa, fridge, bed...), then random extras.
        order = [choices[0], *[choices[i] for i in rng.permutation(len(choices) - 1) + 1]]
        count = 0
        for cls in order * 2:
            if count >= wanted:
                break
            count += add(cls, room)
    all_classes = sorted(FURNITURE)
    for _ in range(60):
        classes = {o.cls for o in objects}
        if len(objects) >= 8 and len(classes) >= 5:
            break
        missing = [c for c in all_classes if c not in classes] or all_classes
        add(missing[int(rng.integers(len(missing)))], rooms[int(rng.integers(len(rooms)))])
    return objects


def _wall_colour(rng: np.random.Generator) -> tuple[float, float, float]:
    """A pale paint colour."""
    hue = rng.uniform(0, 1, 3)
    return _r2(0.62 + 0.33 * hue)  # pastel: every channel in [0.62, 0.95]


def _floor_colour(rng: np.random.Generator, style: str) -> tuple[float, float, float]:
    """A base colour that suits the floor style."""
    if style == "wood":
        base = np.array([0.55, 0.36, 0.2]) * rng.uniform(0.7, 1.2)
    elif style == "carpet":
        base = rng.uniform(0.25, 0.7, 3)
    elif style == "stone":
        base = np.full(3, rng.uniform(0.45, 0.65)) + rng.uniform(-0.05, 0.05, 3)
    else:  # tiles: light, slightly tinted
        base = np.full(3, rng.uniform(0.75, 0.92)) + rng.uniform(-0.06, 0.06, 3)
    return _r2(np.clip(base, 0.0, 1.0))


def generate_apartment(seed: int) -> ApartmentSpec:
    """The apartment for ``seed``: the same seed always gives the same apartment."""
    if int(seed) < 0:
        raise SimError(f"apartment seed must be >= 0, got {seed}")
    rng = np.random.default_rng([int(seed), 0x4E415657])  # "NAVW": keeps streams apart
    (width, depth), rects = _room_rects(rng)
    # Largest room is the living room, then the others in ROOM_ORDER.
    by_area = sorted(range(len(rects)), key=lambda i: -(rects[i][2] - rects[i][0]) * (rects[i][3] - rects[i][1]))
    kinds = [ROOM_ORDER[0], *[ROOM_ORDER[1 + i] for i in rng.permutation(len(ROOM_ORDER) - 1)]]
    names = [""] * len(rects)
    for rank, i in enumerate(by_area):
        names[i] = kinds[rank]
    rooms = [
        Room(names[i], _r2(rects[i]), FLOOR_STYLE[names[i]],
             _floor_colour(rng, FLOOR_STYLE[names[i]]), _wall_colour(rng))
        for i in range(len(rects))
    ]
    doors = _pick_doors(rng, [r.rect for r in rooms], names)
    walls = [w for room in rooms for w in _room_walls(room, doors)]
    objects = _furnish(rng, rooms, doors)
    return ApartmentSpec(f"apartment-{int(seed)}", int(seed), (0.0, 0.0, width, depth),
                         rooms, walls, doors, objects)


def empty_room(width: float = 4.0, depth: float = 4.0, name: str = "empty-room") -> ApartmentSpec:
    """A single furniture-free room with corner (0, 0): for tests and sensor calibration."""
    if width < 1.0 or depth < 1.0:
        raise SimError(f"an empty room needs at least 1 x 1 m, got {width} x {depth}")
    room = Room("hall", (0.0, 0.0, float(width), float(depth)), "tile", (0.85, 0.85, 0.85),
                (0.8, 0.8, 0.75))
    return ApartmentSpec(name, 0, room.rect, [room], _room_walls(room, []), [], [])
