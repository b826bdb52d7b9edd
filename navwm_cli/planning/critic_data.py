"""The goal-progress critic's data: candidates sampled as CEM samples them, imagined by the world
models the critic will judge, labelled by the simulator.

``collect_critic_data(cfg, out_dir)`` writes, for each scene of ``critic.scenes`` (the protocol's
training apartments by default; never a validation or test apartment for training data), files of
``critic.states_per_file`` start states, ``<out>/<scene>/states-<k>.npz``. A start state is:

- a free robot pose (random position and heading, some close to walls as the planner often is);
  its observation (RGB and metric depth);
- ``critic.candidates`` command sequences, drawn as the CEM draws them: the anchor grid of the
  planning section's search, Gaussian perturbations of anchors (as a later iteration refits),
  random Gaussian sequences (random initialisation), and the shipped goal network's proposal for
  the first image goals (the ``+policy=`` row's candidate);
- each candidate imagined by every model of ``critic.imaginers`` exactly as the planner imagines it
  (:func:`~navwm_cli.planning.registry.load_model`, posterior means, the real current depth): its
  final frame (RGB, depth where the model gives it) and the waypoints the planner's scorers see (the
  oracle's are the poses reached, the others' the commanded ones);
- each candidate driven in the simulator with the env's own kinematics and collision stops
  (:class:`~navwm_cli.planning.oracle.OracleModel`): the true end pose and whether it touched an
  obstacle;
- goals of every kind, each labelled for every candidate with the geodesic distance from the true
  end position to the goal (:mod:`navwm_cli.sim.geodesic`; a candidate stopped behind a wall is
  labelled with the way round it): image goals (goal frames rendered on the shortest route to a
  random place, heading along the route, as the protocol's goals and the topological memory's
  subgoals look, and views from random poses), text goals (an object of the scene and a sentence of
  :data:`~navwm_cli.sim.tasks.INSTRUCTIONS`; the distance to its 1 m success region), point goals
  (a free position, given in the robot's frame).

State ``i`` of a scene is a pure function of ``(critic.seed, scene, i)``; each file is written
atomically (temporary name, then rename), so a killed run keeps every finished file and a rerun
skips them. ``--shard i/n`` gives a process every n-th file. ``check_critic_data`` reads every file
back and checks shapes, labels and the settings recorded in ``critic-data.json``
(:mod:`navwm_cli.data.critic`, the format).
"""

from __future__ import annotations

import json
import math
import os
import zlib
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from navwm_cli.config import Config, CriticSection
from navwm_cli.data.critic import (
    DATA_FILE,
    DEPTH_MISSING,
    GOAL_KINDS,
    VIEWS_DIR,
    check_critic_data,
    state_files,
    world_to_frame,
)
from navwm_cli.errors import DataError
from navwm_cli.motion import VelocityLimits, integrate_unicycle, sample_candidates, waypoints_to_actions


def _settings(c: CriticSection, horizon: int, robot: Any) -> dict[str, Any]:
    """What a resumed collection must keep (the data section of ``critic``, the horizon, the robot)."""
    keys = ("seed", "candidates", "image_goals", "text_goals", "point_goals", "imaginers", "states_per_file",
            "near_wall_fraction")
    return {**{k: getattr(c, k) for k in keys}, "horizon": int(horizon), "robot": asdict(robot)}


def _check_resume(out_dir: Path, settings: dict[str, Any]) -> None:
    path = out_dir / DATA_FILE
    if path.exists():
        try:
            before = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise DataError(f"{path}: unreadable ({e}); restore it or use another --out") from None
        diff = [f"{k} ({before.get(k)!r} there, {v!r} now)" for k, v in settings.items() if before.get(k) != v]
        if diff:
            raise DataError(f"--out {out_dir} holds critic data made with other settings: {'; '.join(diff)}. "
                            "Use the same settings to resume, or another --out")
    else:
        out_dir.mkdir(parents=True, exist_ok=True)
        tmp = out_dir / f".{DATA_FILE}.{os.getpid()}"
        tmp.write_text(json.dumps(settings, indent=2) + "\n")
        os.replace(tmp, path)


