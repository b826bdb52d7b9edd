"""The oracle world model: the simulator's true futures, the planner's upper bound.

Each candidate's (v, w) commands are driven from the robot's current pose with the env's own
kinematics and collision stops (exactly what ``env.step`` would do), without moving the robot,
and the camera is rendered at every pose reached.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from navwm_cli.motion import PlanningError


class OracleModel:
    """``imagine`` renders the true futures of each candidate from ``env``'s current pose.

    ``final_frame_only`` renders only the pose after the last command, so ``rgb`` and ``depth``
    come back with a frame axis of length 1 (11x fewer renders). Use it only with scorers that
    read the final frame alone; the default renders all L frames.
    """

    def __init__(self, env: Any, horizon: int = 11, final_frame_only: bool = False) -> None:
        if horizon < 1:
            raise PlanningError(f"oracle horizon must be >= 1 frames, got {horizon}")
        self.env = env
        self._horizon = int(horizon)
        self.final_frame_only = final_frame_only
        self.renders = 0  # frames rendered so far, for benchmarks

    @property
    def horizon(self) -> int:
        return self._horizon

    @property
    def context_frames(self) -> int:
        return 1

    @property
    def image_size(self) -> int | str:
        return self.env.robot.image_size

    @property
    def dt(self) -> float:
        return float(self.env.robot.dt)

    @property
    def max_v(self) -> float:
        return float(self.env.robot.max_v)

    @property
    def max_w(self) -> float:
        return float(self.env.robot.max_w)

    def simulate(self, velocities: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, L, 2) commands -> world poses (N, L, 3) reached and collisions (N, L) bool."""
        velocities = np.asarray(velocities, dtype=np.float64)
        if velocities.ndim != 3 or velocities.shape[1:] != (self.horizon, 2):
            raise PlanningError(f"oracle velocities must be (N, {self.horizon}, 2), got shape {velocities.shape}")
        env = self.env
        start = env.pose
        N, L, _ = velocities.shape
        poses = np.empty((N, L, 3))
        collided = np.zeros((N, L), dtype=bool)
        try:
            for n in range(N):
                env.set_pose(start)
                for k in range(L):
                    pose, hit = env.predict(*velocities[n, k])
                    env.set_pose(pose)
                    poses[n, k], collided[n, k] = pose, hit
        finally:
            env.set_pose(start)
        return poses, collided

    def imagine(self, context: np.ndarray, actions: np.ndarray, velocities: np.ndarray | None = None,
                seed: int = 0, context_depth: np.ndarray | None = None) -> dict[str, Any]:
        """The rendered futures; ``context``, its depth, ``actions`` and ``seed`` are not needed (the sim is exact)."""
        if velocities is None:
            raise PlanningError("the oracle model simulates (v, w) commands: pass velocities (N, L, 2)")
        poses, collided = self.simulate(velocities)  # (N, L, 3), (N, L)
        steps = [self.horizon - 1] if self.final_frame_only else list(range(self.horizon))
        N, S, (h, w) = len(poses), len(steps), self.env.robot.hw
        rgb = np.empty((N, S, h, w, 3), dtype=np.uint8)
        depth = np.empty((N, S, h, w), dtype=np.float32)
        for n in range(N):
            for j, k in enumerate(steps):
                frame = self.env.render_at(poses[n, k])
                rgb[n, j], depth[n, j] = frame.rgb, frame.depth
        self.renders += N * S
        start = self.env.pose
        c, s_ = np.cos(start[2]), np.sin(start[2])
        d = poses[..., :2] - start[:2]  # (N, L, 2) world-frame displacement
        reached = np.stack([c * d[..., 0] + s_ * d[..., 1], -s_ * d[..., 0] + c * d[..., 1],
                            poses[..., 2] - start[2]], axis=-1)  # (N, L, 3) in the current robot frame
        return {"rgb": rgb, "depth": depth, "latents": None, "poses": poses, "collided": collided,
                "steps": np.array(steps), "waypoints": reached}
