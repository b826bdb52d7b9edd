"""The embedded simulator: procedural MuJoCo apartments, a unicycle robot, experts, tasks.

Names are imported lazily, so ``import navwm_cli.sim`` needs neither MuJoCo nor a GL
context; the GL backend is chosen when the first ``NavEnv`` is made.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "ensure_gl_backend": "gl",
    "ApartmentSpec": "scene", "Room": "scene", "Wall": "scene", "Door": "scene",
    "SceneObject": "scene", "PALETTE": "scene", "generate_apartment": "scene",
    "parse_scene_name": "scene", "to_mjcf": "mjcf",
    "OccupancyGrid": "occupancy",
    "RobotConfig": "env", "NavEnv": "env", "Observation": "env", "make_env": "env",
    "astar": "expert", "smooth_path": "expert", "geodesic_distance": "expert",
    "plan_path": "expert", "path_length": "expert", "ExpertDriver": "expert",
    "Rollout": "expert", "rollout_expert": "expert",
    "Episode": "tasks", "make_episodes": "tasks", "save_episodes": "tasks",
    "load_episodes": "tasks", "render_goal_images": "tasks", "goal_distance": "tasks",
    "to_start_frame": "tasks",
    "render_topdown": "topdown",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    """Import ``name`` from its submodule on first use."""
    if name not in _EXPORTS:
        raise AttributeError(f"module 'navwm_cli.sim' has no attribute {name!r}")
    module = importlib.import_module(f"navwm_cli.sim.{_EXPORTS[name]}")
    return getattr(module, name)


def __dir__() -> list[str]:
    return __all__
