"""The depth map (occupancy memory) and the ``point`` scorer's ``memory=true`` cost-to-go."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from navwm_cli.motion import integrate_unicycle
from navwm_cli.planning import CEM, CEMConfig, MPCConfig, OracleModel, run_episode
from navwm_cli.planning.cem import PlanResult
from navwm_cli.planning.mpc import odometry_pose
from navwm_cli.planning.session import PlanSession
from navwm_cli.scoring.base import ScorerError
from navwm_cli.scoring.combine import WeightedScorer
from navwm_cli.scoring.memory import DepthMap, felt_obstacles
from navwm_cli.scoring.point import PointScorer
from navwm_cli.sim import make_env
from navwm_cli.sim.env import NavEnv
from navwm_cli.sim.robot import RobotConfig
from navwm_cli.sim.scene import empty_room
from navwm_cli.sim.tasks import Episode
from tests.helpers import imagination_ending_at


def wall_map(x: float = 1.0, half_length: float = 1.0) -> DepthMap:
    """A map with one seen wall at odometry x = ``x``, from y = -half_length to +half_length."""
    m = DepthMap()
    ys = np.arange(-half_length, half_length + 1e-9, m.resolution / 2)
    for y in ys:
        col, row = (int(np.floor((v - o) / m.resolution + 0.5)) for v, o in zip((x, y), m.origin, strict=True))
        m.occupied[row, col] = True
    m._version += 1
    return m


def test_cost_to_go_is_euclidean_on_an_empty_map_and_goes_round_a_seen_wall():
    empty = DepthMap()
    field = empty.cost_to_go([2.0, 0.5])
    points = np.array([[0.0, 0.0], [2.0, 0.5], [-1.0, 3.0], [3.3, -2.1]])
    straight = np.linalg.norm(points - [2.0, 0.5], axis=1)
    np.testing.assert_allclose(empty.lookup(field, points), straight, rtol=0.03, atol=1e-9)
    assert empty.lookup(field, [[2.0, 0.5]])[0] < 1e-9
    near = np.array([[2.07, 0.46], [1.9, 0.55]])  # within the exactly seeded cells round the goal
    np.testing.assert_allclose(empty.lookup(field, near), np.linalg.norm(near - [2.0, 0.5], axis=1), atol=0.02)

    walled = wall_map(1.0, 1.0)
    around = walled.lookup(walled.cost_to_go([2.0, 0.0]), [[0.0, 0.0]])[0]
    # Round either end of the wall, whose ends grow by the robot's radius + margin (0.23 m).
    detour = 2 * np.hypot(1.0, 1.0 + 0.23)
    assert 2.0 + 0.5 < around < detour * 1.1
    assert walled.lookup(walled.cost_to_go([2.0, 0.0]), [[40.0, 0.0]])[0] > 38.0  # off the grid: + distance to it


def test_rendered_depth_maps_only_real_obstacles_in_the_odometry_frame():
    with make_env("apartment-7") as env:
        rng = np.random.default_rng(3)
        start = env.sample_free_pose(rng)
        m = DepthMap()
        for k in range(8):  # look all round
            env.set_pose([start[0], start[1], start[2] + k * np.pi / 4])
            assert m.integrate(env.render().depth, [0.0, 0.0, k * np.pi / 4], env.robot) >= 0
        cells = np.argwhere(m.occupied)
        assert len(cells) > 100
        c, s = np.cos(start[2]), np.sin(start[2])
        truth = env.occupancy.inflate(0.1)  # a mapped cell lies within a cell of a real obstacle
        for row, col in cells:
            ox, oy = m.origin[0] + col * m.resolution, m.origin[1] + row * m.resolution
            world = (start[0] + c * ox - s * oy, start[1] + s * ox + c * oy)
            assert not truth.is_free(world), f"cell {ox:.2f}, {oy:.2f} (odometry) is mapped but free"


def test_a_wall_ahead_is_mapped_where_it_stands():
    with NavEnv(empty_room(4.0, 4.0)) as env:  # walls at x = 0 and 4
        env.set_pose([2.0, 2.0, 0.0])  # facing the wall at x = 4, 2 m ahead
        m = DepthMap()
        m.integrate(env.render().depth, [0.0, 0.0, 0.0], env.robot)
        xy = np.argwhere(m.occupied)[:, ::-1] * m.resolution + np.asarray(m.origin)  # (M, 2) x, y
        assert len(xy) > 20
        assert np.all(np.abs(xy[:, 0] - 2.0) <= 0.1)  # the wall's face, seen
        assert np.all(np.abs(xy[:, 1]) <= 2.0 + 0.1)  # within the 90 degree field of view


def test_point_memory_prefers_the_way_round_a_seen_wall():
    goal = np.array([2.0, 0.0])
    ends = np.array([[0.7, 0.0], [0.6, 1.4]])  # into the wall (1.3 m straight) / towards its end (2.0 m)
    plain = PointScorer(obstacle_weight=0.0, memory=False)
    mapped = PointScorer(obstacle_weight=0.0)  # memory=true is the default
    np.testing.assert_array_equal(mapped.score(imagination_ending_at(ends), goal),  # nothing seen yet: straight
                                  plain.score(imagination_ending_at(ends), goal))
    mapped.map = wall_map(1.0, 1.0)
    assert np.argmin(plain.score(imagination_ending_at(ends), goal)) == 0
    assert np.argmin(mapped.score(imagination_ending_at(ends), goal)) == 1
    through = np.array([[2.0, 0.0]])  # straight through the wall to the goal, as a world model may imagine
    assert mapped.map_collisions(imagination_ending_at(through))[0] > 0
    stop = mapped.stopping_points(imagination_ending_at(through))[0]  # judged where it would hit the wall
    assert stop[0] < 1.0 - 0.18 + 0.05 and abs(stop[1]) < 1e-9
    both = imagination_ending_at(np.array([[2.0, 0.0], [0.6, 1.4]]))
    assert np.argmin(mapped.score(both, goal)) == 1  # going round beats imagining a way through
    # Already touching the wall (0.85 m in front of it): sliding along it is not "driving in".
    along = imagination_ending_at(np.array([[0.0, 0.6]]))
    along.pose = np.array([0.85, 0.0, 0.0])
    np.testing.assert_allclose(mapped.stopping_points(along)[0], [0.85, 0.6], atol=1e-9)
    mapped.reset()
    assert not mapped.map.occupied.any()
    with pytest.raises(ScorerError, match="option memory=yes is not valid: expected true or false"):
        PointScorer(memory="yes")
    with pytest.raises(ScorerError, match="no depth"):  # a depth source named explicitly must have depth
        PointScorer(memory=True, depth_source="imagination").observe(np.zeros((8, 8, 3), np.uint8), None, np.zeros(3),
                                                                     RobotConfig())
    blind = PointScorer(memory=True)  # on "auto" an RGB-only robot maps nothing (a warning says so once)
    blind.observe(np.zeros((8, 8, 3), np.uint8), None, np.zeros(3), RobotConfig())
    assert not blind.map.occupied.any()


class RecordingPoint(PointScorer):
    def __init__(self) -> None:
        super().__init__(memory=True)
        self.resets, self.seen = 0, []

    def reset(self) -> None:
        self.resets += 1
        super().reset()

    def observe(self, rgb, depth, pose, robot) -> None:
        self.seen.append((rgb.shape, None if depth is None else depth.shape, np.array(pose)))
        super().observe(rgb, depth, pose, robot)


def test_run_episode_resets_the_scorer_and_shows_it_every_real_frame():
    with NavEnv(empty_room(4.0, 4.0)) as env:
        episode = Episode(episode_id="e", scene=env.spec.name, task="point", seed=0, start_pose=[1.0, 2.0, 0.0],
                          goal_pose=[3.0, 2.0, 0.0], goal_point=[2.0, 0.0], target=None, instruction="",
                          geodesic_distance=2.0, success_radius=0.5)
        scorer = RecordingPoint()
        record, _ = run_episode(env, episode, OracleModel(env, final_frame_only=True), scorer,
                                CEM(CEMConfig(samples=8, elites=2, iterations=2)), MPCConfig(max_steps=8))
        assert scorer.resets == 1
        assert len(scorer.seen) == record.plan_steps >= 2
        assert scorer.seen[0][0] == (64, 64, 3) and scorer.seen[0][1] == (64, 64)
        np.testing.assert_allclose(scorer.seen[0][2], [0.0, 0.0, 0.0], atol=1e-12)  # odometry: start is the origin
        assert scorer.seen[1][2][0] > 0.1  # it drove forward, towards the goal
        assert scorer.map.occupied.any()  # the far wall was seen


def test_visit_memory_and_the_revisit_term_push_the_robot_on():
    from navwm_cli.planning.command import resolve_scorer
    from navwm_cli.scoring.combine import WeightedScorer
    from navwm_cli.scoring.latent_l2 import LatentL2Scorer
    from navwm_cli.scoring.memory import VisitMemory
    from navwm_cli.scoring.terms import Revisit

    visits = VisitMemory(radius=0.3)
    assert visits.density([[0.0, 0.0]])[0] == 0.0
    visits.add([0.0, 0.0, 1.0])
    visits.add([0.0, 0.0, 2.0])
    np.testing.assert_allclose(visits.density([[0.0, 0.0], [0.3, 0.0], [3.0, 0.0]]),
                               [2.0, 2 * np.exp(-0.5), 0.0], atol=1e-12)

    scorer = resolve_scorer("latent-l2:pool=8 + 0.5*revisit:radius=0.3", "image")
    assert isinstance(scorer, WeightedScorer) and scorer.goal_kind == "image"
    (inner, w0, *_), (term, w1, *_) = scorer.terms
    assert isinstance(inner, LatentL2Scorer) and inner.pool == 8 and w0 == 1.0
    assert isinstance(term, Revisit) and term.options == Revisit.Options(radius=0.3) and w1 == 0.5
    assert scorer.scorer_id == "latent-l2:pool=8 + 0.5*revisit:radius=0.3"
    rng = np.random.default_rng(0)
    goal = rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)
    ends = np.array([[0.0, 0.0], [2.0, 0.0]])  # stay where it planned from / move on
    im = imagination_ending_at(ends)
    im.rgb = rng.integers(0, 256, (*im.rgb.shape[:2], 64, 64, 3), dtype=np.uint8)
    state = scorer.encode_goal(goal)
    plain = inner.score(im, state[0])
    np.testing.assert_array_equal(scorer.score(im, state), plain)  # nothing visited yet
    scorer.observe(goal, None, np.zeros(3), RobotConfig())
    np.testing.assert_allclose(scorer.score(im, state) - plain, [0.5, 0.5 * np.exp(-2.0**2 / 0.18)], atol=1e-12)
    scorer.reset()
    np.testing.assert_array_equal(scorer.score(im, state), plain)
    with pytest.raises(ScorerError, match=r"scorer 'latent-l2': revisit=0.5 is not an option of it"):
        resolve_scorer("latent-l2:revisit=0.5", "image")  # a term is a part of its own
    with pytest.raises(ScorerError, match=r"term 'revisit': option radius=0 is not valid: expected a number > 0"):
        resolve_scorer("latent-l2 + revisit:radius=0", "image")


def test_localisation_ignores_the_episode_terms():
    from navwm_cli.planning.command import resolve_scorer
    from navwm_cli.planning.topomap import scorer_distance

    rng = np.random.default_rng(1)
    frame, nodes = rng.integers(0, 256, (64, 64, 3), np.uint8), rng.integers(0, 256, (3, 64, 64, 3), np.uint8)
    combined = resolve_scorer("latent-l2:pool=8 + revisit + 0.4*clearance", "image")
    combined.observe(frame, None, np.zeros(3), RobotConfig())  # a visit at the origin, where localisation "ends"
    plain = resolve_scorer("latent-l2:pool=8", "image")
    np.testing.assert_array_equal(scorer_distance(combined)(frame, nodes), scorer_distance(plain)(frame, nodes))
    assert combined.goal_part() is combined.terms[0][0]


def test_avoid_seen_penalises_driving_into_what_the_depth_camera_showed():
    from navwm_cli.scoring.latent_l2 import LatentL2Scorer
    from navwm_cli.scoring.terms import AvoidSeen

    term = AvoidSeen()
    im = imagination_ending_at(np.array([[2.0, 0.0], [0.0, 2.0]]))  # into the wall at x = 1 / along it
    im.pose = np.array([0.0, 0.0, 0.0])
    np.testing.assert_array_equal(term.score(im), [0.0, 0.0])  # nothing seen yet
    term.map = wall_map(1.0, 0.5)
    # waypoints at x = 0, 1, 2: the one at x = 1 drives in, and so does everything after it
    np.testing.assert_allclose(term.score(im), [2 / 3, 0.0], atol=1e-12)
    scorer = WeightedScorer([(LatentL2Scorer(), 1.0), (term, 1.0)])
    goal = np.zeros((16, 16, 3), np.uint8)
    im.rgb = np.broadcast_to(goal, (2, 3, 16, 16, 3)).copy()  # both look like the goal: only the term differs
    np.testing.assert_allclose(scorer.score(im, scorer.encode_goal(goal)), [2 / 3, 0.0], atol=1e-12)
    with NavEnv(empty_room(4.0, 4.0)) as env:
        env.set_pose([2.0, 2.0, 0.0])
        obs = env.render()
        scorer.reset()
        assert not term.map.occupied.any()
        scorer.observe(obs.rgb, obs.depth, np.zeros(3), env.robot)  # the far wall, 2 m ahead
        assert term.map.occupied.any()


def test_the_visit_memory_keeps_the_most_recent_plans_in_fixed_memory():
    from navwm_cli.scoring.memory import VisitMemory

    visits = VisitMemory(radius=0.3)
    before = visits._xy.nbytes
    for i in range(VisitMemory.capacity + 10):
        visits.add([float(i), 0.0])
    assert visits._xy.nbytes == before and len(visits.visits) == VisitMemory.capacity
    np.testing.assert_array_equal(visits.visits[[0, -1], 0], [10.0, VisitMemory.capacity + 9.0])  # oldest first
    assert visits.density([[5.0, 0.0]])[0] < 1e-12  # plan 5 is forgotten
    visits.reset()
    assert len(visits.visits) == 0


def test_the_contact_term_reads_the_contacts_the_oracle_reports():
    from navwm_cli.scoring.base import Imagination
    from navwm_cli.scoring.terms import Contact

    term = Contact()
    im = imagination_ending_at(np.array([[2.0, 0.0], [0.0, 2.0]]))
    np.testing.assert_array_equal(term.score(im), [0.0, 0.0])  # a model that reports no contacts
    im.collided = np.array([[False, True, False], [False, False, False]])
    np.testing.assert_allclose(term.score(im), [2 / 3, 0.0])  # from the first contact on, as avoid-seen
    np.testing.assert_array_equal(im.take(np.array([1])).collided, [[False, False, False]])
    # the oracle reports its contacts: facing the wall 0.6 m ahead, driving on touches it, turning does not
    with NavEnv(empty_room(4.0, 4.0)) as env:
        env.set_pose([3.4, 2.0, 0.0])
        obs = env.render()
        oracle = OracleModel(env)
        ahead, turn = np.tile([0.5, 0.0], (11, 1)), np.tile([0.0, 1.0], (11, 1))
        out = oracle.imagine(obs.rgb[None, None].repeat(2, 0), None, velocities=np.stack([ahead, turn]))
        costs = term.score(Imagination(rgb=out["rgb"], waypoints=out["waypoints"], pose=np.zeros(3),
                                       collided=out["collided"]))
        assert costs[0] > 0.5 and costs[1] == 0.0
        seen = []

        class Spy(Contact):
            def penalty(self, imagination):
                seen.append(imagination.collided)
                return super().penalty(imagination)

        CEM(CEMConfig(samples=4, iterations=1)).plan(oracle, obs.rgb, None, Spy())
        assert seen[0].shape == (4, 11) and seen[0].any()  # the CEM passes them on to its scorer


class FixedPlan:
    """A planner that always drives the same commands (a stand-in for the CEM)."""

    def __init__(self, velocities: np.ndarray, dt: float) -> None:
        self.velocities = np.asarray(velocities, dtype=np.float64)
        self.waypoints = integrate_unicycle(self.velocities[None], dt)[0]

    def plan(self, model, context, goal_state, scorer, pose=None, warm_start=None, seed=0, **_):
        return PlanResult(velocities=self.velocities, waypoints=self.waypoints, cost=0.0, iterations=[],
                          rgb=np.zeros((1, 8, 8, 3), np.uint8), depth=None)


@pytest.mark.parametrize("felt", [True, False])
def test_an_obstacle_that_stops_the_robot_is_mapped_where_it_stands_with_felt(felt):
    with NavEnv(empty_room(4.0, 4.0)) as env:  # walls at x = 0 and 4
        start = np.array([0.6, 2.0, np.pi])  # facing the wall at x = 0, 0.42 m of free floor ahead
        env.set_pose(start)
        scorer = PointScorer(felt=felt, obstacle_weight=0.0)
        session = PlanSession(SimpleNamespace(context_frames=1), scorer, FixedPlan([[0.5, 0.0]] * 8, 1 / env.robot.fps), None, env.robot,
                              execute_steps=4)
        session.set_goal(np.array([3.0, 0.0]))
        rgb = env.render().rgb
        plan = session.plan(rgb, None, odometry_pose(start, env.pose))  # no depth: the map sees nothing
        hit = [env.step(*command) for command in plan.velocities[:4]]
        assert any(hit)  # 0.5 m commanded, stopped at the wall
        session.plan(rgb, None, odometry_pose(start, env.pose))
        cells = np.argwhere(scorer.map.occupied)
        if not felt:
            assert len(cells) == 0
            return
        odom = cells[:, ::-1] * scorer.map.resolution + np.asarray(scorer.map.origin)  # (K, 2) x forward, y left
        world_x = start[0] - odom[:, 0]  # the start faces -x
        reached = odometry_pose(start, env.pose)[:2]
        assert len(cells) >= 3
        assert np.all(np.hypot(*(odom - reached).T) <= 0.18 + 0.1 + 0.1)  # round the disk, beyond its edge
        assert np.all(odom[:, 0] >= reached[0] + 0.1)  # on the side it drove to
        assert np.all((world_x <= 0.05) & (world_x >= -0.2))  # at the wall's face or just behind it


def test_felt_obstacles_only_where_the_robot_ended_short_of_its_plan():
    waypoints = integrate_unicycle(np.array([[[0.5, 0.0]] * 4]), 0.25)[0]  # 0.5 m straight ahead
    assert felt_obstacles([0, 0, 0], waypoints, 4, [0.5, 0.0, 0.0], 0.18).shape == (0, 2)  # it got there
    points = felt_obstacles([1.0, 1.0, np.pi / 2], waypoints, 4, [1.0, 1.2, np.pi / 2], 0.18)  # stopped 0.3 m short
    assert points.shape == (5, 2)
    np.testing.assert_allclose(points[2], [1.0, 1.2 + 0.28], atol=1e-9)  # the way it was going, beyond its disk
    np.testing.assert_allclose(np.hypot(*(points - [1.0, 1.2]).T), 0.28)
    bearings = np.degrees(np.arctan2(*(points - [1.0, 1.2]).T[::-1]))
    np.testing.assert_allclose(bearings, [60, 75, 90, 105, 120], atol=1e-9)  # 30 degrees either side
    back = felt_obstacles([0, 0, 0], -waypoints * [1, 1, 0], 4, [-0.1, 0.0, 0.0], 0.18)  # reversing
    np.testing.assert_allclose(back[2], [-0.38, 0.0], atol=1e-9)
    turning = integrate_unicycle(np.array([[[0.5, -1.0]] * 4]), 0.25)[0]  # a right turn, stopped at once
    ahead = felt_obstacles([0, 0, 0], turning, 4, [0, 0, 0], 0.18)[2]
    assert ahead[1] < -0.05 and ahead[0] > 0.2  # ahead and to the right: where the turn was going


def test_with_felt_a_robot_touching_a_wall_is_judged_to_stop_at_it_not_to_drive_through():
    goal = np.array([2.0, 0.0])  # behind a seen wall at x = 1; the robot touches it, 0.88 m from the start
    ends = np.array([[0.6, 0.0], [0.0, 0.0], [0.0, 0.6], [-0.4, 0.0]])  # on through it / turn / along it / away
    scores = {}
    for felt in (False, True):
        scorer = PointScorer(obstacle_weight=0.0, felt=felt)
        scorer.map = wall_map(1.0, 1.0)
        imagination = imagination_ending_at(ends)
        imagination.waypoints = np.linspace(0, 1, 7)[None, 1:, None] * np.concatenate([ends, np.zeros((4, 1))], 1)[:, None]
        imagination.rgb, imagination.depth = imagination.rgb[:, :1].repeat(6, 1), imagination.depth[:, :1].repeat(6, 1)
        imagination.pose = np.array([0.88, 0.0, 0.0])  # steps of 0.1 m, as the planner's are (0.125 m at full speed)
        scores[felt] = scorer.score(imagination, goal)
        stops = scorer.stopping_points(imagination)
        if felt:
            np.testing.assert_allclose(stops[0], [0.88, 0.0], atol=1e-9)  # pushing on: it stays where it is
            np.testing.assert_allclose(stops[2], [0.88, 0.6], atol=1e-9)  # along the wall: it goes on
        else:
            np.testing.assert_allclose(stops[0], [1.48, 0.0], atol=1e-9)  # judged on the far side of the wall
    assert np.argmin(scores[False]) == 0  # without felt the plan drives on into the wall
    assert np.argmin(scores[True]) != 0
    assert scores[True][0] > scores[True][1] + 0.5  # pushing costs what standing there costs, and every push


@pytest.mark.parametrize("felt", [True, False])
def test_avoid_seen_with_felt_maps_what_stopped_the_robot_through_a_weighted_scorer(felt):
    from navwm_cli.scoring.terms import AvoidSeen

    term = AvoidSeen(felt=felt)
    scorer = WeightedScorer([(term, 1.0)])
    scorer.feel(felt_obstacles([0, 0, 0], integrate_unicycle(np.array([[[0.5, 0.0]] * 4]), 0.25)[0], 4,
                               [0.3, 0.0, 0.0], 0.18))  # stopped 0.2 m short, heading +x
    assert term.map.occupied.any() == felt
    im = imagination_ending_at(np.array([[0.4, 0.0], [0.0, -0.4]]))  # on into it / off to the right
    im.pose = np.array([0.3, 0.0, 0.0])
    costs = scorer.score(im, scorer.encode_goal(None))
    assert costs[0] > 0 if felt else costs[0] == 0
    assert costs[1] == 0
