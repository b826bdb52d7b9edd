"""The ``point`` scorer: distance from the trajectory's end to a goal point, plus an obstacle term.

Cost per candidate::

    distance_weight * || end_xy - goal_xy ||                    (odometry frame, metres)
  + obstacle_weight * mean_t relu(min_clearance - centre_depth_t)

With ``memory=true`` (the default; ``memory=false`` is the paper's straight-line cost) the first
term is instead the shortest-path length to the goal on the occupancy map the robot builds from
its own depth frames as it drives (:class:`navwm_cli.scoring.memory.DepthMap`, filled through
``observe``): the straight line has a local minimum against any wall between the robot and the
goal, the map's path goes round what has been seen. A candidate whose imagined waypoints drive
into a mapped obstacle is measured from where it would stop, its last waypoint before it (a
world model may imagine driving through a wall to the goal's side of it; the real robot stops
there), and pays ``map_collision_weight`` times the fraction of its waypoints inside obstacles
inflated by the robot's radius + 5 cm. With ``felt=true`` (the default of ``planning.point_scorer``)
the map also holds where an obstacle stopped the robot (``feel``: one beside it, outside the
camera's view), a robot touching what is mapped stops where a candidate drives on into it
(``DepthMap.pushing``), and the collision share is counted as the robot would really drive, standing
at its stopping point, plus every push from there (``felt_collisions``). Until a frame with an
obstacle in it is observed (and in a one-off ``navwm plan``) the cost equals the straight-line one.

``end_xy`` is ``Imagination.endpoints_odom()`` (the last waypoint moved into the odometry frame);
``centre_depth_t`` is the mean metric depth of the central ``center`` fraction (height and width)
of imagined frame t: a frame that looks straight into something close is penalised in
proportion to how far inside ``min_clearance`` it is (NaN depth counts as 0 m: unknown is treated as
blocked; +inf as far away). Depth comes from (``depth_source``):

- ``"auto"`` (default): ``Imagination.depth`` (the world model's own predicted depth channel)
  when present, else the ``depth_provider``, else none: the obstacle term is 0 (an RGB-only world
  model with no provider; a warning says so once), as the map is empty when no frame has depth;
- ``"imagination"`` / ``"provider"``: only that one.

A depth provider is any object with ``predict(rgb (B, H, W, 3) uint8) -> depth (B, H, W) metres``
(the ``navwm-depth`` plugin's Depth-Anything, or a plain callable with that signature). With
``obstacle_weight=0`` no depth is needed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from navwm_cli.scoring.base import GoalScorer, Imagination, ScorerError, warn_once
from navwm_cli.scoring.memory import DepthMap
from navwm_cli.scoring.options import ScorerOptions, option

DEPTH_SOURCES = ("auto", "imagination", "provider")


def clearance_penalty(depth: np.ndarray, min_clearance: float = 0.5, center: float = 0.5) -> np.ndarray:
    """(N, L, H, W) metres -> (N,): mean over frames of relu(min_clearance - mean central depth).

    The central ``center`` fraction (height and width) of each frame is averaged; NaN counts as
    0 m (unknown is blocked), +inf as far away.
    """
    h, w = depth.shape[-2:]
    dh, dw = max(1, round(h * center)), max(1, round(w * center))
    top, left = (h - dh) // 2, (w - dw) // 2
    central = np.nan_to_num(np.asarray(depth, dtype=np.float64)[:, :, top:top + dh, left:left + dw],
                            nan=0.0, posinf=1e6)
    return np.maximum(min_clearance - central.mean(axis=(2, 3)), 0.0).mean(axis=1)


class PointScorer(GoalScorer):
    """Point goal: end-point distance plus ``obstacle_weight`` times the central-depth clearance term."""

    scorer_id: ClassVar[str] = "point"
    goal_kind: ClassVar[str] = "point"

    @dataclass(frozen=True)
    class Options(ScorerOptions):
        distance_weight: float = option(1.0, "weight of the distance to the goal (metres)", min=0)
        obstacle_weight: float = option(1.0, "weight of the central-depth obstacle term", min=0)
        min_clearance: float = option(0.5, "metres: central depth nearer than this costs", min=0)
        center: float = option(0.5, "the central fraction (height and width) of a frame the obstacle term averages",
                               above=0, max=1)
        depth_source: str = option("auto", "where the obstacle term's depth comes from", choices=DEPTH_SOURCES)
        memory: bool = option(True, "measure the distance on the map of what the robot's depth frames have shown "
                                    "(false: the paper's straight line)")
        map_resolution: float = option(0.1, "metres per map cell", above=0)
        map_collision_weight: float = option(1.0, "weight of the share of waypoints inside mapped obstacles", min=0)
        felt: bool = option(False, "also map where an obstacle stopped the robot (one beside it, outside the "
                                   "camera's view), and judge a touching robot that drives nearer to what it "
                                   "touches as stopped there (memory=true only)")

    def __init__(self, options: ScorerOptions | None = None, *, depth_provider: Any = None, **values: Any) -> None:
        o = self.options = self.make_options(options, values)
        if depth_provider is not None and not (hasattr(depth_provider, "predict") or callable(depth_provider)):
            raise ScorerError("scorer 'point': depth_provider must have predict(rgb (B, H, W, 3) uint8) -> "
                              f"(B, H, W) metres, or be such a callable; got {type(depth_provider).__name__}")
        if o.depth_source == "provider" and depth_provider is None and o.obstacle_weight > 0:
            raise ScorerError("scorer 'point': depth_source='provider' but no depth_provider was given")
        self.distance_weight, self.obstacle_weight = o.distance_weight, o.obstacle_weight
        self.min_clearance, self.center = o.min_clearance, o.center
        self.depth_source, self.depth_provider = o.depth_source, depth_provider
        self.map_collision_weight = o.map_collision_weight
        self.map = DepthMap(resolution=o.map_resolution) if o.memory else None

    def reset(self) -> None:
        if self.map is not None:
            self.map.reset()

    def feel(self, points: np.ndarray) -> None:
        """With ``felt=true``, mark where an obstacle stopped the robot on the map."""
        if self.map is not None and self.options.felt:
            self.map.mark(points)

    def observe(self, rgb: np.ndarray, depth: np.ndarray | None, pose: np.ndarray, robot: Any) -> None:
        """Add the real frame's obstacles to the map (``memory=true``).

        Depth is the frame's own (the robot's depth camera) unless there is none or
        ``depth_source="provider"``, when the depth provider estimates it from the frame's RGB.
        """
        if self.map is None:
            return
        if (depth is None or self.depth_source == "provider") and self.depth_provider is not None:
            predict = getattr(self.depth_provider, "predict", self.depth_provider)
            depth = np.asarray(predict(np.asarray(rgb)[None]), dtype=np.float64)[0]
        if depth is None:
            if self.depth_source != "auto":
                raise ScorerError("scorer 'point': memory=true maps the robot's depth frames, but the observation "
                                  "has no depth and no depth_provider was given")
            warn_once("point-memory", "scorer 'point': the robot's frames have no depth and no depth_provider was "
                                      "given, so nothing is mapped and the distance is the straight line (the "
                                      "navwm-depth plugin's point-da estimates depth)")
            return
        self.map.integrate(depth, pose, robot)

    @classmethod
    def for_tests(cls, tmp_path: Any = None, **options: Any) -> PointScorer:
        """No weights; depth comes from ``Imagination.depth`` (the contract test supplies it)."""
        return cls(**options)

    def encode_goal(self, goal: Any) -> np.ndarray:
        self.check_goal(goal)
        g = np.asarray(goal, dtype=np.float64)
        if not np.isfinite(g).all():
            raise ScorerError(f"scorer 'point': goal point must be finite metres, got {g.tolist()}")
        return g  # (2,) odometry frame

    def _depth(self, imagination: Imagination) -> np.ndarray | None:
        """(N, L, H, W) metres from the configured source; None (``depth_source="auto"`` only) where there is none."""
        n, length = imagination.rgb.shape[:2]
        if imagination.depth is not None and self.depth_source in ("auto", "imagination"):
            depth = np.asarray(imagination.depth, dtype=np.float64)
        elif self.depth_provider is not None and self.depth_source in ("auto", "provider"):
            rgb = np.asarray(imagination.rgb)
            flat = rgb.reshape(n * length, *rgb.shape[2:])  # (N L, H, W, 3)
            predict = getattr(self.depth_provider, "predict", self.depth_provider)
            depth = np.asarray(predict(flat), dtype=np.float64)
            if depth.ndim != 3 or depth.shape[0] != n * length:
                raise ScorerError(f"scorer 'point': depth_provider returned {depth.shape}, expected "
                                  f"({n * length}, H, W) metres for {n * length} frames")
            depth = depth.reshape(n, length, *depth.shape[1:])
        elif self.depth_source == "auto":
            return None
        else:
            where = {"auto": "the imagination has no depth channel and no depth_provider was given",
                     "imagination": "depth_source='imagination' but the world model imagined no depth",
                     "provider": "depth_source='provider' but no depth_provider was given"}[self.depth_source]
            raise ScorerError(f"scorer 'point': the obstacle term needs depth: {where}. Use a world model that "
                              "predicts depth, pass depth_provider= (e.g. the navwm-depth plugin), or set "
                              "obstacle_weight=0")
        if depth.ndim != 4 or depth.shape[:2] != (n, length):
            raise ScorerError(f"scorer 'point': depth must be (N, L, H, W) = ({n}, {length}, H, W), got {depth.shape}")
        return depth

    def map_collisions(self, imagination: Imagination) -> np.ndarray:
        """(N,) fraction of each candidate's waypoints inside mapped obstacles (inflated by radius + margin)."""
        assert self.map is not None
        return self.map.blocked()[self.map.cells(imagination.path_odom()[:, 1:])].mean(axis=1)

    def stopping_points(self, imagination: Imagination) -> np.ndarray:
        """(N, 2) where each candidate would stop on the map: its last waypoint before it first drives
        into something seen (the map inflated by the robot's radius alone), else its end.

        A world model may imagine driving through a wall, and the far side of a wall is close to a
        goal behind it; the real robot stops at the wall, so that is where the candidate is judged.
        Waypoints that stay in contact from the current position on do not count as driving in,
        unless ``felt=true`` and they head on into what the robot touches.
        """
        path, stop = self._stops(imagination)
        return path[np.arange(len(path)), stop]

    def _stops(self, imagination: Imagination) -> tuple[np.ndarray, np.ndarray]:
        """The candidates' odometry paths (N, L + 1, 2) and the index into each of its stopping point."""
        assert self.map is not None
        path = imagination.path_odom()  # (N, L + 1, 2)
        entering = self.map.entering(path, pushing=self.options.felt)  # (N, L)
        return path, np.where(entering.any(axis=1), entering.argmax(axis=1), path.shape[1] - 1)

    def felt_collisions(self, imagination: Imagination,
                        stops: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """(N,) with ``felt=true``: the share of each candidate's waypoints inside mapped obstacles
        (inflated by radius + margin) as the robot would really drive it, standing at its stopping
        point from there on, plus the share of its steps spent pressed against what stopped it. A
        robot pinned in a corner then turns where it stands rather than pushing on: turning costs
        what standing there costs, pushing costs that and every push."""
        assert self.map is not None
        path, stop = self._stops(imagination) if stops is None else stops  # ``stops``: what score found already
        steps = np.arange(path.shape[1])[None]  # (1, L + 1)
        driven = path[np.arange(len(path))[:, None], np.minimum(steps, stop[:, None])]  # (N, L + 1, 2)
        inside = self.map.blocked()[self.map.cells(driven[:, 1:])].mean(axis=1)
        pushes = (path.shape[1] - 1 - stop) / (path.shape[1] - 1)
        return inside + pushes

    def obstacle_term(self, imagination: Imagination) -> np.ndarray:
        """(N,) mean over frames of relu(min_clearance - mean central depth), metres; 0 where ``auto`` finds no
        depth (an RGB-only world model and no depth provider), said once."""
        depth = self._depth(imagination)
        if depth is None:
            warn_once("point-obstacle", "scorer 'point': the world model imagines no depth and no depth_provider "
                                        "was given, so the obstacle term is 0 (point:obstacle_weight=0 says so "
                                        "explicitly; the navwm-depth plugin's point-da estimates depth)")
            return np.zeros(len(imagination))
        return clearance_penalty(depth, self.min_clearance, self.center)

    def score(self, imagination: Imagination, goal_state: np.ndarray) -> np.ndarray:
        mapped = self.map is not None and self.map.occupied.any()
        stops = None
        if not mapped:  # nothing seen (yet): the straight line
            distance = np.linalg.norm(imagination.endpoints_odom() - goal_state[None], axis=1)
        else:
            path, stop = stops = self._stops(imagination)  # walked once, for the distance and the collisions
            distance = self.map.lookup(self.map.cost_to_go(goal_state), path[np.arange(len(path)), stop])
        cost = self.distance_weight * distance
        if self.map is not None and self.map_collision_weight > 0:
            collisions = self.felt_collisions(imagination, stops) if self.options.felt and mapped \
                else self.map_collisions(imagination)
            cost = cost + self.map_collision_weight * collisions
        if self.obstacle_weight > 0:
            cost = cost + self.obstacle_weight * self.obstacle_term(imagination)
        return cost.astype(np.float64)
