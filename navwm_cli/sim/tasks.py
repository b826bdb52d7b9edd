"""Navigation episodes: image-goal, point-goal and language-goal tasks.

Success rules (used by evaluation through ``goal_distance``):

- ``image`` and ``point``: the robot's centre comes within ``success_radius`` = 0.5 m of the
  goal pose's xy.
- ``language``: the robot's centre comes within ``success_radius`` = 1.0 m of the target
  object's nearest footprint point (the distance to its axis-aligned floor box, 0 inside).

Tiers (:mod:`navwm_cli.sim.tiers`): ``make_episodes(..., tier="hard")`` keeps only start-goal
pairs 4-8 m apart in different rooms, through a doorway, with the straight line blocked and an
obstacle on the route hidden from the start; its episodes are ``<scene>-<task>-hard-<seed>-<k>``.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from navwm_cli.errors import DataError, SimError
from navwm_cli.jsonl import json_lines
from navwm_cli.sim.env import NavEnv, RobotConfig, disk_hits_boxes
from navwm_cli.sim.expert import geodesic_distance, planning_grid
from navwm_cli.sim.scene import ApartmentSpec, SceneObject

TASKS = ("image", "point", "language")
SUCCESS_RADIUS = {"image": 0.5, "point": 0.5, "language": 1.0}

INSTRUCTIONS = (
    "go to the {name} in the {room}",
    "find the {name}",
    "navigate to the {name}",
    "walk over to the {name} in the {room}",
    "head to the {room} and stop by the {name}",
    "the {name} is in the {room}. go there",
    "take me to the {name}",
)


@dataclass
class Episode:
    """One navigation episode. Poses are world (x, y, yaw); see the module doc for success."""

    episode_id: str
    scene: str  # e.g. "apartment-7"
    task: str  # "image" | "point" | "language"
    seed: int  # the seed passed to make_episodes
    start_pose: list[float]  # [x, y, yaw]
    goal_pose: list[float]  # [x, y, yaw]; for language, a free pose near the target facing it
    goal_point: list[float]  # goal xy in the robot's start frame: x forward, y left
    target: str | None  # object name for language episodes, else None
    instruction: str  # the sentence for language episodes, else ""
    geodesic_distance: float  # shortest-path length start -> goal pose, metres
    success_radius: float  # metres; 0.5 (image, point) or 1.0 (language)
    tier: str = "easy"  # easy | hard (navwm_cli.sim.tiers)


def to_start_frame(start_pose: Any, xy: Any) -> np.ndarray:
    """World point ``xy`` in the frame of ``start_pose``: x forward, y left."""
    x0, y0, yaw = (float(v) for v in start_pose[:3])
    dx, dy = float(xy[0]) - x0, float(xy[1]) - y0
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([c * dx + s * dy, -s * dx + c * dy])


def distance_to_object(obj: SceneObject, xy: Any) -> Any:
    """Distance from a point ``xy`` (2,) to the object's floor footprint (0 inside it); for points
    (M, 2), the (M,) distances."""
    hx, hy = obj.half_xy
    points = np.asarray(xy, dtype=np.float64)
    if points.ndim == 2:
        dx = np.maximum(np.abs(points[:, 0] - obj.center[0]) - hx, 0.0)
        dy = np.maximum(np.abs(points[:, 1] - obj.center[1]) - hy, 0.0)
        return np.sqrt(dx * dx + dy * dy)
    dx = max(abs(float(xy[0]) - obj.center[0]) - hx, 0.0)
    dy = max(abs(float(xy[1]) - obj.center[1]) - hy, 0.0)
    return math.hypot(dx, dy)


def goal_distance(episode: Episode, xy: Any, spec: ApartmentSpec | None = None) -> float:
    """The distance that the success rule compares with ``episode.success_radius``."""
    if episode.task == "language":
        if spec is None or episode.target is None:
            raise SimError(f"episode {episode.episode_id}: language success needs the scene spec")
        return distance_to_object(spec.object_named(episode.target), xy)
    return float(np.hypot(xy[0] - episode.goal_pose[0], xy[1] - episode.goal_pose[1]))


def _free_pose(spec: ApartmentSpec, rng: np.random.Generator, clearance: float) -> np.ndarray:
    """A random (x, y, yaw) whose robot disk is clear of everything by ``clearance``."""
    grid = planning_grid(spec)
    boxes = spec.obstacle_boxes()
    for _ in range(200):
        xy = grid.sample_free(rng)
        if not disk_hits_boxes(boxes, xy, clearance):
            return np.array([xy[0], xy[1], rng.uniform(-math.pi, math.pi)])
    raise SimError(f"no free pose with clearance {clearance} m in {spec.name}")


def _pose_near(spec: ApartmentSpec, obj: SceneObject, rng: np.random.Generator) -> np.ndarray | None:
    """A free pose in the object's room 0.35-0.7 m from its footprint, facing its centre."""
    grid = planning_grid(spec)
    hx, hy = obj.half_xy
    for _ in range(100):
        angle = rng.uniform(-math.pi, math.pi)
        gap = rng.uniform(0.35, 0.7)
        # Walk out from the centre along `angle` until we are `gap` beyond the footprint.
        c, s = math.cos(angle), math.sin(angle)
        to_edge = min(hx / abs(c) if abs(c) > 1e-9 else math.inf, hy / abs(s) if abs(s) > 1e-9 else math.inf)
        xy = np.array(obj.center) + (to_edge + gap) * np.array([c, s])
        room = spec.room_at(xy)
        if grid.is_free(xy) and room is not None and room.name == obj.room:
            yaw = math.atan2(obj.center[1] - xy[1], obj.center[0] - xy[0])
            return np.array([xy[0], xy[1], yaw])
    return None


