"""Planning: the (v, w) action space, anchors, CEM, receding-horizon MPC, topological memory.

``CEM(CEMConfig()).plan(model, context, goal_state, scorer, pose)`` works with any
:class:`WorldModelLike` (a trained world model through :func:`load_world_model`, or the
simulator's :class:`OracleModel`) and any :class:`~navwm_cli.scoring.base.GoalScorer`.
"""

from navwm_cli.motion import (
                                        PlanningError,
                                        VelocityLimits,
                                        anchor_grid,
                                        integrate_unicycle,
                                        waypoints_to_actions,
)
from navwm_cli.planning.cem import CEM, CEMConfig, IterationRecord, PlanResult
from navwm_cli.planning.models import WorldModelAdapter, WorldModelLike, load_world_model
from navwm_cli.planning.mpc import EpisodeRecord, MPCConfig, episode_goal, odometry_pose, run_episode
from navwm_cli.planning.oracle import OracleModel

__all__ = [
    "CEM", "CEMConfig", "EpisodeRecord", "IterationRecord", "MPCConfig", "OracleModel", "PlanResult",
    "PlanningError", "VelocityLimits", "WorldModelAdapter", "WorldModelLike", "anchor_grid", "episode_goal",
    "integrate_unicycle", "load_world_model", "odometry_pose", "run_episode", "waypoints_to_actions",
]
