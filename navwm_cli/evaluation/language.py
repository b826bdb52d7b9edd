"""Does a text-image encoder pick the right object where the planner uses it?

For every piece of furniture of an apartment, :func:`goal_views` finds a *goal view*: a pose
0.5-1.2 m from it, facing it, from which it is near and covers at least ``GOAL_SHARE`` of the
frame (what a language episode's final view looks like). An instruction naming one object is
then compared with the goal views of all the apartment's objects: top-1 is right when its own
object's view is the most similar (chance: one over the number of objects). The views are the
rendered frames and, with a world model, the frames it imagines at the end of a straight drive
of 0.6-1.2 m to that pose (posterior mean and one-step sample), which is what CEM scores.

Reported per view source: top-1 over every object with the training templates' instructions,
top-1 over objects whose (colour, class) pair no training sentence names (``HELD_OUT_PAIRS``),
and top-1 with paraphrased instructions in words never trained on.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass
from typing import Any

import numpy as np

from navwm_cli.sim.captions import (
    GOAL_TEMPLATES,
    HELD_OUT_PAIRS,
    PARAPHRASE_TEMPLATES,
    Views,
    facing_pose,
    goal_query,
    instruction,
    view_objects,
)
from navwm_cli.sim.robot import RobotConfig


@dataclass
class GoalViews:
    """One goal view per reachable object of a scene (objects with no such view are left out)."""

    scene: str
    objects: list[int]  # indices into spec.objects
    names: list[tuple[str, str, str]]  # (colour, class, room) per object
    frames: dict[str, np.ndarray]  # source -> (K, H, W, 3) uint8


def goal_views(scene: str, model: Any = None, seed: int = 0, image_size: Any = RobotConfig.image_size) -> GoalViews:
    """Rendered goal views of ``scene`` (and, with ``model``, its imagined ones: "mean", "sample")."""
    from navwm_cli.plugins import make_env

    env = make_env(scene, image_size=image_size)
    rng = np.random.default_rng(seed)
    try:
        kept, names, poses, starts = [], [], [], []
        for k, obj in enumerate(env.spec.objects):
            q = goal_query(obj.colour, obj.cls)
            for _ in range(200):
                angle = rng.uniform(-math.pi, math.pi)
                d = rng.uniform(0.5, 1.2) + max(obj.half_xy)
                xy = np.asarray(obj.center[:2]) + d * np.array([math.cos(angle), math.sin(angle)])
                if not env.is_pose_free(xy, margin=0.05):
                    continue
                yaw = math.atan2(obj.center[1] - xy[1], obj.center[0] - xy[0])
                pose = np.array([xy[0], xy[1], yaw])
                back = rng.uniform(0.6, 1.2)
                start = np.array([*(xy - back * np.array([math.cos(yaw), math.sin(yaw)])), yaw])
                if model is not None and not all(env.is_pose_free(start[:2] + f * (xy - start[:2]), margin=0.02)
                                                 for f in np.linspace(0, 1, 6)):
                    continue
                obs = env.render_at(pose)
                view = view_objects(env.spec, env.render_labels_at(pose), obs.depth)
                if view and view[0].index == k and q.holds(view):  # it is the largest thing in view
                    kept.append(k)
                    names.append((obj.colour, obj.cls, obj.room))
                    poses.append(pose)
                    starts.append(start)
                    break
        frames = {"render": np.stack([env.render_at(p).rgb for p in poses])}
        if model is not None:
            for source in ("mean", "sample"):
                model.mean = source == "mean"
                frames[source] = imagine_straight(model, env, starts, poses, seed)
        return GoalViews(scene, kept, names, frames)
    finally:
        env.close()


def top1(encoder: Any, views: GoalViews, templates: tuple[str, ...], only_held_out: bool = False,
         source: str = "render", seed: int = 0) -> tuple[int, int]:
    """(right, asked): instructions whose own object's view is the most similar of the scene's."""
    rng = np.random.default_rng(seed)
    image = encoder.images(views.frames[source])  # (K, D)
    asked = [i for i, (c, k, _) in enumerate(views.names) if not only_held_out or (c, k) in HELD_OUT_PAIRS]
    if len(views.objects) < 2 or not asked:
        return 0, 0
    sentences = [instruction(templates[int(rng.integers(len(templates)))], *views.names[i]) for i in asked]
    sims = encoder.texts(sentences) @ image.T  # (A, K)
    return int(sum(int(np.argmax(sims[a])) == i for a, i in enumerate(asked))), len(asked)


def retrieval_table(encoder: Any, scenes_views: list[GoalViews], seed: int = 0) -> dict[str, Any]:
    """Top-1 per view source and test (all / held-out pairs / paraphrases), summed over scenes, with chance."""
    sources = sorted({s for v in scenes_views for s in v.frames}, key=["render", "mean", "sample"].index)
    table: dict[str, Any] = {"scenes": [v.scene for v in scenes_views],
                             "objects": sum(len(v.objects) for v in scenes_views),
                             "chance": float(np.mean([1 / len(v.objects) for v in scenes_views if v.objects])),
                             "sources": {}}
    for source in sources:
        row = {}
        for test, templates, held in (("all", GOAL_TEMPLATES, False), ("held_out_pairs", GOAL_TEMPLATES, True),
                                      ("paraphrase", PARAPHRASE_TEMPLATES, False)):
            right = asked = 0
            for v in scenes_views:
                r, a = top1(encoder, v, templates, held, source, seed)
                right, asked = right + r, asked + a
            row[test] = {"right": right, "asked": asked, "top1": right / asked if asked else float("nan")}
        table["sources"][source] = row
    return table


def probe(scenes_views: list[GoalViews]) -> Any:
    """A training probe: top-1 of the EMA model on rendered goal views (all instructions)."""
    def run(model: Any) -> dict[str, float]:
        from navwm_cli.world.textimage import TextImageEncoder

        encoder = TextImageEncoder(model)
        was = model.training
        right = asked = 0
        for v in scenes_views:
            r, a = top1(encoder, v, GOAL_TEMPLATES)
            right, asked = right + r, asked + a
        model.train(was)
        return {"probe_top1": right / max(1, asked)}
    return run


def imagine_straight(model: Any, env: Any, starts: list[np.ndarray], ends: list[np.ndarray], seed: int,
                     batch: int = 16) -> np.ndarray:
    """(K, H, W, 3) uint8: what ``model`` (a planner-facing world model; its ``mean`` as set) imagines
    at the end of driving straight from each start pose to its end pose at constant speed."""
    from navwm_cli.motion import integrate_unicycle, waypoints_to_actions

    L, dt = int(model.horizon), float(model.dt)
    out = []
    for i in range(0, len(starts), batch):
        chunk = range(i, min(len(starts), i + batch))
        obs = [env.render_at(starts[j]) for j in chunk]
        v = np.array([[np.linalg.norm(ends[j][:2] - starts[j][:2]) / (L * dt), 0.0] for j in chunk])
        velocities = np.repeat(v[:, None, :], L, axis=1)  # (B, L, 2)
        actions = waypoints_to_actions(integrate_unicycle(velocities, dt))  # (B, L, 4)
        frames = model.imagine(np.stack([o.rgb for o in obs])[:, None], actions, velocities, seed=seed * 1009 + i,
                               context_depth=np.stack([o.depth for o in obs])[:, None])["rgb"][:, -1]  # (B, H, W, 3)
        out.append(np.asarray(frames, dtype=np.uint8))
    return np.concatenate(out)


def imagined_views(scene: str, n: int, seed: int, model: Any, sources: tuple[str, ...] = ("mean", "sample")) -> Views:
    """``n`` frames per source that ``model`` imagines at the end of a straight drive of 0.4-1.3 m
    towards a view, each labelled with what the true view there shows (training data of the encoder)."""
    from navwm_cli.plugins import make_env

    env = make_env(scene, image_size=int(model.image_size))
    reach = float(model.max_v) * int(model.horizon) * float(model.dt)
    try:
        rng = np.random.default_rng([seed, zlib.crc32(scene.encode()), 7])
        starts, ends = [], []
        while len(ends) < n:
            end = facing_pose(env, rng, near=(0.3, 2.0))
            if end is None:
                continue
            back = rng.uniform(0.4, min(1.3, reach))
            heading = np.array([math.cos(end[2]), math.sin(end[2])])
            start = np.array([*(end[:2] - back * heading), end[2]])
            if all(env.is_pose_free(start[:2] + f * back * heading, margin=0.02) for f in np.linspace(0, 1, 6)):
                starts.append(start)
                ends.append(end)
        objects = [view_objects(env.spec, env.render_labels_at(e), env.render_at(e).depth) for e in ends]
        out = []
        for source in sources:
            model.mean = source == "mean"
            out.append(Views(imagine_straight(model, env, starts, ends, seed), objects, [scene] * n, [source] * n,
                             np.stack(ends)))
        return Views.concat(out)
    finally:
        env.close()
