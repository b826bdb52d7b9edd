"""The benchmark trial sets (``navwm_cli.evaluation.trials``) on a real apartment."""

from __future__ import annotations

import numpy as np
import pytest

from navwm_cli.evaluation.trials import corner_trials, detour, image_trials
from navwm_cli.sim.expert import line_of_sight, planning_grid
from navwm_cli.sim.scene import generate_apartment


def test_detour_measures_how_far_a_path_strays_from_the_straight_line():
    assert detour(np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])) == 0.0
    assert abs(detour(np.array([[0.0, 0.0], [1.0, 0.7], [2.0, 0.0]])) - 0.7) < 1e-12


def test_image_trials_are_seeded_and_meet_their_definition():
    spec = generate_apartment(7)
    image = image_trials(spec, 2, seed=0)
    assert [e.episode_id for e in image] == [e.episode_id for e in image_trials(spec, 2, seed=0)]
    assert all(e.task == "image" and 1.6 <= e.geodesic_distance <= 2.4 for e in image)


@pytest.mark.slow
def test_corner_trials_hide_the_goal_behind_a_corner():  # about 12 s: 40 candidate episodes and their paths
    spec = generate_apartment(7)
    corners = corner_trials(spec, 1, seed=0)
    grid = planning_grid(spec)
    for e in corners:
        straight = float(np.hypot(*np.subtract(e.goal_pose[:2], e.start_pose[:2])))
        assert e.task == "point" and e.geodesic_distance >= 1.15 * straight
        assert not line_of_sight(grid, e.start_pose[:2], e.goal_pose[:2])
