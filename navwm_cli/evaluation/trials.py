"""Fixed, seeded trial sets for closed-loop planning benchmarks (``benchmarks/plan_trials.py``).

- :func:`image_trials`: image goals 1.6-2.4 m away along the shortest path, posed as on a
  recorded traversal (:func:`~navwm_cli.sim.tasks.align_to_path`);
- :func:`corner_trials`: point goals 2-3.5 m away, hidden behind a corner from the start (the
  case where a straight-line cost presses the robot against a wall).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from navwm_cli.errors import SimError
from navwm_cli.sim.expert import line_of_sight, plan_path, planning_grid
from navwm_cli.sim.tasks import Episode, align_to_path, make_episodes


def image_trials(spec: Any, n: int, seed: int) -> list[Episode]:
    """``n`` image goals 1.6-2.4 m away along the shortest path in apartment ``spec``."""
    return align_to_path(spec, make_episodes(spec, "image", n, seed, min_geodesic=1.6, max_geodesic=2.4), seed)


def detour(path: np.ndarray) -> float:
    """How far (m) a path (M, 2) strays from the straight segment between its ends."""
    a, b = path[0], path[-1]
    d = (b - a) / max(np.linalg.norm(b - a), 1e-9)
    rel = path - a
    return float(np.max(np.abs(rel[:, 0] * d[1] - rel[:, 1] * d[0])))


def corner_trials(spec: Any, n: int, seed: int) -> list[Episode]:
    """``n`` point goals 2-3.5 m away along the shortest path, hidden behind a corner from the start.

    Behind a corner: no line of sight start -> goal on the inflated grid, geodesic >= 1.15 x the
    straight-line distance, and the shortest path bends round a corner within 1.2 m of the straight
    line (a goal across a wall with the door far away is a search problem, not a corner).
    """
    grid = planning_grid(spec)
    picked: list[Episode] = []
    for ep in make_episodes(spec, "point", 40 * n, seed, min_geodesic=2.0, max_geodesic=3.5):
        straight = float(np.hypot(*(np.subtract(ep.goal_pose[:2], ep.start_pose[:2]))))
        path = plan_path(spec, ep.start_pose[:2], ep.goal_pose[:2])
        if (ep.geodesic_distance >= 1.15 * straight and detour(path) <= 1.2
                and not line_of_sight(grid, ep.start_pose[:2], ep.goal_pose[:2])):
            picked.append(ep)
        if len(picked) == n:
            return picked
    raise SimError(f"only {len(picked)} corner trials found in {spec.name} (asked for {n}); ask for fewer")
