"""An occupancy map the robot builds from its own depth frames, and the cost-to-go to a goal on it.

The straight-line distance of the ``point`` scorer has a local minimum wherever a wall stands
between the robot and its goal: the robot presses against the wall. With ``memory=true`` the
scorer instead measures each candidate's end by the shortest-path length to the goal on a map of
everything the robot has seen so far (unseen space counts as free, the usual optimistic rule of
map-based point-goal navigation). Once the wall is in view, the way round it is cheaper than the
way through.

``DepthMap`` keeps the map in the odometry frame (the episode's start pose; x forward, y left):

- ``integrate(depth, pose, robot)`` back-projects a metric z-depth frame from a level pinhole
  camera ``robot.camera_height`` m up with ``robot.fov_deg`` horizontal field of view. Points
  between ``min_height`` and ``max_height`` above the floor, nearer than ``max_range``, mark their
  cell occupied; nothing is ever marked free again (the scenes are static).
- ``mark(xy)`` marks cells occupied from odometry points: what the robot felt rather than saw
  (:func:`felt_obstacles`, an obstacle outside the camera's view that stopped it).
- ``cost_to_go(goal)`` is the 16-connected shortest-path length (metres) from every cell to the
  goal's cell on the map inflated by the robot's radius plus ``margin``. Blocked cells are not
  walls to the search but cost ``blocked_cost`` times as much to cross, so the field is finite
  everywhere and still steers round anything seen. It is recomputed only when the map or the
  goal changed.
- ``lookup(field, xy)`` interpolates the field bilinearly at any (N, 2) points; outside the grid
  it adds the straight distance to the grid's edge.

The grid is square, ``half_extent`` (8 m) each way from the start; a goal beyond it is aimed at
through the nearest edge cell, seeded with its straight distance to the goal. Recomputing the
field takes about 70 ms on one CPU core at the default 0.1 m cells.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from navwm_cli.scoring.base import ScorerError
from navwm_cli.sim.occupancy import OccupancyGrid

# 16-connected: the 8 neighbours plus the knight's moves, so path lengths are within 3 % of
# Euclidean in every direction (8-connected alone overestimates by up to 8 %).
_MOVES = [(dr, dc, math.hypot(dr, dc)) for dr in range(-2, 3) for dc in range(-2, 3)
          if max(abs(dr), abs(dc)) == 1 or {abs(dr), abs(dc)} == {1, 2}]


class DepthMap:
    """An occupancy grid in the odometry frame, filled from depth frames (module docstring)."""

    def __init__(self, resolution: float = 0.1, half_extent: float = 8.0, max_range: float = 3.0,
                 min_height: float = 0.05, max_height: float = 2.0, margin: float = 0.05,
                 blocked_cost: float = 25.0) -> None:
        for name, value in [("resolution", resolution), ("half_extent", half_extent), ("max_range", max_range),
                            ("blocked_cost", blocked_cost)]:
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ScorerError(f"depth map: {name} must be a positive number, got {value!r}")
        if not 0 <= min_height < max_height:
            raise ScorerError(f"depth map: need 0 <= min_height < max_height, got {min_height} and {max_height}")
        self.resolution, self.half_extent, self.max_range = float(resolution), float(half_extent), float(max_range)
        self.min_height, self.max_height = float(min_height), float(max_height)
        self.margin, self.blocked_cost = float(margin), float(blocked_cost)
        n = 2 * int(math.ceil(self.half_extent / self.resolution)) + 1
        self.origin = (-(n // 2) * self.resolution, -(n // 2) * self.resolution)  # cell (0, 0) centre; odom (0, 0) is the middle cell
        self.occupied = np.zeros((n, n), dtype=bool)
        self.robot_radius = 0.18
        self._version = 0  # bumps whenever a new cell turns occupied
        self._field_key: tuple[int, float, float] | None = None
        self._field: np.ndarray | None = None
        self._blocked: tuple[int, dict[float, np.ndarray]] | None = None

    def reset(self) -> None:
        """Forget everything seen (a new episode)."""
        self.occupied[:] = False
        self._version += 1

    @property
    def grid(self) -> OccupancyGrid:
        """The raw (uninflated) map as an :class:`OccupancyGrid` in the odometry frame."""
        return OccupancyGrid(self.occupied, self.resolution, self.origin)

    def points(self, depth: np.ndarray, pose: Any, fov_deg: float, camera_height: float) -> np.ndarray:
        """(M, 2) odometry-frame xy of the obstacle points in one z-depth frame (H, W) metres."""
        depth = np.asarray(depth, dtype=np.float64)
        if depth.ndim != 2:
            raise ScorerError(f"depth map: a depth frame must be (H, W) metres, got shape {depth.shape}")
        H, W = depth.shape
        focal_x = (W / 2) / math.tan(math.radians(fov_deg) / 2)
        focal_y = focal_x  # square pixels
        cols = np.arange(W) + 0.5 - W / 2  # + is right
        rows = np.arange(H) + 0.5 - H / 2  # + is down
        z = depth
        left = -cols[None, :] * z / focal_x  # (H, W) metres left of the camera axis
        up = camera_height - rows[:, None] * z / focal_y  # (H, W) height above the floor
        keep = np.isfinite(z) & (z > 0) & (z < self.max_range) & (up > self.min_height) & (up < self.max_height)
        fwd, lat = z[keep], left[keep]
        x, y, yaw = (float(v) for v in np.asarray(pose, dtype=np.float64).reshape(3))
        c, s = math.cos(yaw), math.sin(yaw)
        return np.stack([x + c * fwd - s * lat, y + s * fwd + c * lat], axis=1)

    def integrate(self, depth: np.ndarray, pose: Any, robot: Any) -> int:
        """Mark the obstacles seen in ``depth`` (H, W) from odometry ``pose``; returns how many cells turned occupied.

        ``robot``: anything with ``fov_deg``, ``camera_height`` and ``radius`` (a ``RobotConfig``).
        """
        self.robot_radius = float(robot.radius)
        return self.mark(self.points(depth, pose, float(robot.fov_deg), float(robot.camera_height)))

    def mark(self, xy: Any) -> int:
        """Mark the cells holding odometry points ``xy`` (K, 2) occupied (obstacles the robot felt
        rather than saw); returns how many cells turned occupied."""
        cells = self._index(np.asarray(xy, dtype=np.float64).reshape(-1, 2))
        n = self.occupied.shape[0]
        inside = (cells >= 0).all(axis=1) & (cells < n).all(axis=1)
        rows, cols = cells[inside, 1], cells[inside, 0]
        new = int(np.count_nonzero(~self.occupied[rows, cols]))
        if new:
            self.occupied[rows, cols] = True
            self._version += 1
        return new

    def blocked(self, margin: float | None = None) -> np.ndarray:
        """(n, n) bool: cells the robot's centre cannot occupy (the map inflated by radius + ``margin``,
        default the map's own; ``margin=0``: where the robot touches what was seen)."""
        margin = self.margin if margin is None else float(margin)
        if self._blocked is None or self._blocked[0] != self._version:
            self._blocked = (self._version, {})
        cache = self._blocked[1]
        if margin not in cache:
            cache[margin] = self.grid.inflate(self.robot_radius + margin).occupied
        return cache[margin]

    def entering(self, path: np.ndarray, pushing: bool = False) -> np.ndarray:
        """(N, L) bool for odometry paths (N, L + 1, 2) that start at the robot: True where a waypoint
        drives into something seen (the map inflated by the robot's radius alone) from free space.
        Waypoints that stay in contact from the current position on do not count, unless
        ``pushing``: then a step that starts touching what is mapped and comes nearer to it counts
        too (:meth:`pushing`). The simulator's robot does not slide, it stops: a plan that drives a
        touching robot on into what it touches goes nowhere; one along a wall or away from it goes on."""
        contact = self.blocked(margin=0.0)[self.cells(path)]  # (N, L + 1)
        entering = contact[:, 1:] & ~contact[:, :-1]
        if pushing and self.occupied.any():
            entering |= self.pushing(path)
        return entering

    def pushing(self, path: np.ndarray, tolerance: float = 0.03) -> np.ndarray:
        """(N, L) bool: step k of each odometry path (N, L + 1, 2) starts touching what is mapped (the
        nearest occupied cell's centre within the robot's radius plus half a cell's diagonal) and ends
        more than ``tolerance`` metres nearer to it: the robot would drive on into it. A step along a
        wall keeps its distance (to within the cells' staircase, under ``tolerance``) and is free."""
        near = self.nearest(path, reach=self.robot_radius + self.resolution)  # (N, L + 1) metres
        touching = near[:, :-1] <= self.robot_radius + self.resolution * 0.71
        return touching & (near[:, 1:] < near[:, :-1] - tolerance)

    def nearest(self, xy: np.ndarray, reach: float = 0.6) -> np.ndarray:
        """(...,) metres from each odometry point ``xy`` (..., 2) to the nearest occupied cell's centre
        (``reach`` where none is nearer than that)."""
        xy = np.asarray(xy, dtype=np.float64)
        flat = xy.reshape(-1, 2)
        cells = np.argwhere(self.occupied)[:, ::-1] * self.resolution + np.asarray(self.origin)  # (P, 2) x, y
        lo, hi = flat.min(axis=0) - reach, flat.max(axis=0) + reach
        cells = cells[((cells >= lo) & (cells <= hi)).all(axis=1)]
        if len(cells) == 0:
            return np.full(xy.shape[:-1], float(reach))
        d = np.sqrt(((flat[:, None, :] - cells[None]) ** 2).sum(-1)).min(axis=1)
        return np.minimum(d, reach).reshape(xy.shape[:-1])

    def _index(self, xy: Any) -> np.ndarray:
        """(..., 2) integer (col, row) of the cells containing odometry points ``xy`` (..., 2), unclipped."""
        return np.floor((np.asarray(xy, dtype=np.float64) - np.asarray(self.origin)) / self.resolution + 0.5).astype(np.int64)

    def cells(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(rows, cols) of odometry points ``xy`` (..., 2), clipped to the grid."""
        c = np.clip(self._index(xy), 0, self.occupied.shape[0] - 1)
        return c[..., 1], c[..., 0]

    def cost_to_go(self, goal: Any) -> np.ndarray:
        """(n, n) metres of the cheapest 16-connected path from each cell to ``goal`` (odometry xy)."""
        gx, gy = (float(v) for v in np.asarray(goal, dtype=np.float64).reshape(2))
        key = (self._version, gx, gy)
        if self._field_key == key and self._field is not None:
            return self._field
        n = self.occupied.shape[0]
        step = np.where(self.blocked(), self.blocked_cost, 1.0) * self.resolution  # (n, n) metres per cell crossed
        rows, cols = self.cells(np.array([gx, gy]))
        row, col = int(rows), int(cols)
        p = 2  # padding, so that shifted views need no bounds checks
        field = np.full((n + 2 * p, n + 2 * p), np.inf)
        edge = np.pad(step, p, constant_values=np.inf)
        # Seed the cells round the goal with their exact distance to it, so the field is exact
        # near the goal rather than measured from the goal cell's centre.
        for dr in range(-p, p + 1):
            for dc in range(-p, p + 1):
                r, c = row + dr, col + dc
                if 0 <= r < n and 0 <= c < n:
                    centre = np.asarray(self.origin) + self.resolution * np.array([c, r])
                    field[r + p, c + p] = float(np.hypot(centre[0] - gx, centre[1] - gy)) * step[r, c] / self.resolution
        inner = (slice(p, n + p), slice(p, n + p))
        costs = [(dr, dc, 0.5 * length * (step + edge[p + dr:n + p + dr, p + dc:n + p + dc])) for dr, dc, length in _MOVES]
        for _ in range(8 * n):  # Bellman-Ford sweeps; converges in (moves on the longest shortest path) sweeps
            best = field[inner].copy()
            for dr, dc, cost in costs:
                np.minimum(best, field[p + dr:n + p + dr, p + dc:n + p + dc] + cost, out=best)
            if np.array_equal(best, field[inner]):
                break
            field[inner] = best
        self._field_key, self._field = key, field[inner].copy()
        return self._field

    def lookup(self, field: np.ndarray, xy: Any) -> np.ndarray:
        """(N,) ``field`` interpolated bilinearly at odometry points ``xy`` (N, 2)."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        n = field.shape[0]
        u = (xy - np.asarray(self.origin)) / self.resolution  # (N, 2) fractional col, row
        clamped = np.clip(u, 0.0, n - 1.0)
        outside = np.linalg.norm(u - clamped, axis=1) * self.resolution  # metres beyond the grid's edge
        c0 = np.minimum(np.floor(clamped).astype(np.int64), n - 2)
        fc, fr = (clamped - c0).T
        col, row = c0.T
        value = ((1 - fr) * ((1 - fc) * field[row, col] + fc * field[row, col + 1])
                 + fr * ((1 - fc) * field[row + 1, col] + fc * field[row + 1, col + 1]))
        return value + outside


class VisitMemory:
    """Where the robot has been this episode, for a penalty on going back (odometry frame).

    An image cost has local minima wherever a view resembles the goal (a blank wall looks like
    every other blank wall). A robot that settles in one keeps re-planning from the same spot;
    ``density(xy)`` grows by one Gaussian bump of ``radius`` m for every plan made at a place,
    so a scorer that adds ``weight * density`` to its cost pushes the robot on to the next
    candidate view after a few plans instead of waiting there for the rest of its budget.
    """

    #: Plans remembered: the most recent ones (at one plan a second, the last 17 minutes), so a
    #: robot that plans all day holds a fixed-size memory and scores in fixed time.
    capacity = 1024

    def __init__(self, radius: float = 0.3) -> None:
        if not (isinstance(radius, int | float) and math.isfinite(radius) and radius > 0):
            raise ScorerError(f"visit memory: radius must be a positive number of metres, got {radius!r}")
        self.radius = float(radius)
        self._xy = np.zeros((self.capacity, 2))  # a ring of the last `capacity` plan positions
        self._added = 0

    def reset(self) -> None:
        self._added = 0

    @property
    def visits(self) -> np.ndarray:
        """(V, 2) the remembered plan positions, oldest first."""
        if self._added <= self.capacity:
            return self._xy[: self._added]
        start = self._added % self.capacity
        return np.concatenate([self._xy[start:], self._xy[:start]])

    def add(self, pose: Any) -> None:
        """Record a plan made at odometry ``pose`` (x, y[, yaw])."""
        self._xy[self._added % self.capacity] = np.asarray(pose, dtype=np.float64).reshape(-1)[:2]
        self._added += 1

    def density(self, xy: Any) -> np.ndarray:
        """(N,) sum over remembered visits of exp(-d^2 / (2 radius^2)) at points ``xy`` (N, 2)."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        visits = self._xy[: min(self._added, self.capacity)]  # the sum does not need them in order
        if not len(visits):
            return np.zeros(len(xy))
        d2 = ((xy[:, None, :] - visits[None]) ** 2).sum(axis=-1)  # (N, V)
        return np.exp(-d2 / (2 * self.radius**2)).sum(axis=1)


def felt_obstacles(pose: Any, waypoints: Any, executed: int, reached: Any, radius: float,
                   tolerance: float = 0.03, spread_deg: float = 30.0, gap: float = 0.1) -> np.ndarray:
    """(5, 2) odometry points of an obstacle that stopped the robot, or (0, 2) if nothing did.

    ``pose`` is the odometry pose (x, y, yaw) a plan was made at, ``waypoints`` (L, 3) that plan's
    waypoints relative to it, ``executed`` how many of its commands the robot drove, and ``reached``
    the odometry pose it is at now. Where the robot ends more than ``tolerance`` metres short of the
    plan's ``executed``-th waypoint, something stopped it (the simulator, like a bumper, halts the
    robot at the first contact). That something lies the way the robot was still to go: five points
    ``gap`` beyond the disk's edge, in the direction from where it is to where the plan would have
    taken it and up to ``spread_deg`` either side. Odometry does not say where on the disk it
    touched (the pinned robots of apartments-v1's point goals touched at 12-80 degrees off their
    heading), so a robot that tries another way and is stopped again adds that way too, until the
    map closes the directions that are blocked and leaves the free one. ``gap`` puts the points just
    inside the obstacle and a cell clear of the robot's own, which would otherwise count as already
    touching them (:meth:`DepthMap.entering`). An obstacle in the camera's view is on the depth map
    already; these put on it the ones outside that view.
    """
    waypoints = np.asarray(waypoints, dtype=np.float64)
    if executed < 1 or len(waypoints) == 0:
        return np.zeros((0, 2))
    x, y, yaw = (float(v) for v in np.asarray(pose, dtype=np.float64).reshape(3))
    c, s = math.cos(yaw), math.sin(yaw)
    local = waypoints[min(executed, len(waypoints)) - 1, :2]
    short = np.array([x + c * local[0] - s * local[1], y + s * local[0] + c * local[1]])
    reached_xy = np.asarray(reached, dtype=np.float64).reshape(3)[:2]
    short -= reached_xy  # how far it still had to go, and which way
    if float(np.hypot(*short)) <= tolerance:
        return np.zeros((0, 2))
    angles = math.atan2(short[1], short[0]) + np.radians(np.linspace(-spread_deg, spread_deg, 5))
    distance = float(radius) + float(gap)
    return reached_xy + distance * np.stack([np.cos(angles), np.sin(angles)], axis=1)
