"""The expert: shortest paths (A* + smoothing) and a path-following driver.

Paths are planned on the occupancy grid inflated by the robot radius plus a margin, so a
path's centre line keeps the whole disk clear of walls and furniture. The same planner
gives the shortest-path length that SPL needs (``geodesic_distance``).
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from navwm_cli.errors import SimError
from navwm_cli.sim.env import NavEnv, RobotConfig, wrap_angle
from navwm_cli.sim.occupancy import OccupancyGrid
from navwm_cli.sim.scene import ApartmentSpec

PLAN_MARGIN = 0.1  # metres of clearance the planner keeps beyond the robot radius

_SQRT2 = math.sqrt(2.0)
# 8-connected moves: (d_row, d_col, cost in cells)
_MOVES = [(-1, 0, 1.0), (1, 0, 1.0), (0, -1, 1.0), (0, 1, 1.0),
          (-1, -1, _SQRT2), (-1, 1, _SQRT2), (1, -1, _SQRT2), (1, 1, _SQRT2)]


def _nearest_free_cell(free: np.ndarray, cell: tuple[int, int], max_cells: int = 12) -> tuple[int, int] | None:
    """The free cell closest to ``cell`` within a small window, or None."""
    rows, cols = free.shape
    r0, c0 = cell
    best, best_d = None, math.inf
    for dr in range(-max_cells, max_cells + 1):
        for dc in range(-max_cells, max_cells + 1):
            r, c = r0 + dr, c0 + dc
            if 0 <= r < rows and 0 <= c < cols and free[r, c] and dr * dr + dc * dc < best_d:
                best, best_d = (r, c), dr * dr + dc * dc
    return best


def astar(grid: OccupancyGrid, start_xy: Any, goal_xy: Any) -> np.ndarray:
    """Shortest 8-connected path on ``grid`` (already inflated) as (K, 2) world points.

    The first and last points are ``start_xy`` and ``goal_xy`` themselves. If either lies in
    an occupied cell it is joined to the nearest free cell. ``SimError`` if unreachable.
    """
    free = ~grid.occupied
    rows, cols = free.shape
    ends = []
    for label, xy in (("start", start_xy), ("goal", goal_xy)):
        cell = grid.world_to_cell(xy)
        if not (grid.in_bounds(cell) and free[cell]):
            cell = _nearest_free_cell(free, cell) if grid.in_bounds(cell) else None
        if cell is None:
            raise SimError(f"{label} ({xy[0]:.2f}, {xy[1]:.2f}) is not in free space")
        ends.append(cell)
    start, goal = ends
    flat_free = free.ravel()
    goal_idx = goal[0] * cols + goal[1]
    start_idx = start[0] * cols + start[1]

    def heuristic(r: int, c: int) -> float:  # octile distance in cells
        dr, dc = abs(r - goal[0]), abs(c - goal[1])
        return (dr + dc) + (_SQRT2 - 2.0) * min(dr, dc)

    g_cost = np.full(rows * cols, np.inf)
    parent = np.full(rows * cols, -1, dtype=np.int64)
    g_cost[start_idx] = 0.0
    heap: list[tuple[float, float, int]] = [(heuristic(*start), 0.0, start_idx)]
    closed = np.zeros(rows * cols, dtype=bool)
    while heap:
        _, g, idx = heapq.heappop(heap)
        if closed[idx]:
            continue
        if idx == goal_idx:
            break
        closed[idx] = True
        r, c = divmod(idx, cols)
        for dr, dc, cost in _MOVES:
            nr, nc = r + dr, c + dc
            if not (0 <= nr < rows and 0 <= nc < cols):
                continue
            n_idx = nr * cols + nc
            if not flat_free[n_idx] or closed[n_idx]:
                continue
            if dr and dc and not (flat_free[r * cols + nc] and flat_free[nr * cols + c]):
                continue  # no cutting corners
            new_g = g + cost
            if new_g < g_cost[n_idx]:
                g_cost[n_idx] = new_g
                parent[n_idx] = idx
                heapq.heappush(heap, (new_g + heuristic(nr, nc), new_g, n_idx))
    else:
        raise SimError(
            f"no path from ({start_xy[0]:.2f}, {start_xy[1]:.2f}) to "
            f"({goal_xy[0]:.2f}, {goal_xy[1]:.2f}): the goal is unreachable"
        )
    cells = [goal_idx]
    while cells[-1] != start_idx:
        cells.append(int(parent[cells[-1]]))
    cells.reverse()
    points = [grid.cell_to_world(divmod(i, cols)) for i in cells]
    path = np.array([np.asarray(start_xy[:2], float), *points, np.asarray(goal_xy[:2], float)])
    return _drop_duplicates(path)


def _drop_duplicates(path: np.ndarray) -> np.ndarray:
    """Remove consecutive points closer than a millimetre."""
    keep = [0] + [i for i in range(1, len(path)) if np.linalg.norm(path[i] - path[i - 1]) > 1e-3]
    return path[keep]


def line_of_sight(grid: OccupancyGrid, a: Any, b: Any) -> bool:
    """True if the straight segment a-b only crosses free cells of ``grid``."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    n = max(2, int(math.ceil(np.linalg.norm(b - a) / (grid.resolution * 0.25))) + 1)
    points = a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)
    cols = np.floor((points[:, 0] - grid.origin[0]) / grid.resolution + 0.5).astype(int)
    rows = np.floor((points[:, 1] - grid.origin[1]) / grid.resolution + 0.5).astype(int)
    height, width = grid.occupied.shape
    if np.any((rows < 0) | (rows >= height) | (cols < 0) | (cols >= width)):
        return False
    return not bool(np.any(grid.occupied[rows, cols]))


