"""One robot's planning state between frames: what a plan step needs besides the new frame.

A :class:`PlanSession` holds the goal (encoded once), the scorer's episode memories (its
``reset`` / ``observe`` hooks: revisits, the point scorer's occupancy memory), the warm start
(the previous plan's unexecuted tail), the topological navigator of a long image-goal route, the
last ``Tc`` observed frames, the last plan and the plan counter that seeds each plan: what the
next plan needs, never a history, so a session that plans all day holds the same memory as one
that planned once (``tests/test_serve.py`` counts its bytes). The closed-loop evaluation
(:func:`~navwm_cli.planning.mpc.run_episode`) and ``navwm serve`` drive the same class, so an
episode driven through the server plans exactly as the in-process evaluation does.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from navwm_cli.config import PlanningSection
from navwm_cli.planning.cem import PlanResult
from navwm_cli.scoring.base import feel_scorer, observe_scorer, reset_scorer
from navwm_cli.scoring.memory import felt_obstacles
from navwm_cli.sim.robot import RobotConfig


class PlanSession:
    """Plan step after plan step for one robot: ``plan(rgb, depth, odometry pose) -> PlanResult``.

    ``planner`` is a :class:`~navwm_cli.planning.cem.CEM` or anything with its ``plan`` signature;
    ``model`` None is a no-model baseline (it gets the raw goal); ``robot`` is the RobotConfig the
    scorer's ``observe`` hook is given (camera field of view, radius). Plan ``i`` of the session uses
    seed ``seed * 100003 + i``; the warm start is the previous plan shifted by ``execute_steps``.
    Before each plan the scorer ``feel``s where an obstacle stopped the robot: where it ended short
    of the last plan's ``execute_steps``-th waypoint (:func:`~navwm_cli.scoring.memory.felt_obstacles`).
    The scorer is reset when the session starts; ``goal_state`` is an encoded goal, or None and
    then :meth:`set_goal` (encoding after the reset, as a scorer with episode memory expects).
    ``proposer`` (a :class:`~navwm_cli.planning.proposals.PolicyProposer`, CEM planners only) is given
    the raw goal too, and its proposal for the current frame joins every plan's candidates.
    """

    def __init__(self, model: Any, scorer: Any, planner: Any, goal_state: Any, robot: Any,
                 execute_steps: int = PlanningSection.execute_steps,
                 warm_start: bool = True, navigator: Any = None, seed: int = 0, proposer: Any = None) -> None:
        self.model, self.scorer, self.planner, self.robot = model, scorer, planner, robot
        self.goal_state = goal_state
        self.execute_steps, self.warm_start = int(execute_steps), bool(warm_start)
        self.navigator = navigator
        self.proposer = proposer
        self.seed = int(seed)
        self.context_frames = 1 if model is None else int(model.context_frames)
        self.last_plan: PlanResult | None = None  # the warm start's source
        self.last_pose: np.ndarray | None = None  # the odometry pose it was made at
        self.plan_count = 0  # plans made so far; seeds the next one
        self.history: list[np.ndarray] = []  # observed frames, newest last (at most Tc)
        self.depths: list[np.ndarray | None] = []
        if scorer is not None:
            reset_scorer(scorer)

    def set_goal(self, goal: Any) -> None:
        """Encode a raw goal (image, point, sentence) with the scorer (a baseline keeps it raw)."""
        self.goal_state = goal if self.scorer is None else self.scorer.encode_goal(goal)
        if self.proposer is not None and self.proposer.navigator is None:  # a route's proposer has its goal
            self.proposer.set_goal(goal)

    def add_frame(self, rgb: np.ndarray, depth: np.ndarray | None) -> None:
        """A frame observed between plans (kept as context for models with Tc > 1)."""
        self.history = [*self.history[-(self.context_frames - 1):], rgb] if self.context_frames > 1 else [rgb]
        self.depths = [*self.depths[-(self.context_frames - 1):], depth] if self.context_frames > 1 else [depth]

    def plan(self, rgb: np.ndarray | None, depth: np.ndarray | None, pose: np.ndarray,
             warm_start: np.ndarray | None = None) -> PlanResult:
        """Plan from the current frame (None: the last one added) at odometry ``pose`` (x, y, yaw).

        ``warm_start`` (L, 2) commands replace the previous plan's tail as the CEM's seed."""
        if rgb is not None:
            self.add_frame(rgb, depth)
        current, current_depth = self.history[-1], self.depths[-1]
        warm = warm_start
        if warm is None and self.warm_start and self.last_plan is not None:
            warm = self.last_plan.shifted(self.execute_steps)
        if self.scorer is not None:
            if self.last_plan is not None and self.last_pose is not None:
                feel_scorer(self.scorer, felt_obstacles(self.last_pose, self.last_plan.waypoints, self.execute_steps,
                                                        pose, float(getattr(self.robot, "radius", RobotConfig.radius))))
            observe_scorer(self.scorer, current, current_depth, pose, self.robot)
        goal_state = self.goal_state
        if self.navigator is not None:
            goal_state = self.scorer.encode_goal(self.navigator.subgoal(current).image)
        extra: dict[str, Any] = {}
        if self.model is not None and all(d is not None for d in self.depths):
            extra["context_depth"] = np.stack(self.depths)
        if self.proposer is not None and (proposals := self.proposer.propose(np.stack(self.history))) is not None:
            extra["proposals"] = proposals
        plan = self.planner.plan(self.model, np.stack(self.history), goal_state, self.scorer, pose=pose,
                                 warm_start=warm, seed=self.seed * 100003 + self.plan_count, **extra)
        self.last_plan, self.last_pose, self.plan_count = plan, np.asarray(pose, dtype=np.float64), self.plan_count + 1
        return plan
