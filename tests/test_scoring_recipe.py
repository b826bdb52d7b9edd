"""The weight-free image recipe's costs, pinned bit for bit.

``tests/fixtures/weight_free_recipe_costs.json`` holds the costs that the weight-free image
recipe gave on the scenario below when navwm's scorers still took their options as strings
(navwm of 2026-12-16, where the recipe was written ``latent-l2:pool=8,obstacle_weight=0.4,revisit=0.05,
avoid_seen=1``), as float hex. Its spec ``latent-l2:pool=8 + 0.4*clearance + 0.05*revisit +
avoid-seen`` (the image recipe of the protocol ``apartments-v1``, and the default image scorer
until the default read ``clearance:depth=map``) must give exactly those numbers: the planner's
choices, and so every closed-loop record of the protocol's recipe, follow.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from navwm_cli.scoring.base import Imagination
from navwm_cli.sim.robot import RobotConfig

FIXTURE = Path(__file__).parent / "fixtures" / "weight_free_recipe_costs.json"
SPEC = "latent-l2:pool=8 + 0.4*clearance + 0.05*revisit + avoid-seen"


def recipe_costs(scorer) -> list[list[float]]:
    """Costs of 12 candidates after each of 4 real-frame observations (synthetic, deterministic frames)."""
    rng = np.random.default_rng(13)
    robot = RobotConfig()
    goal = rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)
    state = scorer.encode_goal(goal)
    scorer.reset()
    out = []
    for step in range(4):
        pose = np.array([0.3 * step, 0.1 * step, 0.2 * step])
        rgb = rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)
        depth = rng.uniform(0.4, 3.0, (64, 64))  # obstacles scattered 0.4-3 m ahead
        scorer.observe(rgb, depth, pose, robot)
        n, length = 12, 4
        frames = rng.integers(0, 256, (n, length, 64, 64, 3), dtype=np.uint8)
        frames[0] = goal  # one candidate sees the goal
        steps = rng.uniform(-0.1, 0.45, (n, length, 2)).cumsum(axis=1)
        waypoints = np.concatenate([steps, rng.uniform(-1, 1, (n, length, 1))], axis=2)
        im = Imagination(frames, waypoints, pose, depth=rng.uniform(0.1, 3.0, (n, length, 64, 64)))
        out.append(np.asarray(scorer.score(im, state), dtype=np.float64).tolist())
    return out


def _hex(rows: list[list[float]]) -> list[list[str]]:
    return [[float(v).hex() for v in row] for row in rows]


def test_the_weight_free_recipe_gives_the_pinned_costs_bit_for_bit():
    from navwm_cli.evaluation.protocol import APARTMENTS_V1
    from navwm_cli.planning.command import resolve_scorer

    pinned = json.loads(FIXTURE.read_text())["costs"]
    assert json.loads(FIXTURE.read_text())["spec"] == SPEC == APARTMENTS_V1.scorers["image"]
    assert _hex(recipe_costs(resolve_scorer(SPEC, "image"))) == pinned
    assert len({v for row in pinned for v in row}) == 48  # the scenario exercises every term (no ties)
