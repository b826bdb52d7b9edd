"""Expert planner and driver: shortest paths, smoothing, collision-free rollouts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from navwm_cli.errors import SimError
from navwm_cli.sim.env import NavEnv, make_env
from navwm_cli.sim.expert import (
    ExpertDriver,
    astar,
    geodesic_distance,
    line_of_sight,
    path_length,
    planning_grid,
    rollout_expert,
    smooth_path,
)
from navwm_cli.sim.scene import empty_room, generate_apartment


@pytest.fixture(scope="module")
def env() -> NavEnv:
    env = make_env("apartment-6")
    yield env
    env.close()


def test_geodesic_equals_straight_line_in_open_space() -> None:
    spec = empty_room(5.0, 4.0, name="open-5x4")
    a, b = (1.0, 1.0), (4.0, 3.0)
    assert geodesic_distance(spec, a, b) == pytest.approx(math.dist(a, b), abs=1e-6)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_geodesic_at_least_euclidean_and_paths_stay_clear(seed: int) -> None:
    spec = generate_apartment(seed)
    grid = planning_grid(spec)
    rng = np.random.default_rng(seed)
    longer = 0
    for _ in range(6):
        a, b = grid.sample_free(rng), grid.sample_free(rng)
        raw = astar(grid, a, b)
        smooth = smooth_path(raw, grid)
        d = geodesic_distance(spec, a, b)
        assert d >= math.dist(a, b) - 1e-9
        assert d == pytest.approx(path_length(smooth))
        assert path_length(smooth) <= path_length(raw) + 1e-9
        assert np.allclose(smooth[0], a) and np.allclose(smooth[-1], b)
        for p, q in zip(smooth[:-1], smooth[1:], strict=True):
            assert line_of_sight(grid, p, q)
        longer += d > math.dist(a, b) + 0.05
    assert longer >= 1  # walls force at least one detour across rooms


def test_astar_moves_are_8_connected_and_unreachable_raises() -> None:
    spec = generate_apartment(0)
    grid = planning_grid(spec)
    rng = np.random.default_rng(3)
    path = astar(grid, grid.sample_free(rng), grid.sample_free(rng))
    steps = np.abs(np.diff(path[1:-1], axis=0)) / grid.resolution
    assert np.all(np.round(steps).max(axis=1) == 1)
    with pytest.raises(SimError, match="not in free space"):
        astar(grid, grid.sample_free(rng), (-10.0, -10.0))
    walled = grid.occupied.copy()
    walled[:, walled.shape[1] // 2] = True  # a wall that splits the apartment in two
    split = type(grid)(walled, grid.resolution, grid.origin)
    left = split.cell_to_world((split.shape[0] // 2, 10))
    free_left = split.sample_free(rng)
    while free_left[0] > left[0] + 1.0:
        free_left = split.sample_free(rng)
    free_right = split.sample_free(rng)
    while free_right[0] < split.cell_to_world((0, walled.shape[1] // 2 + 2))[0]:
        free_right = split.sample_free(rng)
    with pytest.raises(SimError, match="unreachable"):
        astar(split, free_left, free_right)


@pytest.mark.parametrize("noise", [(0.0, 0.0), (0.15, 0.4)])
def test_expert_rollouts_reach_goals_without_collisions(env: NavEnv, noise: tuple[float, float]) -> None:
    rng = np.random.default_rng(11)
    for _ in range(3):
        start = env.sample_free_pose(rng)
        goal = env.sample_free_pose(rng)[:2]
        rollout = rollout_expert(env, start, goal, rng, noise_v=noise[0], noise_w=noise[1], max_steps=400)
        assert rollout.collisions == 0
        assert rollout.reached
        T = len(rollout.poses)
        assert rollout.rgb.shape == (T, 64, 64, 3) and rollout.rgb.dtype == np.uint8
        assert rollout.depth.shape == (T, 64, 64) and rollout.depth.dtype == np.float32
        assert np.allclose(rollout.poses[0], start)
        assert np.array_equal(rollout.rgb[0], env.render_at(start).rgb)
        assert np.array_equal(rollout.rgb[-1], env.render_at(rollout.poses[-1]).rgb)
        assert np.linalg.norm(rollout.poses[-1, :2] - goal) <= 0.25
        speeds = np.linalg.norm(np.diff(rollout.poses[:, :2], axis=0), axis=1) * env.robot.fps
        assert speeds.max() <= env.robot.max_v + 1e-6


def test_driver_turns_in_place_when_facing_away() -> None:
    from navwm_cli.sim.env import RobotConfig

    robot = RobotConfig()
    driver = ExpertDriver(np.array([[0.0, 0.0], [2.0, 0.0]]), robot)
    v, w = driver.act((0.0, 0.0, math.pi))  # facing straight away from the path
    assert v == 0.0 and abs(w) == robot.max_w
    v, w = driver.act((0.0, 0.0, 0.0))  # facing along it
    assert v == pytest.approx(robot.max_v) and w == pytest.approx(0.0)
    assert not driver.done((1.0, 0.0, 0.0)) and driver.done((1.9, 0.0, 0.0))