# ------------------------------------------------------------------------------------------ goals


def _route_goal(spec: Any, start: np.ndarray, far: np.ndarray, rng: np.random.Generator) -> np.ndarray | None:
    """A pose on the shortest route from ``start`` to ``far``, U(0.3, 4.5) m along it, facing along it."""
    from navwm_cli.errors import SimError
    from navwm_cli.sim.expert import plan_path

    try:
        path = plan_path(spec, start[:2], far)  # (K, 2)
    except SimError:
        return None
    seg = np.diff(path, axis=0)
    lengths = np.hypot(seg[:, 0], seg[:, 1])
    total = float(lengths.sum())
    if total < 0.3:
        return None
    s = rng.uniform(0.3, min(4.5, total))
    k = int(np.searchsorted(np.cumsum(lengths), s))
    k = min(k, len(seg) - 1)
    before = float(np.cumsum(lengths)[k] - lengths[k])
    xy = path[k] + seg[k] * ((s - before) / max(lengths[k], 1e-9))
    yaw = math.atan2(seg[k][1], seg[k][0]) + rng.uniform(-math.pi / 9, math.pi / 9)
    return np.array([xy[0], xy[1], yaw])


def make_goals(env: Any, start: np.ndarray, c: CriticSection, rng: np.random.Generator,
               geo: Any, start_field: np.ndarray) -> dict[str, Any]:
    """The goals of one start state, with the raw goal each scorer would get and the field that labels it."""
    from navwm_cli.sim.tasks import INSTRUCTIONS, SUCCESS_RADIUS

    spec = env.spec
    centres = geo.grid.origin + geo.resolution * geo.cells[:, ::-1]  # (M, 2) world xy of every free node
    reach = start_field  # metres from the start to every node

    def free_within(lo: float, hi: float) -> np.ndarray:
        ok = np.nonzero((reach >= lo) & (reach <= hi))[0]
        ok = ok if len(ok) else np.nonzero(np.isfinite(reach))[0]
        return centres[int(ok[rng.integers(len(ok))])] + rng.uniform(-0.02, 0.02, 2)

    images, image_poses, image_route, image_fields = [], [], [], []
    while len(images) < c.image_goals:
        route = len(images) < c.image_goals - max(1, c.image_goals // 4)  # the last quarter: views off the route
        pose = None
        if route:
            pose = _route_goal(spec, start, free_within(1.5, 8.0), rng)
        if pose is None:
            xy = free_within(0.3, 6.0)
            pose = np.array([xy[0], xy[1], rng.uniform(-math.pi, math.pi)])
        if not env.is_pose_free(pose[:2]):
            continue
        images.append(env.render_at(pose).rgb)
        image_poses.append(pose)
        image_route.append(route)
        image_fields.append(geo.point_field(pose[:2]))
    objects = list(spec.objects)
    texts, targets, text_fields = [], [], []
    for j in rng.permutation(len(objects))[: c.text_goals]:
        obj = objects[int(j)]
        template = INSTRUCTIONS[int(rng.integers(len(INSTRUCTIONS)))]
        texts.append(template.format(name=obj.name, room=obj.room))
        targets.append(obj.name)
        text_fields.append(geo.region_field(obj, SUCCESS_RADIUS["language"]))
    points, point_fields = [], []
    for j in range(c.point_goals):
        xy = free_within(0.5, 4.0) if j % 2 == 0 else free_within(4.0, 8.0)
        points.append(xy)
        point_fields.append(geo.point_field(xy))
    return {"image": np.stack(images), "image_pose": np.stack(image_poses), "image_route": np.array(image_route),
            "text": texts, "target": targets, "point_world": np.stack(points) if points else np.zeros((0, 2)),
            "fields": {"image": image_fields, "text": text_fields, "point": point_fields}}


# ----------------------------------------------------------------------------------------- states


def _start_pose(env: Any, c: CriticSection, rng: np.random.Generator) -> np.ndarray:
    clearance = env.robot.radius + (0.02 if rng.random() < c.near_wall_fraction else rng.uniform(0.1, 0.5))
    return env.sample_free_pose(rng, clearance=clearance)


def make_state(env: Any, models: dict[str, Any], proposer: Any, c: CriticSection, horizon: int, anchors: int,
               rng: np.random.Generator, geo: Any, seed: int) -> dict[str, Any]:
    """One start state of ``env``'s scene: observation, candidates, their imaginations, rollouts, goals, labels."""
    from navwm_cli.planning.oracle import OracleModel

    start = _start_pose(env, c, rng)
    env.set_pose(start)
    obs = env.render()
    start_field = geo.point_field(start[:2])
    goals = make_goals(env, start, c, rng, geo, start_field)
    env.set_pose(start)
    r = env.robot
    limits = VelocityLimits.of_robot(r.max_v, r.max_w)
    proposals = None
    if proposer is not None and c.proposals:
        rows = []
        for goal in goals["image"][: c.proposals]:
            proposer.set_goal(goal)
            rows.append(proposer.propose(obs.rgb[None])[0])
        proposals = np.stack(rows)
    commands, origin = sample_candidates(c.candidates, horizon, limits, rng, anchors, proposals)  # (N, L, 2)
    N = len(commands)
    oracle = OracleModel(env, horizon=horizon, final_frame_only=True)
    poses, collided = oracle.simulate(commands)  # (N, L, 3) world, (N, L)
    commanded = integrate_unicycle(commands, r.dt)  # (N, L, 3) relative to the start
    actions = waypoints_to_actions(commanded)  # (N, L, 4)
    context = np.broadcast_to(obs.rgb[None, None], (N, 1, *obs.rgb.shape))
    depth = np.broadcast_to(obs.depth[None, None], (N, 1, *obs.depth.shape))
    size = obs.rgb.shape[0]
    M = len(models)
    frames = np.empty((M, N, size, size, 3), dtype=np.uint8)
    frame_depth = np.full((M, N, size, size), DEPTH_MISSING, dtype=np.float16)
    waypoints = np.empty((M, N, horizon, 3), dtype=np.float32)
    for m, model in enumerate(models.values()):
        out = model.imagine(context, actions, velocities=commands, seed=seed * 1009 + m, context_depth=depth)
        frames[m] = np.asarray(out["rgb"])[:, -1]
        if out.get("depth") is not None:
            frame_depth[m] = np.asarray(out["depth"])[:, -1].astype(np.float16)
        waypoints[m] = out.get("waypoints", commanded)
    end = poses[:, -1, :2]  # (N, 2) where each candidate really ends
    labels = {kind: np.stack([geo.lookup(f, end) for f in goals["fields"][kind]]).astype(np.float32)
              if goals["fields"][kind] else np.zeros((0, N), np.float32) for kind in GOAL_KINDS}
    before = {kind: np.array([geo.lookup(f, start[None, :2])[0] for f in goals["fields"][kind]], dtype=np.float32)
              for kind in GOAL_KINDS}
    return {
        "pose": start.astype(np.float32), "rgb": obs.rgb, "depth": obs.depth.astype(np.float16),
        "commands": commands.astype(np.float32), "origin": origin.astype(np.int8),
        "frames": frames, "frame_depth": frame_depth, "waypoints": waypoints,
        "end": world_to_frame(start, end).astype(np.float32), "collided": collided,
        "image_goal": goals["image"], "image_goal_pose": goals["image_pose"].astype(np.float32),
        "image_route": goals["image_route"], "text": np.array(goals["text"]), "target": np.array(goals["target"]),
        "point_goal": world_to_frame(start, goals["point_world"]).astype(np.float32),
        **{f"label_{k}": v for k, v in labels.items()}, **{f"start_{k}": v for k, v in before.items()},
    }


def _stack(states: list[dict[str, Any]]) -> dict[str, np.ndarray]:
    return {k: np.stack([s[k] for s in states]) for k in states[0]}


def collect_critic_data(cfg: Config, out_dir: str | Path, shard: tuple[int, int] = (0, 1),
                        progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Write this shard's missing state files of every scene; returns counts (module docstring)."""
    from navwm_cli.data.collect import parse_scenes
    from navwm_cli.planning.defaults import PLANNER
    from navwm_cli.planning.registry import load_model, load_proposer, parse_model
    from navwm_cli.plugins import make_env
    from navwm_cli.sim.geodesic import GeodesicMap

    c = cfg.critic
    out_dir = Path(out_dir)
    scenes = parse_scenes(c.scenes)
    horizon = int(cfg.data.horizon)
    _check_resume(out_dir, _settings(c, horizon, cfg.robot))
    jobs = [(scene, path, idx) for scene in scenes for path, idx in state_files(out_dir, scene, c.states, c.states_per_file)]
    jobs = jobs[shard[0]::shard[1]]
    todo = [j for j in jobs if not j[1].exists()]
    done, total = len(jobs) - len(todo), len(jobs)
    if progress is not None:
        progress(done, total)
    if not todo:
        return {"files": total, "written": 0, "scenes": len(scenes)}
    learned = {name: load_model(name, steps=1, mean=PLANNER.wm_mean) for name in c.imaginers
               if parse_model(name).learned}
    proposer = None
    if c.proposals:
        anchor_model = next(iter(learned.values()), None)
        if anchor_model is None:
            raise DataError("critic.proposals > 0 needs a learned model among critic.imaginers (for its limits)")
        proposer = load_proposer(f"shipped+policy={c.proposer}", anchor_model)
    written = 0
    for scene in dict.fromkeys(s for s, _, _ in todo):
        env = make_env(scene, image_size=cfg.robot.image_size)
        try:
            geo = GeodesicMap(env.spec, env.robot.radius)
            models = {name: learned[name] if name in learned else load_model(name, env=env, final_frame_only=True)
                      for name in c.imaginers}
            for s, path, idx in todo:
                if s != scene:
                    continue
                states = []
                for i in idx:
                    rng = np.random.default_rng([c.seed, zlib.crc32(scene.encode()), i])
                    states.append(make_state(env, models, proposer, c, horizon, PLANNER.samples, rng, geo,
                                             seed=c.seed * 100003 + i))
                path.parent.mkdir(parents=True, exist_ok=True)
                tmp = path.with_name(f".{path.stem}.{os.getpid()}.npz")
                np.savez(tmp, **_stack(states), imaginers=np.array(list(c.imaginers)))
                os.replace(tmp, path)
                written += 1
                done += 1
                if progress is not None:
                    progress(done, total)
        finally:
            env.close()
    return {"files": total, "written": written, "scenes": len(scenes)}


# ----------------------------------------------------------------------------------------- checks


# ------------------------------------------------------------------------------------------ views




def _arrival_heading(geo: Any, field: np.ndarray, node: int) -> float | None:
    """The heading at ``node`` of the shortest path from the field's source: from its predecessor (the
    8-neighbour the field is lowest at) to it; None at the source."""
    r, c = geo.cells[node]
    best, where = field[node], None
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            rr, cc = r + dr, c + dc
            if (dr or dc) and 0 <= rr < geo.index.shape[0] and 0 <= cc < geo.index.shape[1]:
                k = geo.index[rr, cc]
                if k >= 0 and field[k] < best:
                    best, where = field[k], (dr, dc)
    return None if where is None else math.atan2(-where[0], -where[1])


def make_views(env: Any, c: CriticSection, rng: np.random.Generator, geo: Any, n: int) -> dict[str, np.ndarray]:
    """``n`` (observation, goal view, the goal's pose in the robot frame) triples of ``env``'s scene: the
    observation at a start pose as :func:`make_state` draws it (half of them turned to face the goal's
    place, within 45 degrees), the goal view at a free place a geodesic distance uniform in 0.2-5 m
    away, facing the way the shortest path arrives there (within 20 degrees; a quarter of them at a
    random heading): the location loss's data (``navwm critic views``)."""
    centres = geo.grid.origin + geo.resolution * geo.cells[:, ::-1]  # (M, 2)
    size = env.robot.image_size
    rgb = np.empty((n, size, size, 3), np.uint8)
    depth = np.empty((n, size, size), np.float16)
    goal = np.empty((n, size, size, 3), np.uint8)
    pose = np.empty((n, 3), np.float32)
    geodesic = np.empty(n, np.float32)
    k = 0
    while k < n:
        start = _start_pose(env, c, rng)
        field = geo.point_field(start[:2])
        want = rng.uniform(0.2, 5.0)  # the goal's geodesic distance, uniform (not the area's, which favours the far)
        near = np.flatnonzero(np.abs(field - want) <= 0.1)
        if not len(near):
            continue
        node = int(near[rng.integers(len(near))])
        xy = centres[node] + rng.uniform(-0.02, 0.02, 2)
        heading = _arrival_heading(geo, field, node)
        if heading is None or rng.random() < 0.25:
            heading = rng.uniform(-math.pi, math.pi)
        else:
            heading += rng.uniform(-math.pi / 9, math.pi / 9)
        if not env.is_pose_free(xy):
            continue
        if rng.random() < 0.5:  # half of them face the goal's place (within 45 degrees), as a planner mostly does
            start[2] = math.atan2(xy[1] - start[1], xy[0] - start[0]) + rng.uniform(-math.pi / 4, math.pi / 4)
        obs, view = env.render_at(start), env.render_at([xy[0], xy[1], heading])
        rel = world_to_frame(start, xy[None])[0]
        rgb[k], depth[k], goal[k] = obs.rgb, obs.depth.astype(np.float16), view.rgb
        pose[k] = (rel[0], rel[1], heading - start[2])
        geodesic[k] = field[node]
        k += 1
    return {"rgb": rgb, "depth": depth, "goal": goal, "pose": pose, "geodesic": geodesic}


def collect_views(cfg: Config, out_dir: str | Path, views: int, shard: tuple[int, int] = (0, 1),
                  progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Write ``views`` located views per scene of ``critic.scenes`` to ``<out>/views/<scene>.npz`` (each
    file atomically; a rerun skips the scenes done); returns counts."""
    from navwm_cli.data.collect import parse_scenes
    from navwm_cli.plugins import make_env
    from navwm_cli.sim.geodesic import GeodesicMap

    c = cfg.critic
    root = Path(out_dir) / VIEWS_DIR
    scenes = parse_scenes(c.scenes)[shard[0]::shard[1]]
    todo = [s for s in scenes if not (root / f"{s}.npz").exists()]
    done = len(scenes) - len(todo)
    if progress is not None:
        progress(done, len(scenes))
    for scene in todo:
        env = make_env(scene, image_size=cfg.robot.image_size)
        try:
            rng = np.random.default_rng([c.seed, zlib.crc32(scene.encode()), 1])
            arrays = make_views(env, c, rng, GeodesicMap(env.spec, env.robot.radius), views)
        finally:
            env.close()
        root.mkdir(parents=True, exist_ok=True)
        tmp = root / f".{scene}.{os.getpid()}.npz"
        np.savez(tmp, **arrays)
        os.replace(tmp, root / f"{scene}.npz")
        done += 1
        if progress is not None:
            progress(done, len(scenes))
    return {"scenes": len(scenes), "written": len(todo), "views": views}




__all__ = ["check_critic_data", "collect_critic_data", "collect_views", "make_state", "make_views"]
