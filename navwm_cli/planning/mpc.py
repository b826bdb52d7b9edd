"""Receding-horizon execution in the simulator: observe, plan, drive the first k commands, repeat.

The episode ends as soon as the robot satisfies the episode's success rule
(``sim.tasks.goal_distance <= success_radius``) or its step budget runs out. Point goals and
``Imagination.pose`` live in the odometry frame: the robot's start pose is the origin, x forward,
y left (odometry here is exact: the world pose expressed in the start frame).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from navwm_cli.config import PlanningSection
from navwm_cli.metrics.navigation import spl as spl_of
from navwm_cli.motion import PlanningError
from navwm_cli.planning.cem import PlanResult
from navwm_cli.planning.models import WorldModelLike
from navwm_cli.planning.session import PlanSession
from navwm_cli.scoring.base import GoalScorer
from navwm_cli.sim.env import wrap_angle
from navwm_cli.sim.robot import image_size_text, parse_image_size
from navwm_cli.sim.tasks import Episode, goal_distance

#: ``on_plan(plan, observed_frame)``: called after each plan step, e.g. to record a GIF.
PlanHook = Callable[[PlanResult, np.ndarray], None]


@dataclass
class MPCConfig:
    """How plans are executed."""

    execute_steps: int = PlanningSection.execute_steps  # k, commands driven from each plan before re-planning
    max_steps: int = PlanningSection.max_steps  # step budget, in control steps (1 / fps s each)
    warm_start: bool = True  # seed each plan with the previous plan's unexecuted tail
    stop_on_collision: bool = False  # end the episode (unsuccessfully) at the first contact

    def __post_init__(self) -> None:
        if self.execute_steps < 1 or self.max_steps < 1:
            raise PlanningError(f"mpc.execute_steps and mpc.max_steps must be >= 1, "
                                f"got {self.execute_steps} and {self.max_steps}")


@dataclass
class EpisodeRecord:
    """One episode's outcome (the trajectory travels separately)."""

    episode_id: str
    task: str
    success: bool
    steps: int  # control steps driven
    plan_steps: int  # plans made
    collisions: int  # steps that ended against an obstacle
    path_length: float  # metres driven
    geodesic_distance: float  # shortest-path length start -> goal, metres
    spl: float  # success * geodesic / max(path, geodesic)
    final_distance: float  # goal_distance at the end, metres
    seconds_per_plan: float  # mean wall time of one plan step
    model_seconds_per_plan: float  # mean time inside the world model per plan step

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def odometry_pose(start_pose: Any, pose: Any) -> np.ndarray:
    """World ``pose`` (x, y, yaw) in the frame of ``start_pose``: x forward, y left."""
    x0, y0, yaw0 = (float(v) for v in np.asarray(start_pose)[:3])
    x, y, yaw = (float(v) for v in np.asarray(pose)[:3])
    c, s = math.cos(yaw0), math.sin(yaw0)
    dx, dy = x - x0, y - y0
    return np.array([c * dx + s * dy, -s * dx + c * dy, wrap_angle(yaw - yaw0)])


def episode_goal(env: Any, episode: Episode) -> Any:
    """The raw goal a scorer encodes: the frame at the goal pose, the odometry-frame point, or the sentence."""
    if episode.task == "image":
        return env.render_at(episode.goal_pose).rgb
    if episode.task == "point":
        return np.asarray(episode.goal_point, dtype=np.float64)
    return episode.instruction


def context_frames(env: Any, episode: Episode, model: WorldModelLike | None) -> int:
    """How many observed frames the planner gets (the model's context; 1 without a model), once
    ``env`` is checked to be ``episode``'s scene, rendering the model's frame size at its frame rate."""
    if env.spec.name != episode.scene:
        raise PlanningError(f"episode {episode.episode_id} is in {episode.scene}, but the env is {env.spec.name}")
    if model is None:
        return 1
    if parse_image_size(env.robot.image_size) != parse_image_size(model.image_size):
        raise PlanningError(f"the env renders {image_size_text(env.robot.image_size)} frames but the model wants "
                            f"{image_size_text(model.image_size)}; make the env with image_size={model.image_size}")
    if abs(float(model.dt) - float(env.robot.dt)) > 1e-9:
        raise PlanningError(f"the model's frames are {model.dt} s apart but the env steps {env.robot.dt} s; "
                            "one planned command must last one env step")
    return int(model.context_frames)