def make_episodes(spec: ApartmentSpec, task: str, n: int, seed: int, min_geodesic: float = 1.0,
                  max_geodesic: float | None = None, tier: str = "easy") -> list[Episode]:
    """``n`` episodes of ``task`` in ``spec``; the same (scene, task, seed, tier) gives the same list.

    ``tier="hard"`` keeps only pairs that :func:`~navwm_cli.sim.tiers.is_hard` accepts (in
    ``[min_geodesic, max_geodesic]``, 4-8 m in the benchmark protocol), from a seed stream of its own.
    """
    from navwm_cli.sim.tiers import TIERS, is_hard, route_facts

    if task not in TASKS:
        raise SimError(f"unknown task {task!r}: expected one of {', '.join(TASKS)}")
    if tier not in TIERS:
        raise SimError(f"unknown tier {tier!r}: expected one of {', '.join(TIERS)}")
    if n < 0:
        raise SimError(f"number of episodes must be >= 0, got {n}")
    if max_geodesic is not None and max_geodesic < min_geodesic:
        raise SimError(f"max_geodesic {max_geodesic} is below min_geodesic {min_geodesic}")
    hard = tier == "hard"
    rng = np.random.default_rng([spec.seed, TASKS.index(task), int(seed), *([1] if hard else [])])
    clearance = RobotConfig().radius + 0.12
    episodes: list[Episode] = []
    attempts = 0
    limit = (400 * max(n, 1) + 400) if hard else (50 * max(n, 1) + 100)  # hard pairs are rarer
    while len(episodes) < n:
        attempts += 1
        if attempts > limit:
            raise SimError(
                f"could only make {len(episodes)} of {n} {tier} {task} episodes in {spec.name} with "
                f"geodesic distance in [{min_geodesic}, {max_geodesic}] m"
            )
        start = _free_pose(spec, rng, clearance)
        target: SceneObject | None = None
        if task == "language":
            target = spec.objects[int(rng.integers(len(spec.objects)))]
            goal = _pose_near(spec, target, rng)
            if goal is None:
                continue
        else:
            goal = _free_pose(spec, rng, clearance)
        if hard and (spec.room_at(start) == spec.room_at(goal)
                     or (max_geodesic is not None and math.dist(start[:2], goal[:2]) > max_geodesic)):
            continue  # cheap rejections before the shortest path
        try:
            if hard:
                facts = route_facts(spec, start, goal)
                if not is_hard(facts, min_geodesic, math.inf if max_geodesic is None else max_geodesic):
                    continue
                distance = facts.geodesic
            else:
                distance = geodesic_distance(spec, start[:2], goal[:2])
        except SimError:
            continue
        if distance < min_geodesic or (max_geodesic is not None and distance > max_geodesic):
            continue
        if target is not None and distance_to_object(target, start[:2]) <= SUCCESS_RADIUS["language"] + 0.5:
            continue  # a language episode starts at least 0.5 m outside its success region
        instruction = ""
        if target is not None:
            template = INSTRUCTIONS[int(rng.integers(len(INSTRUCTIONS)))]
            instruction = template.format(name=target.name, room=target.room)
        episodes.append(Episode(
            episode_id=f"{spec.name}-{task}-{'hard-' if hard else ''}{seed}-{len(episodes):04d}",
            scene=spec.name,
            task=task,
            seed=int(seed),
            start_pose=[float(v) for v in start],
            goal_pose=[float(v) for v in goal],
            goal_point=[float(v) for v in to_start_frame(start, goal[:2])],
            target=target.name if target is not None else None,
            instruction=instruction,
            geodesic_distance=float(distance),
            success_radius=SUCCESS_RADIUS[task],
            tier=tier,
        ))
    return episodes


