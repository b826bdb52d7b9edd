"""Navigation metrics: success, SPL, and the per-method summary of episode records.

SPL follows Habitat (Anderson et al. 2018, "On Evaluation of Embodied Navigation Agents"):
``S * l / max(p, l)`` with S the episode's success (0 or 1), l the geodesic shortest-path length
from start to goal and p the length of the path the robot actually drove. The mean over
episodes is the reported SPL.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

#: Record fields averaged by :func:`summarize`, and the names they are reported under.
SUMMARY_FIELDS = {"success": "success_rate", "spl": "spl", "collisions": "collisions",
                  "path_length": "path_length", "steps": "steps", "seconds_per_plan": "seconds_per_plan"}


def spl(success: bool | float, geodesic: float, path: float) -> float:
    """Success weighted by path length for one episode: ``S * l / max(p, l)``."""
    if geodesic < 0 or path < 0:
        raise ValueError(f"SPL needs non-negative lengths, got geodesic {geodesic} and path {path}")
    if not success:
        return 0.0
    if geodesic == 0:  # started on the goal: any success is perfect
        return 1.0
    return float(geodesic / max(path, geodesic))


def summarize(records: Iterable[Mapping[str, Any]]) -> dict[str, float]:
    """Means of :data:`SUMMARY_FIELDS` over ``records`` (dicts), plus ``episodes``.

    ``seconds_per_plan`` averages only episodes that planned at all (a start on the goal plans
    nothing and would drag the mean toward 0).
    """
    records = list(records)
    out: dict[str, float] = {"episodes": float(len(records))}
    for key, name in SUMMARY_FIELDS.items():
        values = [float(r[key]) for r in records if key != "seconds_per_plan" or r.get("plan_steps", 1) > 0]
        out[name] = float(np.mean(values)) if values else float("nan")
    return out
