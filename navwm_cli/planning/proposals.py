"""Policy-proposed candidates: the goal network's waypoints, ranked by the world model's imagination.

The goal-network policy (:mod:`navwm_cli.planning.policy`) and the world-model planner win on
different episodes. A :class:`PolicyProposer` turns the network's predicted waypoints for the
current frame and goal image into the CEM's parametrisation (``horizon`` x (v, w) commands, by
the policy's own controller, so the proposal is exactly what ``policy=SPEC`` would drive), and
the CEM imagines and scores it beside its other candidates (``CEM.plan(proposals=...)``): in the
first iteration next to the anchor grid (or, with random initialisation, as the mean the first
Gaussian is drawn around), and again in every later iteration, so it is kept or beaten on the
same imagination and the same scorer as everything else.

Only image goals get a proposal: the goal network reads a goal image, and has nothing to say
about a sentence or a point (``set_goal`` of another goal leaves the proposer silent).

On a long route (a topological memory) the proposal follows what the policy does there: the
proposer keeps its own navigator over the same route frames, localised by the network's distance
head (as the ``policy=SPEC`` method localises), and proposes towards that navigator's subgoal.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from navwm_cli.planning.policy import PolicyPlanner


class PolicyProposer:
    """``propose(context) -> (1, horizon, 2)`` commands towards the goal image, or None without one."""

    def __init__(self, network: Any, max_v: float, max_w: float, dt: float, horizon: int = 11) -> None:
        self.network = network
        self.policy = PolicyPlanner(network, max_v, max_w, dt, horizon)
        self.goal_state: Any = None  # the network's encoding of the goal image
        self.navigator: Any = None  # the route's navigator localised by the network's distance head

    def fresh(self) -> PolicyProposer:
        """A proposer with no goal or route yet, sharing this one's network (one per episode or session)."""
        p = self.policy
        return PolicyProposer(self.network, p.max_v, p.max_w, p.dt, p.horizon)

    def set_goal(self, goal: Any) -> bool:
        """Encode ``goal`` if it is an image (H, W, 3); any other goal gets no proposal. True when set."""
        self.navigator = None
        is_image = isinstance(goal, np.ndarray) and goal.ndim == 3 and goal.shape[-1] == 3
        self.goal_state = self.network.encode_goal(goal) if is_image else None
        return is_image

    def set_route(self, frames: Sequence[np.ndarray], every: int = 4, poses: np.ndarray | None = None) -> None:
        """A long route's frames (the goal image last): propose towards the subgoal the policy would pick."""
        from navwm_cli.planning.topomap import TopoNavigator
        from navwm_cli.scoring.distance import DistanceScorer

        self.set_goal(np.asarray(frames[-1]))
        self.navigator = TopoNavigator.for_route(frames, DistanceScorer(network=self.network), every, poses)

    def propose(self, context: np.ndarray) -> np.ndarray | None:
        """(1, horizon, 2) the policy's commands for ``context`` (Tc, H, W, 3), current frame last."""
        if self.goal_state is None:
            return None
        goal = self.goal_state
        if self.navigator is not None:
            goal = self.network.encode_goal(self.navigator.subgoal(np.asarray(context)[-1]).image)
        _, waypoints = self.network.waypoints(np.asarray(context), goal)
        return self.policy.commands(waypoints)[None]


__all__ = ["PolicyProposer"]
