"""A planner for many robots at once: one loaded world model, one scorer per goal kind, a plan
session per robot. ``navwm serve`` puts it behind HTTP and WebSocket (:mod:`navwm_cli.serve.app`
adds admission, decoding and micro-batching); anything else that plans for several robots (a
simulation harness, a ROS node in-process) can use it as it is.

Everything it plans with comes from the configuration's ``planning`` section
(:class:`~navwm_cli.config.PlanningSection`): the CEM search, the commands a robot drives per plan
step, posterior means, and each goal kind's scorer. A scorer the user named (``named``) must build,
or the service does not start; a goal kind's default that cannot build (a plugin's missing
weights) leaves that kind unavailable, with the reason in :attr:`PlanService.unavailable`.

Each session gets its own copy of the scorer's episode memories and shares the prototype's networks
(:func:`~navwm_cli.scoring.base.episode_copy`), so robots never see each other's maps or visits, and
the weights load once.
"""

from __future__ import annotations

import contextlib
import threading
from dataclasses import asdict
from typing import Any

import numpy as np

from navwm_cli.config import PlanningSection
from navwm_cli.errors import NavwmError
from navwm_cli.motion import PlanningError
from navwm_cli.planning.defaults import PLANNER, cem_config
from navwm_cli.sim.robot import parse_image_size

#: The goal kinds a service plans for, one scorer each.
GOAL_KINDS = tuple(PLANNER.scorers)


class ServiceError(PlanningError):
    """The service cannot start as configured (a named scorer that does not build, no scorer at all)."""


