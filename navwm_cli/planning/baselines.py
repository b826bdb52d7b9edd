"""No-model baselines: planners that need neither a world model nor a scorer.

They have :class:`~navwm_cli.planning.cem.CEM`'s ``plan`` signature, so
:func:`~navwm_cli.planning.mpc.run_episode` drives them like any planner (with ``model=None`` and
``scorer=None``, the raw goal as ``goal_state``), and evaluation compares them on the same episodes.

- :class:`StraightToPoint` (point goals): turn toward the goal point, drive straight at it at full
  speed, and (with ``MPCConfig(stop_on_collision=True)``) stop on the first contact. It knows
  where the goal is and nothing about the walls: the floor any point-goal method must beat.
- :class:`RandomWalk` (image and language goals): a seeded constant (v, w) per plan, forward
  speed in [0.3, 1] x max_v and turn rate in [-1, 1] x max_w. It ignores the goal: the
  chance level.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from navwm_cli.motion import PlanningError, integrate_unicycle
from navwm_cli.planning.cem import PlanResult
from navwm_cli.sim.env import wrap_angle


class _Baseline:
    """Common parts: the robot's limits and the plan length."""

    def __init__(self, max_v: float, max_w: float, dt: float, horizon: int = 11) -> None:
        if max_v <= 0 or max_w <= 0 or dt <= 0 or horizon < 1:
            raise PlanningError(f"baseline needs max_v, max_w, dt > 0 and horizon >= 1, got "
                                f"{max_v}, {max_w}, {dt}, {horizon}")
        self.max_v, self.max_w, self.dt, self.horizon = float(max_v), float(max_w), float(dt), int(horizon)

    def _result(self, commands: np.ndarray, t0: float) -> PlanResult:
        waypoints = integrate_unicycle(commands[None], self.dt)[0]  # (L, 3)
        return PlanResult(velocities=commands, waypoints=waypoints, cost=0.0, iterations=[],
                          rgb=np.zeros((0, 1, 1, 3), np.uint8), depth=None, seconds=time.perf_counter() - t0)


class StraightToPoint(_Baseline):
    """Point goal, no model: face the goal point, then drive at it (see the module docstring)."""

    baseline_id = "straight"
    turn_gain = 2.0  # rad/s per rad of heading error
    aligned = 0.25  # rad: drive forward once the heading error is below this

    def plan(self, model: Any, context: np.ndarray, goal_state: Any, scorer: Any = None,
             pose: Any = (0.0, 0.0, 0.0), warm_start: Any = None, seed: int | None = None) -> PlanResult:
        t0 = time.perf_counter()
        try:
            goal = np.asarray(goal_state, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            goal = np.zeros(0)
        if goal.shape != (2,):
            raise PlanningError(f"baseline 'straight' needs a goal point (x, y), got {goal_state!r}")
        x, y, yaw = (float(v) for v in np.asarray(pose, dtype=np.float64).reshape(3))
        commands = []
        for _ in range(self.horizon):  # run the controller forward on the unicycle
            error = wrap_angle(math.atan2(goal[1] - y, goal[0] - x) - yaw)
            w = float(np.clip(self.turn_gain * error, -self.max_w, self.max_w))
            remaining = math.hypot(goal[0] - x, goal[1] - y)
            v = min(self.max_v, remaining / self.dt) if abs(error) < self.aligned else 0.0
            commands.append((v, w))
            x, y, yaw = x + v * self.dt * math.cos(yaw), y + v * self.dt * math.sin(yaw), yaw + w * self.dt
        return self._result(np.array(commands), t0)


class RandomWalk(_Baseline):
    """Image or language goal, no model: a seeded random constant command per plan."""

    baseline_id = "random"

    def plan(self, model: Any, context: np.ndarray, goal_state: Any, scorer: Any = None,
             pose: Any = (0.0, 0.0, 0.0), warm_start: Any = None, seed: int | None = None) -> PlanResult:
        t0 = time.perf_counter()
        rng = np.random.default_rng(seed)
        v = self.max_v * rng.uniform(0.3, 1.0)
        w = self.max_w * rng.uniform(-1.0, 1.0)
        return self._result(np.tile([v, w], (self.horizon, 1)), t0)


#: The no-model baseline of each task.
BASELINES = {"point": StraightToPoint, "image": RandomWalk, "language": RandomWalk}
