"""The robot's side of ``navwm serve``, in the simulator: frame in, command out.

:func:`drive_episode` is the loop a robot runs against the server: render the camera, send the
frame and the odometry pose, drive the first ``execute_steps`` commands of the plan that comes
back (one per control period, 1 / fps s), repeat until the goal is reached or the step budget is
spent. It ends on the same rule as :func:`~navwm_cli.planning.mpc.run_episode`, so the same
episode with the same seed gives the same trajectory in process and through the server.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from navwm_cli.config import PlanningSection
from navwm_cli.planning.mpc import Drive, episode_goal, odometry_pose
from navwm_cli.sim.tasks import Episode, goal_distance


def episode_goal_message(env: Any, episode: Episode) -> dict[str, Any]:
    """The episode's goal as the server expects it (image, odometry point, or sentence)."""
    from navwm_cli.serve.client import image_goal, point_goal, text_goal

    goal = episode_goal(env, episode)
    if episode.task == "image":
        return image_goal(goal)
    if episode.task == "point":
        return point_goal(*goal)
    return text_goal(goal)


def drive_episode(client: Any, env: Any, episode: Episode, seed: int = 0,
                  execute_steps: int = PlanningSection.execute_steps, max_steps: int = PlanningSection.max_steps, realtime: bool = False, send_world_pose: bool = False) -> dict[str, Any]:
    """Drive ``episode`` in ``env`` through a server session; returns the outcome and the trajectory.

    The robot's side is :class:`~navwm_cli.planning.mpc.Drive`, as in the in-process evaluation;
    only the plans come from the server. ``realtime`` paces the commands at the robot's control
    rate (4 Hz), as a real robot would; planning time then adds to each step as it does on a
    robot that waits for its plan.
    """
    env.set_pose(episode.start_pose)
    env.reset_collisions()
    start = np.asarray(episode.start_pose, dtype=np.float64)
    latencies: list[float] = []
    with client.session(episode_goal_message(env, episode), seed=seed) as robot:
        drive = Drive(env, episode, 1, on_frame=lambda rgb, depth: None)  # the server keeps the context
        success, stopped = drive.at_goal(), False
        while not success and not stopped and drive.steps < max_steps:
            t0 = time.perf_counter()
            reply = robot.step(drive.observation.rgb, odometry_pose(start, env.pose), drive.observation.depth,
                               world_pose=env.pose if send_world_pose else None)
            latencies.append(time.perf_counter() - t0)
            stopped = bool(reply["stop"])
            budget = min(execute_steps, max_steps - drive.steps)
            success, _ = drive.execute(reply["commands"][:budget], stop_on_collision=False,
                                       pace_s=env.robot.dt if realtime else 0.0)
            if not success:
                drive.observe()
    return {"episode_id": episode.episode_id, "success": bool(success), "steps": drive.steps,
            "plan_steps": len(latencies), "collisions": int(env.collisions),
            "final_distance": float(goal_distance(episode, env.pose[:2], env.spec)),
            "latency_s": latencies, "trajectory": np.stack(drive.trajectory)}
