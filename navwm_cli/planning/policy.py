"""The end-to-end policy baseline: the goal network drives by its own predicted waypoints.

``PolicyPlanner(network)`` has CEM's ``plan`` signature, so ``run_episode`` and ``navwm evaluate
navigation`` drive it like any planner (``--method policy=PATH``; no world model, no search): from
the current frame and the goal it predicts ``W`` waypoints ``waypoint_spacing`` frames apart, and
follows them with the controller NoMaD's robot deployment uses (``pd_controller``): towards the
next waypoint ``(dx, dy)`` in the robot's frame, ``v = dx / T`` and ``w = atan2(dy, dx) / T`` over
the ``T = spacing * dt`` seconds it should take, clipped to the robot's limits (a waypoint behind
or beside the robot turns it in place). Each waypoint is aimed at from where the previous commands
actually lead, so the plan's own waypoints are the integrated commands. The plan holds the last
command to the horizon; MPC executes the first few and asks again, as it does with CEM.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from navwm_cli.motion import integrate_unicycle
from navwm_cli.planning.cem import PlanResult


class PolicyPlanner:
    """Drive by the goal network's waypoints (see the module docstring)."""

    def __init__(self, network: Any, max_v: float, max_w: float, dt: float, horizon: int = 11) -> None:
        self.network, self.max_v, self.max_w, self.dt, self.horizon = network, float(max_v), float(max_w), float(dt), int(horizon)

    def commands(self, waypoints: np.ndarray) -> np.ndarray:
        """(W, 3) waypoints (x, y metres, yaw) relative to the robot -> (horizon, 2) commands (v, w)."""
        spacing = max(1, int(self.network.spacing))
        hold = spacing * self.dt
        x = y = yaw = 0.0
        out: list[tuple[float, float]] = []
        for wx, wy, _ in waypoints:
            c, s = math.cos(yaw), math.sin(yaw)
            dx, dy = c * (wx - x) + s * (wy - y), -s * (wx - x) + c * (wy - y)  # the waypoint in the robot's frame
            if dx > 1e-3:
                v, w = dx / hold, math.atan2(dy, dx) / hold
            else:  # beside or behind: turn towards it in place
                v, w = 0.0, math.copysign(self.max_w, dy) if abs(dy) > 1e-3 else 0.0
            v, w = float(np.clip(v, 0.0, self.max_v)), float(np.clip(w, -self.max_w, self.max_w))
            for _ in range(spacing):
                if len(out) == self.horizon:
                    break
                out.append((v, w))
                x, y = x + v * self.dt * math.cos(yaw), y + v * self.dt * math.sin(yaw)
                yaw += w * self.dt
        while len(out) < self.horizon:
            out.append(out[-1] if out else (0.0, 0.0))
        return np.array(out[: self.horizon], dtype=np.float64)

    def plan(self, model: Any, context: np.ndarray, goal_state: Any, scorer: Any = None,
             pose: Any = (0.0, 0.0, 0.0), warm_start: Any = None, seed: int | None = None) -> PlanResult:
        t0 = time.perf_counter()
        distance, waypoints = self.network.waypoints(np.asarray(context), goal_state)
        commands = self.commands(waypoints)
        t1 = time.perf_counter()
        return PlanResult(velocities=commands, waypoints=integrate_unicycle(commands[None], self.dt)[0], cost=distance,
                          iterations=[], rgb=np.zeros((0, 1, 1, 3), np.uint8), depth=None, model_seconds=t1 - t0,
                          seconds=time.perf_counter() - t0)
