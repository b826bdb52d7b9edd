"""Topological memory for long image-goal routes (as NoMaD / ViNT navigate with a prior traversal).

A :class:`TopologicalMap` keeps every k-th frame of a traversal as a node, joined to its
neighbours along the traversal. A :class:`TopoNavigator` localises the current frame against
the nodes near the last known node, hands the planner the next node toward the goal as the
subgoal image, and says when the goal node is reached.

Localisation uses a pluggable distance ``(frame (H, W, 3), images (M, H, W, 3)) -> (M,)``; the
default, :func:`scorer_distance`, is an image scorer's cost (e.g. ``lpips``) with the current
frame as the goal and the nodes as one-frame candidates: one encode and one batched score.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from navwm_cli.data import format as fmt
from navwm_cli.motion import PlanningError
from navwm_cli.scoring.base import GoalScorer, Imagination

Distance = Callable[[np.ndarray, np.ndarray], np.ndarray]  # frame (H, W, 3), images (M, H, W, 3) -> (M,)
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")


def scorer_distance(scorer: GoalScorer) -> Distance:
    """An image scorer's cost as a frame-to-nodes distance (episode terms such as ``revisit`` left out)."""
    from navwm_cli.scoring.combine import WeightedScorer

    if scorer.goal_kind != "image":
        raise PlanningError(f"localisation needs an image scorer, but {scorer.scorer_id!r} scores {scorer.goal_kind} goals")
    if isinstance(scorer, WeightedScorer):  # where the robot was says nothing about which node a frame shows
        scorer = scorer.goal_part()
    localiser = getattr(scorer, "localisation_scorer", None)  # a scorer that judges motion, not views, names one
    if callable(localiser):
        scorer = localiser()

    def distance(frame: np.ndarray, images: np.ndarray) -> np.ndarray:
        state = scorer.encode_goal(frame)
        M = len(images)
        batch = Imagination(rgb=images[:, None], waypoints=np.zeros((M, 1, 3)), pose=np.zeros(3), current=frame)
        return np.asarray(scorer.score(batch, state), dtype=np.float64)  # (M,)

    return distance


def pixel_distance(frame: np.ndarray, images: np.ndarray) -> np.ndarray:
    """Mean squared pixel difference in [0, 1] units: a weight-free fallback distance."""
    diff = images.astype(np.float32) / 255.0 - frame.astype(np.float32)[None] / 255.0  # (M, H, W, 3)
    return (diff ** 2).mean(axis=(1, 2, 3)).astype(np.float64)


@dataclass
class TopoNode:
    """One remembered place."""

    index: int  # node id, its position in ``TopologicalMap.nodes``
    frame: int  # frame index in the traversal it came from
    image: np.ndarray  # (H, W, 3) uint8
    pose: np.ndarray | None = None  # (3,) x, y, yaw when the traversal recorded poses


class TopologicalMap:
    """A graph of frames; edges join places that can be driven between."""

    def __init__(self, nodes: list[TopoNode]) -> None:
        if not nodes:
            raise PlanningError("a topological map needs at least one node")
        self.nodes = nodes
        self.edges: dict[int, set[int]] = {n.index: set() for n in nodes}
        for a, b in zip(nodes[:-1], nodes[1:], strict=True):  # consecutive along the traversal
            self.add_edge(a.index, b.index)

    # ------------------------------------------------------------- building

    @classmethod
    def from_frames(cls, images: Sequence[np.ndarray] | np.ndarray, every: int = 1,
                    poses: np.ndarray | None = None) -> TopologicalMap:
        """Every ``every``-th frame of ``images`` (T, H, W, 3), and always the last (the goal end)."""
        if every < 1:
            raise PlanningError(f"node spacing 'every' must be >= 1 frames, got {every}")
        T = len(images)
        if T == 0:
            raise PlanningError("the traversal has no frames")
        if poses is not None and len(poses) != T:
            raise PlanningError(f"got {T} frames but {len(poses)} poses")
        picks = list(range(0, T, every))
        if picks[-1] != T - 1:
            picks.append(T - 1)
        nodes = [TopoNode(i, t, np.asarray(images[t]), None if poses is None else np.asarray(poses[t], dtype=float))
                 for i, t in enumerate(picks)]
        return cls(nodes)

    @classmethod
    def from_trajectory(cls, traj_dir: str | Path, every: int = 4, size: int | None = None) -> TopologicalMap:
        """A GNM-format trajectory directory (frames + traj_data.pkl poses)."""
        poses = fmt.read_poses(traj_dir)  # (T, 3)
        images = [fmt.load_frame(traj_dir, t, size) for t in range(len(poses))]
        return cls.from_frames(images, every, poses)

    @classmethod
    def from_folder(cls, folder: str | Path, every: int = 4, size: int | None = None) -> TopologicalMap:
        """A folder of frames in natural name order (0.jpg, 1.jpg, ..., 10.jpg)."""
        folder = Path(folder)
        if not folder.is_dir():
            raise PlanningError(f"traversal folder {folder} is not a directory")
        paths = sorted((p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES),
                       key=lambda p: fmt.natural_key(p.name))
        if not paths:
            raise PlanningError(f"traversal folder {folder} has no {'/'.join(IMAGE_SUFFIXES)} frames")
        images = []
        for p in paths:
            with Image.open(p) as im:
                im = im.convert("RGB")
                images.append(np.asarray(im if size is None else im.resize((size, size), Image.BICUBIC)))
        return cls.from_frames(images, every)

    def add_edge(self, a: int, b: int) -> None:
        """Join nodes ``a`` and ``b`` both ways (e.g. a shortcut seen on another traversal)."""
        for i in (a, b):
            if i not in self.edges:
                raise PlanningError(f"no node {i} in a map of {len(self.nodes)} nodes")
        self.edges[a].add(b)
        self.edges[b].add(a)

    # -------------------------------------------------------------- queries

    def __len__(self) -> int:
        return len(self.nodes)

    def images(self, indices: Sequence[int]) -> np.ndarray:
        """(M, H, W, 3) the images of nodes ``indices``."""
        return np.stack([self.nodes[i].image for i in indices])

    def hops_from(self, start: int) -> dict[int, int]:
        """Breadth-first hop counts from ``start`` to every reachable node."""
        hops = {start: 0}
        queue = deque([start])
        while queue:
            a = queue.popleft()
            for b in sorted(self.edges[a]):
                if b not in hops:
                    hops[b] = hops[a] + 1
                    queue.append(b)
        return hops

    def shortest_path(self, start: int, goal: int) -> list[int]:
        """Node ids from ``start`` to ``goal`` (both included) with the fewest hops."""
        parent: dict[int, int | None] = {start: None}
        queue = deque([start])
        while queue and goal not in parent:
            a = queue.popleft()
            for b in sorted(self.edges[a]):
                if b not in parent:
                    parent[b] = a
                    queue.append(b)
        if goal not in parent:
            raise PlanningError(f"node {goal} cannot be reached from node {start}")
        path = [goal]
        while (prev := parent[path[-1]]) is not None:
            path.append(prev)
        return path[::-1]