def smooth_path(path: np.ndarray, grid: OccupancyGrid) -> np.ndarray:
    """Shortcut a path: from each kept point jump to the farthest point still in sight.

    Shortcuts never cross an occupied cell of ``grid``; the end points are always kept, and
    the first and last legs (which may start or end just inside the inflation) are kept
    as planned.
    """
    path = np.asarray(path, dtype=float)
    if len(path) <= 2:
        return path.copy()
    kept = [0]
    i = 0
    last = len(path) - 1
    while i < last:
        j = last
        while j > i + 1 and not line_of_sight(grid, path[i], path[j]):
            j -= 1
        kept.append(j)
        i = j
    return path[kept]


def path_length(path: np.ndarray) -> float:
    """Total length of a polyline in metres."""
    path = np.asarray(path, dtype=float)
    return float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1))) if len(path) > 1 else 0.0


_PLANNING_GRIDS: dict[tuple[str, float], OccupancyGrid] = {}


def planning_grid(env_or_spec: NavEnv | ApartmentSpec, radius: float | None = None) -> OccupancyGrid:
    """The scene's grid inflated by robot radius + ``PLAN_MARGIN``, cached per scene."""
    if isinstance(env_or_spec, NavEnv):
        spec, raw = env_or_spec.spec, env_or_spec.occupancy
        radius = env_or_spec.robot.radius if radius is None else radius
    else:
        spec, raw = env_or_spec, None
        radius = RobotConfig().radius if radius is None else radius
    key = (spec.name, float(radius))
    if key not in _PLANNING_GRIDS:
        raw = raw if raw is not None else OccupancyGrid.from_spec(spec)
        _PLANNING_GRIDS[key] = raw.inflate(radius + PLAN_MARGIN)
    return _PLANNING_GRIDS[key]


def plan_path(env_or_spec: NavEnv | ApartmentSpec, a_xy: Any, b_xy: Any) -> np.ndarray:
    """A smoothed shortest path (K, 2) between two points of a scene."""
    grid = planning_grid(env_or_spec)
    return smooth_path(astar(grid, a_xy, b_xy), grid)