def align_to_path(spec: ApartmentSpec, episodes: list[Episode], seed: int = 0) -> list[Episode]:
    """Image-goal episodes posed as on a recorded traversal of the shortest path.

    As in NWM's and NoMaD's goal-from-trajectory evaluations, the goal frame looks the way the
    path arrives (heading of its last leg +- 20 deg), and the robot starts facing roughly along the
    path's first leg (+- 45 deg); positions and geodesic distances stay those of ``episodes``. A goal
    image of a random heading (``make_episodes``' own) can face a bare wall that no view on the way
    resembles. Seeded: the same (episodes, seed) gives the same poses.
    """
    from dataclasses import replace

    from navwm_cli.sim.expert import plan_path

    def heading(a: np.ndarray, b: np.ndarray) -> float:
        return float(np.arctan2(b[1] - a[1], b[0] - a[0]))

    rng = np.random.default_rng([int(seed), 1])
    aligned = []
    for ep in episodes:
        path = plan_path(spec, ep.start_pose[:2], ep.goal_pose[:2])  # (K, 2)
        start_yaw = heading(path[0], path[1]) + rng.uniform(-math.pi / 4, math.pi / 4)
        goal_yaw = heading(path[-2], path[-1]) + rng.uniform(-math.pi / 9, math.pi / 9)
        start = [*ep.start_pose[:2], start_yaw]
        aligned.append(replace(ep, start_pose=start, goal_pose=[*ep.goal_pose[:2], goal_yaw],
                               goal_point=[float(v) for v in to_start_frame(start, ep.goal_pose)]))
    return aligned


def save_episodes(path: str | Path, episodes: list[Episode]) -> Path:
    """Write episodes as JSON lines, one episode per line."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", encoding="utf-8") as f:
        for episode in episodes:
            f.write(json.dumps(asdict(episode)) + "\n")
    return path


def load_episodes(path: str | Path) -> list[Episode]:
    """Read episodes written by ``save_episodes``; ``DataError`` names a bad line."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"episode file {path} does not exist")
    names = {f.name for f in fields(Episode)}
    episodes = []
    for number, record in json_lines(path):
        if not isinstance(record, dict) or not names - {"tier"} <= set(record) <= names:  # files before tiers lack it
            got = sorted(record) if isinstance(record, dict) else type(record).__name__
            raise DataError(f"{path}:{number}: expected episode fields {sorted(names)}, got {got}")
        if record["task"] not in TASKS:
            raise DataError(f"{path}:{number}: unknown task {record['task']!r}")
        episodes.append(Episode(**record))
    return episodes


def render_goal_images(env: NavEnv, episodes: list[Episode], out_dir: str | Path) -> list[Path]:
    """Write ``<episode_id>.png``, the camera frame at each episode's goal pose."""
    from PIL import Image

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for episode in episodes:
        if episode.scene != env.spec.name:
            raise SimError(
                f"episode {episode.episode_id} is in {episode.scene}, but the env is {env.spec.name}"
            )
        frame = env.render_at(episode.goal_pose).rgb
        target = out_dir / f"{episode.episode_id}.png"
        Image.fromarray(frame).save(target)
        written.append(target)
    return written
