"""Episode tiers: what makes a start-goal pair easy or hard, measured on the floor plan.

``easy`` is any pair 1-4 m apart along the shortest path (the tier every table before the
benchmark protocol used; most have a straight free line to the goal). ``hard`` asks for a route
where what the robot sees at the start is not enough to plan it:

- the geodesic (shortest-path) distance is 4-8 m;
- the goal is in another room than the start, and the shortest path goes through at least one
  doorway;
- the straight line from start to goal crosses a wall or a piece of furniture, so driving at the
  goal does not get there;
- at least one piece of furniture that the shortest path passes (within :data:`NEAR_ROUTE` of it) is
  hidden from the start: no straight line from the start position reaches any point of its
  footprint without crossing a wall, whichever way the robot faces. Only walls (2.5 m high) count
  as occluding, so "hidden" holds for the real camera too (furniture can be seen over or under),
  and a line counts as crossing a wall only if it crosses the wall shortened by :data:`WALL_MARGIN`
  at both ends: a line that grazes a door jamb counts as a view.

:func:`route_facts` measures these; :func:`is_hard` decides. The episode generator
(:func:`navwm_cli.sim.tasks.make_episodes` with ``tier="hard"``) keeps only pairs that pass.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from navwm_cli.sim.expert import line_of_sight, plan_path
from navwm_cli.sim.occupancy import OccupancyGrid
from navwm_cli.sim.scene import WALL_HALF_THICKNESS, ApartmentSpec, Door, SceneObject
from navwm_cli.sim.tasks import distance_to_object

TIERS = ("easy", "hard")
#: Geodesic start-goal distance range of each tier, metres.
TIER_DISTANCE = {"easy": (1.0, 4.0), "hard": (4.0, 8.0)}
NEAR_ROUTE = 0.45  # metres from the shortest path to a footprint: the robot must pass that object
WALL_MARGIN = 0.05  # metres a line must pass inside a wall's end to count as blocked by it
_STEP = 0.02  # metres between the samples of a path or a footprint edge

_GRIDS: dict[str, OccupancyGrid] = {}


def _grid(spec: ApartmentSpec) -> OccupancyGrid:
    """The raw (not inflated) grid of walls and furniture, cached per scene."""
    if spec.name not in _GRIDS:
        _GRIDS[spec.name] = OccupancyGrid.from_spec(spec)
    return _GRIDS[spec.name]


@dataclass(frozen=True)
class RouteFacts:
    """What the floor plan says about one start-goal pair."""

    geodesic: float  # metres along the smoothed shortest path
    start_room: str | None
    goal_room: str | None
    doorways: int  # doorways the shortest path goes through
    straight_blocked: bool  # the straight start-goal line crosses a wall or furniture
    on_route: tuple[str, ...]  # furniture within NEAR_ROUTE of the shortest path
    hidden_on_route: tuple[str, ...]  # of those, the ones no line from the start reaches past the walls


def _densify(path: np.ndarray) -> np.ndarray:
    """Points every ``_STEP`` metres along a polyline (K, 2) -> (M, 2)."""
    points = [path[:1]]
    for a, b in zip(path[:-1], path[1:], strict=True):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / _STEP)))
        points.append(a + np.linspace(0, 1, n + 1)[1:, None] * (b - a))
    return np.concatenate(points)


def _through(door: Door, points: np.ndarray) -> bool:
    """Whether any of ``points`` (M, 2) lies in the doorway's gap (its width, the wall's thickness)."""
    along, across = (0, 1) if door.axis == "x" else (1, 0)
    inside = ((np.abs(points[:, along] - door.center[along]) <= door.width / 2)
              & (np.abs(points[:, across] - door.center[across]) <= 2 * WALL_HALF_THICKNESS))
    return bool(inside.any())


def footprint_outline(obj: SceneObject, margin: float = 0.08) -> np.ndarray:
    """Points (M, 2) every few centimetres around the footprint, ``margin`` metres outside it."""
    hx, hy = obj.half_xy[0] + margin, obj.half_xy[1] + margin
    cx, cy = obj.center
    corners = np.array([[cx - hx, cy - hy], [cx + hx, cy - hy], [cx + hx, cy + hy], [cx - hx, cy + hy], [cx - hx, cy - hy]])
    return _densify(corners)


def _wall_boxes(spec: ApartmentSpec, shorten: float = 0.0) -> np.ndarray:
    """The walls as (N, 4) boxes (cx, cy, hx, hy), each ``shorten`` metres shorter at both ends."""
    boxes = np.array([(*w.center, *w.half_size) for w in spec.walls], dtype=np.float64).reshape(-1, 4)  # (N, 4)
    long = np.argmax(boxes[:, 2:], axis=1) + 2  # (N,) the column of each wall's half length
    boxes[np.arange(len(boxes)), long] = np.maximum(boxes[np.arange(len(boxes)), long] - shorten, 0.0)
    return boxes


def _segment_hits(boxes: np.ndarray, a: np.ndarray, b: np.ndarray) -> bool:
    """Whether the segment a-b meets any box (N, 4) of positive size (the slab method)."""
    boxes = boxes[(boxes[:, 2] > 0) & (boxes[:, 3] > 0)]
    d = b - a
    t0, t1 = np.zeros(len(boxes)), np.ones(len(boxes))  # (N,)
    for k in range(2):
        lo, hi = boxes[:, k] - boxes[:, 2 + k], boxes[:, k] + boxes[:, 2 + k]  # (N,)
        if abs(d[k]) < 1e-12:
            outside = (a[k] < lo) | (a[k] > hi)
            t0, t1 = np.where(outside, 1.0, t0), np.where(outside, 0.0, t1)
            continue
        ta, tb = (lo - a[k]) / d[k], (hi - a[k]) / d[k]
        t0, t1 = np.maximum(t0, np.minimum(ta, tb)), np.minimum(t1, np.maximum(ta, tb))
    return bool(np.any(t0 <= t1))


def visible_from(spec: ApartmentSpec, xy: Any, obj: SceneObject) -> bool:
    """Whether a straight line from ``xy`` reaches some point just outside ``obj``'s footprint (not
    inside a wall) without crossing a wall shortened by :data:`WALL_MARGIN`, in any direction."""
    a = np.asarray(xy[:2], float)
    walls, blocking = _wall_boxes(spec), _wall_boxes(spec, -WALL_MARGIN)
    return any(not _segment_hits(blocking, a, p) for p in footprint_outline(obj)[::2]
               if not _segment_hits(walls, p, p))


def route_facts(spec: ApartmentSpec, start_xy: Any, goal_xy: Any) -> RouteFacts:
    """Measure a start-goal pair (see the module doc). Raises SimError if no path connects them."""
    start, goal = np.asarray(start_xy[:2], float), np.asarray(goal_xy[:2], float)
    path = plan_path(spec, start, goal)  # (K, 2)
    points = _densify(path)  # (M, 2)
    geodesic = float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1)))
    rooms = [spec.room_at(p) for p in (start, goal)]
    on_route = tuple(o.name for o in spec.objects if distance_to_object(o, points).min() <= NEAR_ROUTE)
    hidden = tuple(n for n in on_route if not visible_from(spec, start, spec.object_named(n)))
    return RouteFacts(geodesic=geodesic, start_room=rooms[0].name if rooms[0] else None,
                      goal_room=rooms[1].name if rooms[1] else None,
                      doorways=sum(_through(d, points) for d in spec.doors),
                      straight_blocked=not line_of_sight(_grid(spec), start, goal),
                      on_route=on_route, hidden_on_route=hidden)


def is_hard(facts: RouteFacts, min_geodesic: float = 4.0, max_geodesic: float = 8.0) -> bool:
    """The hard tier's definition (module doc) for measured ``facts``."""
    return (min_geodesic <= facts.geodesic <= max_geodesic
            and facts.start_room is not None and facts.goal_room is not None and facts.start_room != facts.goal_room
            and facts.doorways >= 1 and facts.straight_blocked and len(facts.hidden_on_route) >= 1)


__all__ = ["NEAR_ROUTE", "TIERS", "TIER_DISTANCE", "RouteFacts", "is_hard", "route_facts", "visible_from"]
