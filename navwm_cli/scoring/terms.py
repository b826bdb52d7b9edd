"""Episode-level terms: goal-free costs that any scorer can be summed with.

A term scores the N imagined candidates without looking at the goal, from what the episode has
shown so far (the robot's real frames, passed to ``observe``) or from the imagined depth. It is
registered like a scorer (``register_scorers``) with ``goal_kind = "any"``, has typed ``Options``
like one, and is combined with a scorer in the one way scorers combine, a weighted sum
(:class:`~navwm_cli.scoring.combine.WeightedScorer`; on the command line
``latent-l2:pool=8 + 0.4*clearance + 0.05*revisit + avoid-seen``). Built in:

- ``clearance``: how far the nearest non-floor point straight ahead in each imagined depth frame
  falls inside ``min_clearance`` m, 0 to 1, averaged over the frames
  (:func:`nearest_obstacle_penalty`); 0 where the imagination has no depth. Keeps the robot off
  walls while an image cost matches the view (the camera's height and field of view are the last
  ``observe``d robot's, else the default robot's). With ``depth=seen`` it reads, instead of the
  imagined depth, the last real depth frame seen from each candidate's poses
  (:func:`seen_obstacle_distance`): the same for every world model, and sharper than a narrow
  network's depth (docs/notebook.md, "Clearance from the depth the robot has seen"); with
  ``depth=map``, every real depth frame of the episode as an obstacle map (the ``avoid-seen``
  term's :class:`~navwm_cli.scoring.memory.DepthMap`, :func:`map_obstacle_distance`), so what
  was beside the robot before a turn still counts.
- ``revisit``: the :class:`~navwm_cli.scoring.memory.VisitMemory` density at each candidate's end,
  one Gaussian bump of ``radius`` m for every plan made at a place this episode. A cost with a
  false minimum (an image goal matched by a look-alike view) otherwise holds the robot there for
  the rest of its budget; with it the robot moves on after a few plans and keeps searching.
- ``avoid-seen``: the fraction of a candidate's waypoints, from the first one that drives into an
  obstacle the robot's real depth frames have shown (the ``point`` scorer's
  :class:`~navwm_cli.scoring.memory.DepthMap`), to its end. A world model's imagined depth may not
  stop it at a wall; the map of what was really seen does.
- ``contact``: the fraction of a candidate's steps from its first contact with an obstacle to its
  end, where the model reports contacts (``Imagination.collided``: the oracle, which drives the
  simulator, does); 0 for a model that reports none, as every learned world model. A cost that
  reads frames alone rates a candidate pinned against a wall out of view by its frozen frames,
  which can look near the goal; the oracle then plans to push on (docs/results.md). With this term
  the oracle's cost knows what its futures know.
- ``follow``: how far each candidate's path strays from the goal network's proposed path
  (``Imagination.proposal``, set when a ``+policy=`` proposal joined the search), metres over
  ``scale`` averaged over the horizon, each step capped at 1; 0 without a proposal. The goal
  network judges a long route better than an image match does (docs/notebook.md); with this term
  the planner keeps to its proposal unless the other terms (the clearance) pay for leaving it.

The ``point`` scorer keeps its own obstacle term (the paper's central-depth clearance, with depth
from a depth provider where the world model imagines none); it is part of that scorer's cost.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from navwm_cli.scoring.base import GoalScorer, Imagination, warn_once
from navwm_cli.scoring.memory import DepthMap, VisitMemory
from navwm_cli.scoring.options import ScorerOptions, option
from navwm_cli.sim.robot import RobotConfig


def nearest_obstacle_penalty(depth: np.ndarray, clearance: float = 0.5, camera_height: float = 0.5,
                             fov_deg: float = 90.0) -> np.ndarray:
    """(N, L, H, W) z-depth metres -> (N,): mean over frames of how far the nearest obstacle
    straight ahead falls inside ``clearance`` m (0 in the open, 1 at 0 m).

    "Straight ahead" is the central half of the columns (about the robot's width at 0.5 m). A
    pixel is an obstacle unless it is floor: below the horizon, the floor seen by a level camera
    ``camera_height`` m up lies at z-depth camera_height * focal / (row - H / 2 + 0.5), and pixels
    nearer than 85 % of that are obstacles (walls, and low furniture that the image centre would
    miss). Unlike the ``point`` scorer's central-depth term, the open floor in front of a wall does
    not dilute it. NaN counts as 0 m (blocked).
    """
    H, W = depth.shape[-2:]
    focal = (W / 2) / np.tan(np.radians(fov_deg) / 2)  # pixels; square pixels
    rows = np.arange(H) - H / 2 + 0.5  # (H,) pixel rows from the horizon, + is down
    floor = np.where(rows > 0, camera_height * focal / np.maximum(rows, 1e-6), np.inf)  # (H,)
    ahead = np.nan_to_num(np.asarray(depth, dtype=np.float64)[..., W // 4: 3 * W // 4], nan=0.0)  # (N, L, H, w)
    obstacle = ahead < 0.85 * floor[:, None]
    nearest = np.where(obstacle, ahead, np.inf).reshape(*ahead.shape[:2], -1).min(axis=-1)  # (N, L)
    return inside_clearance(nearest, clearance)


def inside_clearance(nearest: np.ndarray, clearance: float) -> np.ndarray:
    """(N, L) metres to the nearest obstacle ahead -> (N,): how far it falls inside ``clearance``, 0 to 1,
    averaged over the frames."""
    return (np.clip(clearance - nearest, 0.0, None) / clearance).mean(axis=1)


def frame_obstacle_points(depth: np.ndarray, camera_height: float = 0.5, fov_deg: float = 90.0) -> np.ndarray:
    """(3, P) float32: the z-depth, metres left of and metres below the optical axis of every pixel of the
    real depth frame (H, W) metres that shows something other than floor (within 15 % of the camera's
    height of it): the points :func:`seen_obstacle_distance` reads, made once per frame."""
    H, W = depth.shape[-2:]
    f = (W / 2) / np.tan(np.radians(fov_deg) / 2)  # pixels; square pixels
    cx, cy = (W - 1) / 2.0, (H - 1) / 2.0
    z = np.nan_to_num(np.asarray(depth, dtype=np.float64), nan=0.0)
    rows, cols = np.mgrid[0:H, 0:W]
    left, down = -(cols - cx) / f * z, (rows - cy) / f * z  # metres left of / below the optical axis
    keep = (z > 0) & (down < 0.85 * camera_height)  # seen, and not floor
    return np.stack([z[keep], left[keep], down[keep]]).astype(np.float32)


def seen_obstacle_distance(depth: np.ndarray, waypoints: np.ndarray, camera_height: float = 0.5,
                           fov_deg: float = 90.0, near: float = 0.05, points: np.ndarray | None = None) -> np.ndarray:
    """(N, L): the z-depth of the nearest obstacle straight ahead from each candidate pose (N, L, 3)
    (x, y, yaw relative to the camera) that the real depth frame (H, W) metres shows; inf where none.

    The frame's pixels become points; a point is an obstacle unless it lies within 15 % of the camera's
    height of the floor (the test :func:`nearest_obstacle_penalty` applies per pixel row, made in 3-D
    once, as a planar move keeps every point's height). From each pose, the nearest obstacle point in
    front of the camera that projects into the frame's central half of columns (and inside its rows)
    is the one that counts. What the frame did not show counts as open (a pose past a wall too: the
    ``avoid-seen`` term rules those out). The nearest point is what a reprojected frame's z-buffer
    would give, without rendering it: one matrix of points x poses. ``points``: the frame's
    :func:`frame_obstacle_points`, where the caller keeps them across plans of one frame.
    """
    H, W = depth.shape[-2:]
    f = (W / 2) / np.tan(np.radians(fov_deg) / 2)  # pixels; square pixels
    cx, cy = (W - 1) / 2.0, (H - 1) / 2.0
    z, left, down = frame_obstacle_points(depth, camera_height, fov_deg) if points is None else points  # (P,) each
    x, y, yaw = (np.asarray(waypoints, dtype=np.float32)[..., k, None] for k in range(3))  # (N, L, 1)
    c, s = np.cos(yaw), np.sin(yaw)
    fwd = z * c + left * s - (x * c + y * s)  # (N, L, P) each point's depth from each pose
    side = f * (left * c - z * s - (y * c - x * s))  # f times metres left of that pose's optical axis
    # Projected column in the central half and row inside the frame, multiplied through by fwd > 0:
    # col = cx + 0.5 - side / fwd in [W // 4, 3 W // 4), row = cy + 0.5 + f down / fwd in [0, H).
    ahead = (fwd > near) & (side <= (cx + 0.5 - W // 4) * fwd) & (side > (cx + 0.5 - 3 * (W // 4)) * fwd)
    ahead &= (f * down >= -(cy + 0.5) * fwd) & (f * down < (H - cy - 0.5) * fwd)
    return np.where(ahead, fwd, np.inf).min(axis=-1, initial=np.inf)


def map_obstacle_distance(points: np.ndarray, pose: np.ndarray, waypoints: np.ndarray, fov_deg: float = 90.0,
                          near: float = 0.05) -> np.ndarray:
    """(N, L): the distance of the nearest obstacle straight ahead from each candidate pose (N, L, 3),
    relative to the odometry ``pose`` (3,), among obstacle ``points`` (P, 2) in the odometry frame
    (the occupied cells of every real depth frame seen so far); inf where none.

    "Straight ahead" is the wedge that the central half of the image's columns sees
    (:func:`nearest_obstacle_penalty`), in the floor plane: no row test, so a low obstacle under
    the camera's view, seen from further back, still counts.
    """
    x, y, yaw = (float(v) for v in np.asarray(pose, dtype=np.float64).reshape(3))
    c, s = np.cos(yaw), np.sin(yaw)
    w = np.asarray(waypoints, dtype=np.float64)
    px = x + c * w[..., 0] - s * w[..., 1]  # (N, L) each pose in the odometry frame
    py = y + s * w[..., 0] + c * w[..., 1]
    heading = yaw + w[..., 2]
    dx = np.asarray(points, dtype=np.float32)[:, 0] - px[..., None].astype(np.float32)  # (N, L, P)
    dy = np.asarray(points, dtype=np.float32)[:, 1] - py[..., None].astype(np.float32)
    hc, hs = np.cos(heading)[..., None].astype(np.float32), np.sin(heading)[..., None].astype(np.float32)
    fwd = dx * hc + dy * hs
    side = dy * hc - dx * hs
    half = np.float32(np.tan(np.radians(fov_deg) / 2) / 2)  # |side| / fwd at the central half's edge
    ahead = (fwd > near) & (np.abs(side) <= half * fwd)
    return np.where(ahead, fwd, np.inf).min(axis=-1, initial=np.inf)


def share_from_first(hits: np.ndarray) -> np.ndarray:
    """(N, L) bool per step -> (N,): the share of each row's steps from its first hit on (0 with none)."""
    return np.maximum.accumulate(hits, axis=1).mean(axis=1)


class EpisodeTerm(GoalScorer):
    """Base of the goal-free terms: ``score`` ignores the goal, ``encode_goal`` returns None.

    Subclasses set ``scorer_id`` and ``Options`` and implement ``penalty``; those with a memory
    override ``forget`` and ``remember``.
    """

    goal_kind: ClassVar[str] = "any"

    def __init__(self, options: ScorerOptions | None = None, **values: Any) -> None:
        self.options = self.make_options(options, values)
        self.robot: Any = RobotConfig()  # camera geometry; updated by observe

    def encode_goal(self, goal: Any = None) -> None:
        return None

    def reset(self) -> None:
        self.forget()

    def observe(self, rgb: np.ndarray, depth: np.ndarray | None, pose: np.ndarray, robot: Any) -> None:
        self.robot = robot
        self.remember(depth, pose, robot)

    def score(self, imagination: Imagination, goal_state: Any = None) -> np.ndarray:
        return self.penalty(imagination)

    def forget(self) -> None:
        """A new episode: drop the memory (nothing by default)."""

    def remember(self, depth: np.ndarray | None, pose: np.ndarray, robot: Any) -> None:
        """A real frame before a plan step (nothing by default)."""

    def penalty(self, imagination: Imagination) -> np.ndarray:
        raise NotImplementedError


class Clearance(EpisodeTerm):
    """The share of each candidate's poses with an obstacle nearer than ``min_clearance`` straight ahead, in the
    imagined depth (:func:`nearest_obstacle_penalty`; 0 where there is none), the last real frame or the map."""

    scorer_id: ClassVar[str] = "clearance"

    @dataclass(frozen=True)
    class Options(ScorerOptions):
        min_clearance: float = option(0.5, "metres: an obstacle nearer than this straight ahead costs", above=0)
        depth: str = option("imagined", "which depth it reads: the world model's imagined depth, the last real "
                            "depth frame seen from each candidate's poses (seen), or every real depth frame of "
                            "the episode as an obstacle map (map); seen and map read the imagined depth where "
                            "the robot has none", choices=("imagined", "seen", "map"))

    def __init__(self, options: ScorerOptions | None = None, **values: Any) -> None:
        super().__init__(options, **values)
        self.seen: np.ndarray | None = None  # the last real depth frame (H, W) metres
        self.points: np.ndarray | None = None  # its obstacle points (depth=seen), or the map's cells (depth=map)
        self.map = DepthMap()  # every real depth frame's obstacles, for depth=map

    def forget(self) -> None:
        self.seen = self.points = None
        self.map.reset()

    def remember(self, depth: np.ndarray | None, pose: np.ndarray, robot: Any) -> None:
        """Keep the frame, and what the planner's every iteration reads of it, made once here."""
        self.seen = None if depth is None else np.asarray(depth, dtype=np.float32)
        if depth is None:
            return
        if self.options.depth == "map":
            self.map.integrate(depth, pose, robot)
            self.points = self.map.grid.cell_to_world(np.nonzero(self.map.occupied)).T  # (P, 2) occupied cell centres
        elif self.options.depth == "seen":
            self.points = frame_obstacle_points(self.seen, float(robot.camera_height), float(robot.fov_deg))

    def penalty(self, imagination: Imagination) -> np.ndarray:
        if self.options.depth == "map" and self.seen is not None:
            points = self.points
            near = np.hypot(*(points - imagination.pose[:2]).T) < 3.0  # the candidates reach 1-2 m
            nearest = map_obstacle_distance(points[near], imagination.pose, imagination.waypoints,
                                            float(self.robot.fov_deg))
            return inside_clearance(nearest, self.options.min_clearance)
        if self.options.depth != "imagined" and self.seen is None:
            warn_once("clearance-seen", f"scorer term 'clearance:depth={self.options.depth}': no real depth frame was "
                                        "observed before this plan (an RGB-only robot, or a plan without --depth), so "
                                        "it reads the imagined depth, as clearance:depth=imagined does")
        elif self.options.depth == "seen":
            nearest = seen_obstacle_distance(self.seen, imagination.waypoints, float(self.robot.camera_height),
                                             float(self.robot.fov_deg), points=self.points)
            return inside_clearance(nearest, self.options.min_clearance)
        if imagination.depth is None:
            warn_once("clearance", "scorer term 'clearance': the world model imagines no depth (an RGB-only model), "
                                   "so the term is 0 for every candidate and changes no plan; plan with an RGB-D "
                                   "model for it, or leave it out of the scorer")
            return np.zeros(len(imagination))
        return nearest_obstacle_penalty(np.asarray(imagination.depth), self.options.min_clearance,
                                        float(self.robot.camera_height), float(self.robot.fov_deg))


class Revisit(EpisodeTerm):
    """The visit density at each candidate's end point."""

    scorer_id: ClassVar[str] = "revisit"

    @dataclass(frozen=True)
    class Options(ScorerOptions):
        radius: float = option(0.3, "metres: the width of the bump each plan leaves where it was made", above=0)

    def __init__(self, options: ScorerOptions | None = None, **values: Any) -> None:
        super().__init__(options, **values)
        self.visits = VisitMemory(self.options.radius)

    def forget(self) -> None:
        self.visits.reset()

    def remember(self, depth: np.ndarray | None, pose: np.ndarray, robot: Any) -> None:
        self.visits.add(pose)

    def penalty(self, imagination: Imagination) -> np.ndarray:
        return self.visits.density(imagination.endpoints_odom())


class AvoidSeen(EpisodeTerm):
    """The share of each candidate's waypoints, from its first drive into a seen obstacle on."""

    scorer_id: ClassVar[str] = "avoid-seen"

    @dataclass(frozen=True)
    class Options(ScorerOptions):
        felt: bool = option(False, "also map where an obstacle stopped the robot, and count a touching robot that "
                                   "drives on into what it touches (as the point scorer's felt=true)")

    def __init__(self, options: ScorerOptions | None = None, **values: Any) -> None:
        super().__init__(options, **values)
        self.map = DepthMap()
        self.saw_depth = False  # a real depth frame was observed this episode

    def feel(self, points: np.ndarray) -> None:
        if self.options.felt:
            self.map.mark(points)

    def forget(self) -> None:
        self.map.reset()
        self.saw_depth = False

    def remember(self, depth: np.ndarray | None, pose: np.ndarray, robot: Any) -> None:
        if depth is not None:
            self.saw_depth = True
            self.map.integrate(depth, pose, robot)

    def penalty(self, imagination: Imagination) -> np.ndarray:
        if not self.saw_depth:
            warn_once("avoid-seen", "scorer term 'avoid-seen': no real depth frame has been observed (an RGB-only "
                                    "robot, or navwm plan without --depth), so the term is 0 for every candidate and "
                                    "changes no plan")
        if not self.map.occupied.any():
            return np.zeros(len(imagination))
        return share_from_first(self.map.entering(imagination.path_odom(), pushing=self.options.felt))


class Contact(EpisodeTerm):
    """The share of each candidate's steps, from its first reported contact on (0 without reports)."""

    scorer_id: ClassVar[str] = "contact"

    @dataclass(frozen=True)
    class Options(ScorerOptions):
        pass

    def penalty(self, imagination: Imagination) -> np.ndarray:
        if imagination.collided is None:
            return np.zeros(len(imagination))
        return share_from_first(np.asarray(imagination.collided, dtype=bool))


class Follow(EpisodeTerm):
    """How far each candidate's path strays from the proposed path (0 without a proposal)."""

    scorer_id: ClassVar[str] = "follow"

    @dataclass(frozen=True)
    class Options(ScorerOptions):
        scale: float = option(1.0, "metres: a step this far from the proposal's costs 1 (the cap)", above=0)

    def penalty(self, imagination: Imagination) -> np.ndarray:
        if imagination.proposal is None:
            return np.zeros(len(imagination))
        gap = np.linalg.norm(imagination.waypoints[..., :2] - imagination.proposal[None, :, :2], axis=-1)  # (N, L)
        return np.minimum(gap / self.options.scale, 1.0).mean(axis=1)


TERMS = [Clearance, Revisit, AvoidSeen, Contact, Follow]