class TopoNavigator:
    """Localise, pick the subgoal, detect arrival, along a :class:`TopologicalMap`.

    ``window``: localisation searches nodes within this many hops of the last known node (all
    nodes before the first fix). ``lookahead``: the subgoal is this many hops further toward the
    goal. ``arrival_distance``: the goal is reached when localised at the goal node with a
    distance at most this (None: being localised there is enough).
    """

    def __init__(self, graph: TopologicalMap, distance: Distance = pixel_distance, goal: int | None = None,
                 window: int = 3, lookahead: int = 1, arrival_distance: float | None = None) -> None:
        if window < 1 or lookahead < 1:
            raise PlanningError(f"window and lookahead must be >= 1 hops, got {window} and {lookahead}")
        self.graph = graph
        self.distance = distance
        self.goal = len(graph) - 1 if goal is None else int(goal)
        if self.goal not in graph.edges:
            raise PlanningError(f"goal node {self.goal} is not in a map of {len(graph)} nodes")
        self.window = window
        self.lookahead = lookahead
        self.arrival_distance = arrival_distance
        self.current: int | None = None  # the last localised node
        self.last_distance = float("inf")  # its distance to the current frame

    def localise(self, frame: np.ndarray) -> int:
        """The node that best matches ``frame`` among those near the last known node."""
        if self.current is None:
            candidates = sorted(self.graph.edges)
        else:
            candidates = sorted(i for i, h in self.graph.hops_from(self.current).items() if h <= self.window)
        d = np.asarray(self.distance(frame, self.graph.images(candidates)), dtype=np.float64)  # (M,)
        if d.shape != (len(candidates),):
            raise PlanningError(f"the localisation distance returned shape {d.shape}, expected ({len(candidates)},)")
        best = int(np.argmin(d))
        self.current, self.last_distance = candidates[best], float(d[best])
        return self.current

    def subgoal(self, frame: np.ndarray) -> TopoNode:
        """Localise ``frame`` and return the node ``lookahead`` hops further toward the goal."""
        path = self.graph.shortest_path(self.localise(frame), self.goal)
        return self.graph.nodes[path[min(self.lookahead, len(path) - 1)]]

    def arrived(self, frame: np.ndarray | None = None) -> bool:
        """True when localised at the goal node (and close enough); localises ``frame`` first if given."""
        if frame is not None:
            self.localise(frame)
        if self.current != self.goal:
            return False
        return self.arrival_distance is None or self.last_distance <= self.arrival_distance

    def route(self) -> list[Any]:
        """Node ids from the current node to the goal ([] before the first fix)."""
        return [] if self.current is None else self.graph.shortest_path(self.current, self.goal)

    @classmethod
    def for_route(cls, frames: Sequence[np.ndarray], scorer: GoalScorer, every: int = 4,
                  poses: np.ndarray | None = None) -> TopoNavigator:
        """The navigator of a traversal ending at the goal frame, localising with ``scorer``'s image
        distance: what closed-loop evaluation and ``navwm serve`` sessions give long image routes."""
        graph = TopologicalMap.from_frames(frames, every, poses)
        return cls(graph, distance=scorer_distance(scorer), window=2, lookahead=1)