def geodesic_distance(env_or_spec: NavEnv | ApartmentSpec, a_xy: Any, b_xy: Any) -> float:
    """Length in metres of the smoothed shortest path between two points."""
    return path_length(plan_path(env_or_spec, a_xy, b_xy))


class ExpertDriver:
    """Follows a path segment by segment, turning in place when the heading error is large.

    The carrot is a point ``lookahead`` metres ahead on the current segment, never beyond
    its end, so the robot keeps to the planned polyline and does not cut corners.
    Gaussian noise (standard deviations ``noise_v`` m/s, ``noise_w`` rad/s) is added to the
    commands, which are then clipped to the robot's limits.
    """

    def __init__(self, path: np.ndarray, robot: RobotConfig, noise_v: float = 0.0,
                 noise_w: float = 0.0, rng: np.random.Generator | None = None,
                 lookahead: float = 0.35, turn_in_place: float = 0.5) -> None:
        path = np.asarray(path, dtype=float)[:, :2]
        if len(path) < 1:
            raise SimError("the expert needs a path with at least one point, got none")
        self.path = path if len(path) > 1 else np.vstack([path, path])
        self.robot = robot
        self.noise_v, self.noise_w = float(noise_v), float(noise_w)
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.lookahead = lookahead
        self.turn_in_place = turn_in_place  # radians of heading error above which v = 0
        self.segment = 0

    @property
    def goal(self) -> np.ndarray:
        """The path's final point."""
        return self.path[-1]

    def done(self, pose: Any, tol: float = 0.25) -> bool:
        """True once the robot is within ``tol`` metres of the path's end."""
        return bool(np.linalg.norm(np.asarray(pose[:2], float) - self.goal) <= tol)

    def clean_action(self, pose: Any) -> tuple[float, float]:
        """The noise-free (v, w) for this pose."""
        xy, yaw = np.asarray(pose[:2], float), float(pose[2])
        # Advance past segments whose end we have (nearly) reached.
        while self.segment < len(self.path) - 2:
            a, b = self.path[self.segment], self.path[self.segment + 1]
            seg = b - a
            t = float(np.dot(xy - a, seg) / max(np.dot(seg, seg), 1e-12))
            if t < 1.0 and np.linalg.norm(b - xy) > 0.1:
                break
            self.segment += 1
        a, b = self.path[self.segment], self.path[self.segment + 1]
        seg = b - a
        seg_len = float(np.linalg.norm(seg))
        if seg_len < 1e-9:
            carrot = b
        else:
            t = float(np.clip(np.dot(xy - a, seg) / seg_len, 0.0, seg_len))
            carrot = a + seg / seg_len * min(t + self.lookahead, seg_len)
        to_carrot = carrot - xy
        distance_to_goal = float(np.linalg.norm(self.goal - xy))
        if np.linalg.norm(to_carrot) < 1e-6:
            return 0.0, 0.0
        error = wrap_angle(math.atan2(to_carrot[1], to_carrot[0]) - yaw)
        w = float(np.clip(2.0 * error, -self.robot.max_w, self.robot.max_w))
        if abs(error) > self.turn_in_place:
            return 0.0, w
        v = self.robot.max_v * math.cos(error)
        v = min(v, distance_to_goal / self.robot.dt)  # do not overshoot the goal
        return float(v), w

    def act(self, pose: Any) -> tuple[float, float]:
        """(v, w) for this pose: the clean command plus noise, clipped to the limits."""
        v, w = self.clean_action(pose)
        if self.noise_v > 0:
            v += float(self.rng.normal(0.0, self.noise_v))
        if self.noise_w > 0:
            w += float(self.rng.normal(0.0, self.noise_w))
        v = float(np.clip(v, -self.robot.max_v, self.robot.max_v))
        w = float(np.clip(w, -self.robot.max_w, self.robot.max_w))
        return v, w