class GoalError(PlanningError):
    """A goal (or its route) this service cannot plan for; ``field`` names the part of the request."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(message)
        self.field, self.message = field, message


class PlanService:
    """The loaded model and scorer prototypes (the objects that hold weights), and a session per robot."""

    def __init__(self, checkpoint: str = "shipped", planning: PlanningSection = PLANNER,
                 named: dict[str, str | None] | None = None, scene: str | None = None) -> None:
        from navwm_cli.planning.cem import CEM
        from navwm_cli.planning.registry import load_proposer

        self.checkpoint, self.planning, self.scene = checkpoint, planning, scene
        self.named = {k: v for k, v in (named or {}).items() if v}
        unknown = sorted(set(self.named) - set(GOAL_KINDS))
        if unknown:
            raise ServiceError(f"scorers: unknown goal kind(s) {unknown}; the kinds are {', '.join(GOAL_KINDS)}")
        self.env: Any = None
        self.model = self._load_model()
        self.proposer = load_proposer(checkpoint, self.model)  # MODEL+policy=SPEC: image goals get proposals
        self.cem_config = cem_config(planning)
        self.cem = CEM(self.cem_config)
        self.scorers: dict[str, Any] = {}
        self.specs: dict[str, str] = {}  # the spec each goal kind's scorer was built from
        self.unavailable: dict[str, str] = {}
        for kind in GOAL_KINDS:
            self._build_scorer(kind)
        if not self.scorers:
            raise ServiceError(f"no goal scorer could be built: {self.unavailable}")
        self.env_lock = threading.Lock()  # the oracle's one scene is rendered by one plan at a time

    @property
    def learned(self) -> bool:
        """Whether the model has weights (a checkpoint or exported graph, not warp, copy or the oracle)."""
        from navwm_cli.planning.registry import parse_model

        return parse_model(self.checkpoint).learned

    def _load_model(self) -> Any:
        """The model spec's model, through the registry (the oracle renders ``scene``'s final frames)."""
        from navwm_cli.planning.registry import ORACLES, load_model, parse_model

        if parse_model(self.checkpoint).kind in ORACLES:
            from navwm_cli.plugins import make_env

            self.env = make_env(self.scene)
        return load_model(self.checkpoint, env=self.env, mean=self.planning.wm_mean, final_frame_only=True)

    def _build_scorer(self, kind: str) -> None:
        """Build ``kind``'s scorer: the one the user named (which must build) or the default (which may not)."""
        from navwm_cli.planning.command import resolve_scorer

        named = self.named.get(kind)
        spec = named or self.planning.scorers[kind]
        try:
            scorer = resolve_scorer(named, kind, self.planning)
            if kind in ("image", "text"):  # load the weights now: encode a goal once
                scorer.encode_goal(np.zeros((*self.image_size, 3), np.uint8) if kind == "image" else "a door")
        except (NavwmError, OSError) as e:
            reason = str(e).splitlines()[0]
            if named:
                raise ServiceError(f"the {kind} scorer {named!r} cannot be built: {reason}") from None
            self.unavailable[kind] = reason
            return
        self.scorers[kind], self.specs[kind] = scorer, str(spec)

    @property
    def image_size(self) -> tuple[int, int]:
        """(height, width) of the model's frames (4:3 models have height != width)."""
        return parse_image_size(self.model.image_size)

    @property
    def robot(self) -> Any:
        from navwm_cli.planning.models import model_robot

        return model_robot(self.model, self.env)

    def info(self) -> dict[str, Any]:
        """What the service plans with: the model, its frames, the scorers (and why one is unavailable)."""
        from navwm_cli.planning.registry import parse_model

        h, w = self.image_size
        return {"model": self.checkpoint, "scene": self.scene, "image_size": h if h == w else f"{h}x{w}",
                "horizon": int(self.model.horizon), "dt": float(self.model.dt),
                "runtime": getattr(getattr(getattr(self.model, "world_model", None), "model", None), "runtime", "torch"),
                "scorers": dict(self.specs),
                "proposals": parse_model(self.checkpoint).propose,  # the proposing goal network, or None
                "unavailable": self.unavailable, "cem": asdict(self.cem_config),
                "execute_steps": self.planning.execute_steps,
                "wm_mean": bool(getattr(self.model, "mean", False))}

    def session(self, kind: str, goal: Any, seed: int, route: list[np.ndarray] | None = None,
                model: Any = None) -> Any:
        """A new robot session towards ``goal`` of ``kind`` (its own episode memories, the prototype's
        networks), planning through ``model`` (default: the loaded one; a server passes a batching view).
        A goal it cannot plan for raises :class:`GoalError` naming the part of the request."""
        from navwm_cli.planning.session import PlanSession
        from navwm_cli.scoring.base import ScorerError, episode_copy

        if kind not in self.scorers:
            raise GoalError("goal.kind", f"no {kind} scorer on this server "
                                         f"({self.unavailable.get(kind, 'not configured')})")
        scorer = episode_copy(self.scorers[kind])
        navigator = None
        if route:
            if kind != "image":
                raise GoalError("route", "a topological route is for image goals only")
            from navwm_cli.planning.topomap import TopoNavigator

            navigator = TopoNavigator.for_route([*route, goal], scorer)
        proposer = None
        if self.proposer is not None and kind == "image":
            proposer = self.proposer.fresh()
            if route:
                proposer.set_route([*route, goal])
        session = PlanSession(self.model if model is None else model, scorer, self.cem, None, self.robot,
                              self.planning.execute_steps, warm_start=True, navigator=navigator, seed=seed,
                              proposer=proposer)
        try:
            session.set_goal(goal)
        except ScorerError as e:  # a goal the scorer cannot read (a sentence with no word it knows)
            raise GoalError(f"goal.{kind}", str(e).splitlines()[0]) from None
        return session

    def plan(self, session: Any, rgb: np.ndarray, depth: np.ndarray | None, pose: Any,
             world_pose: np.ndarray | None = None, warm_start: np.ndarray | None = None) -> Any:
        """One plan step of ``session`` from the robot's frame, depth and odometry pose (the oracle also
        needs ``world_pose``, the robot's true pose in its scene)."""
        with self.env_lock if self.env is not None else contextlib.nullcontext():
            if self.env is not None:  # the oracle renders from the robot's true pose in its scene
                self.env.set_pose(world_pose)
            return session.plan(rgb, depth, pose, warm_start)


__all__ = ["GOAL_KINDS", "GoalError", "PlanService", "ServiceError"]