class Drive:
    """The robot's side of an episode: the path it has driven, the control steps it has taken, and
    its camera (each rendered frame goes to ``on_frame(rgb, depth)``: the plan session's context)."""

    def __init__(self, env: Any, episode: Episode, tc: int, on_frame: Callable[[Any, Any], None]) -> None:
        self.env, self.episode, self.tc, self.on_frame = env, episode, tc, on_frame
        self.trajectory = [env.pose]  # world poses
        self.path = 0.0  # metres driven
        self.steps = 0
        self.observe()

    def at_goal(self) -> bool:
        return goal_distance(self.episode, self.env.pose[:2], self.env.spec) <= self.episode.success_radius

    def observe(self) -> None:
        """Render the current frame and hand it to the planner's context."""
        self.observation = self.env.render()
        self.on_frame(self.observation.rgb, self.observation.depth)

    def execute(self, velocities: Any, stop_on_collision: bool, pace_s: float = 0.0) -> tuple[bool, bool]:
        """Drive the commands (v, w) one env step each, observing after each when the context is
        several frames; returns (reached the goal, stopped by a collision), ending at either.
        ``pace_s`` > 0 holds each command that long in wall time, as a robot's control loop does."""
        for v, w in velocities:
            tick = time.perf_counter()
            before = self.env.collisions
            self.env.step(float(v), float(w))
            self.steps += 1
            pose = self.env.pose
            self.path += float(np.hypot(*(pose[:2] - self.trajectory[-1][:2])))
            self.trajectory.append(pose)
            if self.tc > 1:
                self.observe()
            if self.at_goal():
                return True, False
            if stop_on_collision and self.env.collisions > before:
                return False, True
            if pace_s > 0:
                time.sleep(max(0.0, pace_s - (time.perf_counter() - tick)))
        return False, False


def episode_record(episode: Episode, env: Any, drive: Drive, times: PlanTimes, success: bool) -> EpisodeRecord:
    """The outcome of a driven episode, SPL included (``metrics.navigation.spl``)."""
    geodesic = float(episode.geodesic_distance)
    return EpisodeRecord(
        episode_id=episode.episode_id, task=episode.task, success=bool(success), steps=drive.steps,
        plan_steps=times.count, collisions=int(env.collisions), path_length=drive.path, geodesic_distance=geodesic,
        spl=spl_of(success, geodesic, drive.path),
        final_distance=goal_distance(episode, env.pose[:2], env.spec),
        seconds_per_plan=times.seconds / times.count if times.count else 0.0,
        model_seconds_per_plan=times.model_seconds / times.count if times.count else 0.0,
    )


@dataclass
class PlanTimes:
    """What an episode's record needs of its plans: how many, and their summed seconds."""

    count: int = 0
    seconds: float = 0.0
    model_seconds: float = 0.0

    def add(self, plan: PlanResult) -> None:
        self.count += 1
        self.seconds += float(plan.seconds)
        self.model_seconds += float(plan.model_seconds)


def run_episode(env: Any, episode: Episode, model: WorldModelLike | None, scorer: GoalScorer | None, cem: Any,
                config: MPCConfig | None = None, goal_state: Any = None, seed: int = 0,
                progress: Callable[[int, int, float], None] | None = None, navigator: Any = None,
                on_plan: PlanHook | None = None, proposer: Any = None) -> tuple[EpisodeRecord, np.ndarray]:
    """Drive ``episode`` to its end; returns the record and the world trajectory (K + 1, 3).

    ``cem`` is the planner: a :class:`CEM`, or anything with its ``plan(model, context, goal_state,
    scorer, pose=, warm_start=, seed=) -> PlanResult`` (the no-model baselines of
    :mod:`navwm_cli.planning.baselines` take ``model=None`` and ``scorer=None`` and get the raw goal).
    ``goal_state`` defaults to ``scorer.encode_goal(episode_goal(env, episode))``; plan ``i`` uses
    seed ``seed * 100003 + i``. The scorer is ``reset()`` first and ``observe``s the real frame (RGB,
    depth, odometry pose) before every plan. With a ``navigator`` (a :class:`~navwm_cli.planning.topomap.TopoNavigator`)
    every plan aims at the subgoal image it picks for the current frame instead. A ``proposer``
    (:mod:`navwm_cli.planning.proposals`) adds its candidates to every plan. A plan with no
    commands is a stop: the episode ends there. ``progress(plan_step, steps, goal_distance)`` and
    ``on_plan(plan, frame)`` are called after each plan.
    """
    config = config or MPCConfig()
    tc = context_frames(env, episode, model)
    env.set_pose(episode.start_pose)
    env.reset_collisions()
    session = PlanSession(model, scorer, cem, goal_state, env.robot, config.execute_steps, config.warm_start,
                          navigator, seed, proposer)  # resets the scorer
    if goal_state is None:
        session.set_goal(episode_goal(env, episode))
    start = np.asarray(episode.start_pose, dtype=np.float64)
    drive = Drive(env, episode, tc, on_frame=session.add_frame)  # renders the first frame into the session
    times = PlanTimes()  # the record's plan statistics; the plans themselves are not kept
    success, stopped = drive.at_goal(), False
    while not success and not stopped and drive.steps < config.max_steps:
        plan = session.plan(None, None, odometry_pose(start, env.pose))
        times.add(plan)
        budget = min(config.execute_steps, config.max_steps - drive.steps)
        success, hit = drive.execute(plan.velocities[:budget], config.stop_on_collision)
        stopped = len(plan.velocities) == 0 or hit
        if tc == 1 and not success:
            drive.observe()
        if on_plan is not None:
            on_plan(plan, session.history[-1])
        if progress is not None:
            progress(times.count, drive.steps, goal_distance(episode, env.pose[:2], env.spec))
    return episode_record(episode, env, drive, times, success), np.stack(drive.trajectory)