@dataclass
class Rollout:
    """An expert trajectory; frame t is the observation at ``poses[t]`` (t = 0 is the start)."""

    rgb: np.ndarray  # (T, H, W, 3) uint8
    depth: np.ndarray  # (T, H, W) float32 metres
    poses: np.ndarray  # (T, 3) x, y, yaw
    collisions: int
    reached: bool


class Excursions:
    """Random detours from the expert, so that training windows show every kind of command.

    The expert alone drives at nearly constant speed (the final waypoint of an 11-frame window is
    1.1 +- 0.26 m away in 90% of windows and it almost never stops), so a world model cannot learn
    what slow driving, stopping or turning on the spot look like: the CEM planner's candidates
    ask for all three. At every step an excursion starts with probability ``rate``: for 2-8 steps
    the robot holds one command drawn as stop (v = w = 0), turn in place, or a random arc; then the
    expert takes over again from wherever the robot is.
    """

    def __init__(self, rate: float, robot: RobotConfig, rng: np.random.Generator) -> None:
        if not 0.0 <= rate <= 1.0:
            raise SimError(f"collect.explore must be a probability in [0, 1], got {rate}")
        self.rate, self.robot, self.rng = float(rate), robot, rng
        self.left = 0
        self.command = (0.0, 0.0)

    def act(self) -> tuple[float, float] | None:
        """This step's excursion command, or None when the expert drives."""
        if self.left == 0:
            if self.rate == 0.0 or self.rng.random() >= self.rate:
                return None
            self.left = int(self.rng.integers(2, 9))
            kind = self.rng.random()
            v_max, w_max = self.robot.max_v, self.robot.max_w
            if kind < 0.3:
                self.command = (0.0, 0.0)
            elif kind < 0.6:
                self.command = (0.0, float(self.rng.choice([-1, 1]) * self.rng.uniform(0.3, 1.0) * w_max))
            else:
                self.command = (float(self.rng.uniform(0.1, 1.0) * v_max), float(self.rng.uniform(-1.0, 1.0) * w_max))
        self.left -= 1
        return self.command


def rollout_expert(env: NavEnv, start_pose: Any, goal_xy: Any, rng: np.random.Generator,
                   noise_v: float = 0.0, noise_w: float = 0.0, max_steps: int = 200,
                   tol: float = 0.25, explore: float = 0.0) -> Rollout:
    """Drive the expert from ``start_pose`` towards ``goal_xy`` and record every frame.

    A noisy command that would bring the robot within 2 cm of an obstacle is replaced by
    the clean one (and, failing that, by a turn in place), so expert data never collides.
    ``explore`` is the per-step probability of an :class:`Excursions` detour (unsafe detour
    commands are replaced the same way).
    """
    env.set_pose(start_pose)
    env.reset_collisions()
    driver = ExpertDriver(plan_path(env, env.pose[:2], goal_xy), env.robot, noise_v, noise_w, rng)
    excursions = Excursions(explore, env.robot, rng)
    observations, poses = [env.render()], [env.pose]
    for _ in range(max_steps):
        if driver.done(env.pose, tol):
            break
        detour = excursions.act()
        v, w = detour if detour is not None else driver.act(env.pose)
        if not _safe(env, v, w):
            v, w = driver.clean_action(env.pose)
            if not _safe(env, v, w):
                v = 0.0
        env.step(v, w)
        observations.append(env.render())
        poses.append(env.pose)
    return Rollout(
        rgb=np.stack([o.rgb for o in observations]),
        depth=np.stack([o.depth for o in observations]),
        poses=np.stack(poses),
        collisions=env.collisions,
        reached=driver.done(env.pose, tol),
    )


def _safe(env: NavEnv, v: float, w: float, margin: float = 0.02) -> bool:
    """True if (v, w) moves without contact and ends ``margin`` m clear of every obstacle."""
    pose, collided = env.predict(v, w)
    return not collided and env.is_pose_free(pose[:2], margin=margin)
