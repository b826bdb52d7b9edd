"""The oracle world model (true futures in the real simulator) and receding-horizon MPC."""

from __future__ import annotations

import numpy as np
import pytest

from navwm_cli.planning import CEM, CEMConfig, MPCConfig, OracleModel, PlanningError, odometry_pose, run_episode
from navwm_cli.sim.env import NavEnv
from navwm_cli.sim.scene import empty_room
from navwm_cli.sim.tasks import Episode
from tests.helpers import EndpointScorer


@pytest.fixture(scope="module")
def room():
    env = NavEnv(empty_room(4.0, 4.0))  # walls at x, y = 0 and 4; 64 px
    yield env
    env.close()


def test_oracle_frames_equal_renders_at_the_simulated_poses(room):
    room.set_pose([1.0, 2.0, 0.0])
    oracle = OracleModel(room, horizon=4)
    velocities = np.array([[[0.5, 0.0]] * 4, [[0.2, 1.0]] * 4])  # (2, 4, 2)
    out = oracle.imagine(np.zeros((2, 1, 64, 64, 3), np.uint8), np.zeros((2, 4, 4)), velocities=velocities)
    assert out["rgb"].shape == (2, 4, 64, 64, 3) and out["depth"].shape == (2, 4, 64, 64)
    np.testing.assert_allclose(room.pose, [1.0, 2.0, 0.0])  # the robot did not move
    np.testing.assert_allclose(out["poses"][0, -1], [1.5, 2.0, 0.0], atol=1e-9)
    for n in range(2):
        for k in range(4):
            frame = room.render_at(out["poses"][n, k])
            np.testing.assert_array_equal(out["rgb"][n, k], frame.rgb)
            np.testing.assert_array_equal(out["depth"][n, k], frame.depth)
    # The same commands through env.step land on the same poses.
    for v, w in velocities[1]:
        room.step(v, w)
    np.testing.assert_allclose(room.pose, out["poses"][1, -1], atol=1e-12)
    room.set_pose([1.0, 2.0, 0.0])


def test_oracle_stops_at_walls(room):
    room.set_pose([3.5, 2.0, 0.0])  # 0.5 m from the wall at x = 4, facing it
    oracle = OracleModel(room, horizon=11)
    out = oracle.imagine(np.zeros((1, 1, 64, 64, 3), np.uint8), np.zeros((1, 11, 4)),
                         velocities=np.full((1, 11, 2), [0.5, 0.0]))
    x = out["poses"][0, :, 0]
    assert x.max() <= 4.0 - room.robot.radius + 1e-9 and np.all(np.diff(x) >= 0)
    assert out["collided"][0, -1] and not out["collided"][0, 0]
    assert out["depth"][0, -1, 32, 32] < out["depth"][0, 0, 32, 32]  # the wall looms
    last = OracleModel(room, horizon=11, final_frame_only=True).imagine(
        np.zeros((1, 1, 64, 64, 3), np.uint8), np.zeros((1, 11, 4)), velocities=np.full((1, 11, 2), [0.5, 0.0]))
    np.testing.assert_array_equal(last["rgb"][0, 0], out["rgb"][0, -1])
    with pytest.raises(PlanningError, match="velocities"):
        oracle.imagine(np.zeros((1, 1, 64, 64, 3), np.uint8), np.zeros((1, 11, 4)))
    room.set_pose([1.0, 2.0, 0.0])


def test_oracle_all_renders_every_frame_where_oracle_renders_the_last(room):
    """Evaluation and serve ask the registry for final frames only: ``oracle`` gives them, ``oracle-all`` does not."""
    from navwm_cli.planning.registry import ModelSpecError, load_model, parse_model

    assert parse_model("oracle-all").kind == "oracle-all" and not parse_model("oracle-all").learned
    last = load_model("oracle", env=room, final_frame_only=True)
    every = load_model("oracle-all", env=room, final_frame_only=True)
    assert last.final_frame_only and not every.final_frame_only
    room.set_pose([1.0, 2.0, 0.0])
    v = np.full((1, 11, 2), [0.3, 0.2])
    a, b = (m.imagine(np.zeros((1, 1, 64, 64, 3), np.uint8), np.zeros((1, 11, 4)), velocities=v) for m in (last, every))
    assert a["rgb"].shape[1] == 1 and b["rgb"].shape[1] == 11
    np.testing.assert_array_equal(a["rgb"][0, 0], b["rgb"][0, -1])
    with pytest.raises(ModelSpecError, match="oracle-all renders the true futures"):
        load_model("oracle-all")


def test_odometry_pose_is_the_world_pose_in_the_start_frame():
    np.testing.assert_allclose(odometry_pose([1, 1, np.pi / 2], [1, 3, np.pi]), [2, 0, np.pi / 2], atol=1e-12)


def test_mpc_reaches_an_easy_point_goal_with_the_oracle(room):
    # Start at (1, 1) facing +y; the goal (2.5, 3) is 2 m ahead and 1.5 m to the right.
    start, goal = [1.0, 1.0, np.pi / 2], [2.5, 3.0, 0.0]
    episode = Episode("easy", room.spec.name, "point", 0, start, goal, [2.0, -1.5], None, "", 2.5, 0.5)
    cem = CEM(CEMConfig(samples=16, elites=4, iterations=2))
    record, trajectory = run_episode(room, episode, OracleModel(room), EndpointScorer(), cem,
                                     MPCConfig(execute_steps=4, max_steps=40))
    assert record.success and record.collisions == 0
    assert record.steps <= 28 and record.plan_steps == -(-record.steps // 4)
    assert np.hypot(*(trajectory[-1, :2] - goal[:2])) <= 0.5
    assert record.path_length >= np.hypot(*(trajectory[-1, :2] - trajectory[0, :2])) - 1e-9
    assert 0 < record.spl <= 1 and record.seconds_per_plan > 0


def test_mpc_fails_honestly_when_the_budget_is_too_small(room):
    episode = Episode("far", room.spec.name, "point", 0, [1.0, 1.0, 0.0], [3.0, 3.0, 0.0], [2.0, 2.0], None, "", 2.83, 0.5)
    record, trajectory = run_episode(room, episode, OracleModel(room), EndpointScorer(),
                                     CEM(CEMConfig(samples=8, elites=2, iterations=1)), MPCConfig(max_steps=3))
    assert not record.success and record.steps == 3 and record.spl == 0 and len(trajectory) == 4


def test_mpc_refuses_a_model_whose_frame_spacing_is_not_the_env_step(room):
    class Slow(OracleModel):
        @property
        def dt(self) -> float:
            return 0.5

    episode = Episode("e", room.spec.name, "point", 0, [1.0, 1.0, 0.0], [3.0, 3.0, 0.0], [2.0, 2.0], None, "", 2.83, 0.5)
    with pytest.raises(PlanningError, match="0.5 s apart"):
        run_episode(room, episode, Slow(room), EndpointScorer(), CEM())
