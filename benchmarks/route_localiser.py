"""Closed loop with the route memory localised by the goal network's distance head: an experiment, not an option.

    python benchmarks/route_localiser.py evaluate navigation --protocol apartments-v1 --split validation \\
        --task image --tier hard --episodes 12 --method "wm-distilled-loc=shipped,image-scorer=..." --out runs/loc

Runs ``navwm`` with its arguments as given, except that every topological route memory of the run
(``TopoNavigator.for_route``) localises the robot with the built-in ``distance`` scorer (the shipped
goal network's predicted steps, as the ``policy=`` rows and the ``+policy=`` proposer localise)
instead of the planner's own image cost. It asks whether the planner loses long image routes to the
goal network because the two aim at different subgoals (docs/notebook.md, "The goal network leads":
it does not; records ``benchmarks/results/apartments-v1-validation-image-hard-localise.jsonl.gz``).
"""

from __future__ import annotations

import sys
from typing import Any


def localise_by_distance() -> None:
    """Make every route memory built from now on localise with one ``distance`` scorer."""
    from navwm_cli.planning import topomap
    from navwm_cli.scoring.distance import DistanceScorer

    build = topomap.TopoNavigator.for_route.__func__
    distance: list[DistanceScorer] = []

    def for_route(cls: Any, frames: Any, scorer: Any, every: int = 4, poses: Any = None) -> Any:
        if not distance:
            distance.append(DistanceScorer())
        return build(cls, frames, distance[0], every, poses)

    topomap.TopoNavigator.for_route = classmethod(for_route)


if __name__ == "__main__":
    localise_by_distance()
    from navwm_cli.cli.app import main

    main(sys.argv[1:])
