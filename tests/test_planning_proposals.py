"""Policy-proposed candidates: they reach every CEM iteration, win where only they are good, follow
the policy's own subgoal on a route, and the ``MODEL+policy=SPEC`` form parses (or fails in one line)."""

from __future__ import annotations

import re

import numpy as np
import pytest

from navwm_cli.motion import integrate_unicycle
from navwm_cli.planning import CEM, CEMConfig, PlanningError
from navwm_cli.planning.proposals import PolicyProposer
from navwm_cli.planning.session import PlanSession
from navwm_cli.scoring.base import GoalScorer, Imagination

from .test_planning_cem import FRAME, SpyModel

#: A zig-zag no constant-velocity anchor, and no Gaussian around them in two iterations, comes near.
SECRET = np.array([[0.5, 1.0 if k % 2 else -1.0] for k in range(11)])


class SecretScorer(GoalScorer):
    """Cost 0 for a candidate that drives exactly the secret commands' waypoints, else 1 + how far off."""

    scorer_id, goal_kind = "test-secret", "point"

    def encode_goal(self, goal):
        return integrate_unicycle(np.asarray(goal)[None], 0.25)[0]  # (L, 3)

    def score(self, imagination: Imagination, goal_state):
        off = np.abs(imagination.waypoints - goal_state[None]).max(axis=(1, 2))  # (N,)
        return np.where(off < 1e-9, 0.0, 1.0 + off)


def plan(proposals=None, init="anchor", warm_start=None):
    scorer = SecretScorer()
    cem = CEM(CEMConfig(samples=16, iterations=2, init=init, seed=3))
    return cem.plan(SpyModel(), FRAME, scorer.encode_goal(SECRET), scorer, proposals=proposals, warm_start=warm_start)


@pytest.mark.parametrize("init", ["anchor", "random"])
def test_the_proposal_is_the_only_good_candidate_and_the_planner_picks_it(init):
    alone = plan(init=init)
    assert alone.cost > 1.0 and alone.proposal_won is None  # without it the search never finds the zig-zag
    result = plan(SECRET[None], init=init)
    assert result.cost == 0.0 and result.proposal_won is True
    np.testing.assert_allclose(result.velocities, SECRET)


def test_proposals_join_every_iteration_after_the_anchors_and_the_warm_start():
    from navwm_cli.planning import VelocityLimits, anchor_grid

    warm = np.full((11, 2), [0.2, 0.0])
    result = plan(np.stack([SECRET, SECRET * [1, 0]]), warm_start=warm)
    first, second = result.iterations
    assert len(first.costs) == 16 + 1 + 2 and len(second.costs) == 16 + 2
    np.testing.assert_array_equal(first.velocities[:16], anchor_grid(16, 11, VelocityLimits.of_robot(0.5, 1.0)))
    np.testing.assert_array_equal(first.velocities[16], warm)
    for it in (first, second):
        np.testing.assert_allclose(it.velocities[-2], SECRET)
    assert result.proposal_won  # kept as the incumbent (the row before the proposals) it is still the proposal


def test_a_proposal_that_loses_is_not_the_plan():
    scorer = SecretScorer()
    bad = np.zeros((1, 11, 2))  # standing still: 1 + off, like the rest
    result = CEM(CEMConfig(samples=16, iterations=2)).plan(SpyModel(), FRAME, scorer.encode_goal(SECRET[::-1]),
                                                           scorer, proposals=bad)
    assert result.proposal_won is False


def test_bad_proposals_are_refused():
    with pytest.raises(PlanningError, match=r"proposals must be \(P, 11, 2\)"):
        plan(np.zeros((1, 5, 2)))
    with pytest.raises(PlanningError, match="proposals must be"):
        plan(np.zeros((0, 11, 2)))
    fast = plan(np.full((1, 11, 2), [9.0, 9.0]))  # clipped to the robot's limits, like every candidate
    assert np.abs(fast.iterations[0].velocities[-1]).max() <= 1.0


class FakeGoalNetwork:
    """A goal network whose waypoints say which goal image it was given: straight ahead for bright
    goals, turning left for dark ones; its distance is the mean pixel difference."""

    spacing, context, max_distance, image_size = 2, 1, 1.0, 4

    def __init__(self) -> None:
        self.goals: list[float] = []

    def encode_goal(self, goal):
        return np.asarray(goal, np.float64)

    def waypoints(self, context, goal):
        self.goals.append(float(goal.mean()))
        if goal.mean() > 100:
            return 0.0, np.array([[0.2, 0.0, 0.0], [0.4, 0.0, 0.0]])
        return 0.0, np.array([[0.1, 0.1, 0.8], [0.1, 0.2, 1.5]])

    def distance(self, contexts, goal, batch_size=256):
        return np.abs(contexts[:, -1].astype(np.float64) - goal[None]).mean(axis=(1, 2, 3))


def frame(value: int) -> np.ndarray:
    return np.full((4, 4, 3), value, np.uint8)


def test_the_proposer_drives_as_the_policy_would_and_only_for_image_goals():
    from navwm_cli.planning.policy import PolicyPlanner

    net = FakeGoalNetwork()
    proposer = PolicyProposer(net, 0.5, 1.0, 0.25, 11)
    assert proposer.propose(frame(0)[None]) is None  # no goal yet
    assert proposer.set_goal(frame(200))
    proposal = proposer.propose(frame(0)[None])
    policy = PolicyPlanner(net, 0.5, 1.0, 0.25, 11)
    np.testing.assert_array_equal(proposal[0], policy.commands(net.waypoints(None, frame(200))[1]))
    assert not proposer.set_goal(np.array([1.0, 2.0])) and proposer.propose(frame(0)[None]) is None  # a point
    assert not proposer.set_goal("the red sofa") and proposer.propose(frame(0)[None]) is None  # a sentence


def test_on_a_route_the_proposal_aims_at_the_subgoal_the_policy_localises_to():
    net = FakeGoalNetwork()
    proposer = PolicyProposer(net, 0.5, 1.0, 0.25, 11).fresh()
    route = [frame(10), frame(60), frame(110), frame(160), frame(210)]  # the goal image last
    proposer.set_route(route, every=1)
    proposer.propose(frame(60)[None])  # localised at node 1: the subgoal is node 2
    assert net.goals[-1] == 110
    proposer.propose(frame(160)[None])  # node 3 (within the navigator's window): the goal next
    assert net.goals[-1] == 210


class RecordingPlanner:
    def __init__(self) -> None:
        self.kwargs: list[dict] = []

    def plan(self, model, context, goal_state, scorer, **kw):
        self.kwargs.append(kw)
        return plan()


class ImageL2(GoalScorer):
    scorer_id, goal_kind = "test-image-l2", "image"

    def encode_goal(self, goal):
        return np.asarray(goal, np.float32)

    def score(self, imagination, goal_state):
        return np.zeros(len(imagination))


def test_a_session_hands_the_proposal_to_its_planner_for_image_goals_only():
    from types import SimpleNamespace

    model = SimpleNamespace(context_frames=1)
    planner, net = RecordingPlanner(), FakeGoalNetwork()
    session = PlanSession(model, ImageL2(), planner, None, None, proposer=PolicyProposer(net, 0.5, 1.0, 0.25, 11))
    session.set_goal(frame(200))
    session.plan(frame(0), None, np.zeros(3))
    np.testing.assert_allclose(planner.kwargs[-1]["proposals"][0, :, 0], 0.4)  # straight ahead, as the policy
    session = PlanSession(model, SecretScorer(), planner, None, None, proposer=PolicyProposer(net, 0.5, 1.0, 0.25))
    session.set_goal(SECRET)  # not an image: the planner plans alone
    session.plan(frame(0), None, np.zeros(3))
    assert "proposals" not in planner.kwargs[-1]


def test_the_spec_form_parses_and_a_bad_one_is_one_clear_error():
    from navwm_cli.evaluation.navigation import Method, parse_method
    from navwm_cli.planning.registry import ModelSpec, ModelSpecError, parse_model

    spec = parse_model("shipped+policy=shipped:gnm-tiny-apartments")
    assert spec == ModelSpec("world-model", "shipped", "shipped:gnm-tiny-apartments")
    assert str(spec) == "shipped+policy=shipped:gnm-tiny-apartments" and not parse_model("shipped").propose
    assert parse_model("warp+policy:runs/gnm") == ModelSpec("warp", None, "runs/gnm")
    assert parse_method("wm+policy=shipped+policy=shipped:gnm-tiny-apartments") == Method(
        "wm+policy", "world-model", "shipped", "shipped:gnm-tiny-apartments")
    assert parse_method("shipped+policy=runs/gnm").name == "shipped+policy"
    assert parse_method("blind=shipped+policy=runs/gnm") == Method("blind+policy", "blind", "shipped", "runs/gnm")
    assert parse_method("wm+policy=shipped+policy=x").can_do("point")  # the other tasks plan without proposals
    for text, words in [("shipped+policy", "takes one goal network"), ("shipped+policy=", "takes one goal network"),
                        ("shipped+policy=a+policy=b", "takes one goal network"),
                        ("shipped+policy=warp", "takes a goal network checkpoint"),
                        ("policy=x+policy=y", "give a world model before +policy=")]:
        with pytest.raises(ModelSpecError, match=re.escape(words)) as err:
            parse_model(text)
        assert len(str(err.value).splitlines()) == 1 and repr(text) in str(err.value)


def test_plan_refuses_a_proposal_without_an_image_goal_in_one_line(tmp_path, capsys):
    from .test_planning_cli import navwm_plan

    code, _, err = navwm_plan(["--checkpoint", "warp+policy=shipped:gnm-tiny-apartments", "--image", "x.png",
                               "--goal-point", "1,0", "--out", str(tmp_path)], capsys)
    assert code == 1 and "proposals need --goal-image" in err and len(err.strip().splitlines()) == 1
    code, _, err = navwm_plan(["--checkpoint", "shipped+policy=warp", "--image", "x.png", "--goal-point", "1,0",
                               "--out", str(tmp_path)], capsys)
    assert code == 1 and "takes a goal network checkpoint" in err and "Traceback" not in err


def test_an_evaluation_row_with_proposals_counts_the_plans_they_won(tmp_path):
    """warp+policy=shipped:gnm-tiny-apartments through the real runner: image episodes get proposals
    (and count them), point episodes plan as the warp alone does, pair for pair."""
    from navwm_cli.evaluation.navigation import parse_method, run_navigation
    from navwm_cli.evaluation.records import load_records

    from .test_evaluate_navigation import small_eval

    cfg = small_eval(methods=[parse_method("warp"), parse_method("warp+policy=shipped:gnm-tiny-apartments")],
                     tasks=["image", "point"], episodes=1, gifs=0, topomap_distance=0.5)
    run_navigation(cfg, tmp_path)
    records = {(r["method"], r["task"]): r for r in load_records(tmp_path)}
    assert set(records) == {(m, t) for m in ("warp", "warp+policy") for t in ("image", "point")}
    image = records[("warp+policy", "image")]
    assert image["topomap"] and 0 <= image["proposal_plans"] <= image["plan_steps"]
    assert "proposal_plans" not in records[("warp+policy", "point")]
    assert records[("warp+policy", "point")]["trajectory"] == records[("warp", "point")]["trajectory"]


def test_a_served_model_with_proposals_gives_image_sessions_a_proposer():
    pytest.importorskip("starlette")
    from navwm_cli.config import PlanningSection
    from navwm_cli.serve.app import Planner, ServeConfig
    from navwm_cli.serve.protocol import Goal

    planner = Planner(ServeConfig(checkpoint="warp+policy=shipped:gnm-tiny-apartments", token="t",
                                  planning=PlanningSection(samples=8)))
    assert planner.info()["proposals"] == "shipped:gnm-tiny-apartments"
    goal = np.zeros((64, 64, 3), np.uint8)
    assert planner.session(Goal("image", goal), seed=0).proposer.goal_state is not None
    routed = planner.session(Goal("image", goal), seed=0, route=[goal, goal]).proposer
    assert routed.navigator is not None
    assert planner.session(Goal("point", np.array([1.0, 0.0])), seed=0).proposer is None


def test_plan_with_a_proposal_reports_it(tmp_path, capsys):
    import json

    from PIL import Image

    from navwm_cli.sim import make_env

    from .test_planning_cli import navwm_plan

    env = make_env("apartment-3", image_size=64)
    try:
        obs = env.render()
        goal = env.render_at(np.asarray(env.pose) + np.array([0.6, 0.0, 0.0])).rgb
    finally:
        env.close()
    Image.fromarray(obs.rgb).save(tmp_path / "now.png")
    Image.fromarray(goal).save(tmp_path / "goal.png")
    np.save(tmp_path / "depth.npy", obs.depth)
    code, out, err = navwm_plan(["--checkpoint", "warp+policy=shipped:gnm-tiny-apartments", "--image",
                                 str(tmp_path / "now.png"), "--depth", str(tmp_path / "depth.npy"), "--goal-image",
                                 str(tmp_path / "goal.png"), "--samples", "8", "--iterations", "2", "--out",
                                 str(tmp_path / "o"), "--json"], capsys)
    assert code == 0, err
    result = json.loads(out)
    assert np.asarray(result["proposal"]).shape == (11, 2) and isinstance(result["proposal_won"], bool)


def test_the_follow_term_measures_the_gap_to_the_proposal_the_cem_passes_on():
    from navwm_cli.scoring.combine import WeightedScorer
    from navwm_cli.scoring.terms import Follow

    term = Follow(scale=0.5)
    path = integrate_unicycle(SECRET[None], 0.25)[0]  # (11, 3)
    shifted = path.copy()
    shifted[:, 1] += 0.25  # a path 0.25 m to the side at every step
    far = path.copy()
    far[:, 0] += 3.0
    im = Imagination(rgb=np.zeros((3, 11, 4, 4, 3), np.uint8), waypoints=np.stack([path, shifted, far]),
                     pose=np.zeros(3))
    np.testing.assert_array_equal(term.score(im), [0.0, 0.0, 0.0])  # no proposal: the term is silent
    im.proposal = path
    np.testing.assert_allclose(term.score(im), [0.0, 0.5, 1.0])  # metres over scale, each step capped at 1
    assert im.take(np.array([2])).proposal is path
    seen = []

    class Spy(Follow):
        def penalty(self, imagination):
            seen.append(imagination.proposal)
            return super().penalty(imagination)

    scorer = WeightedScorer([(SecretScorer(), 1.0), (Spy(), 0.5)])
    cem = CEM(CEMConfig(samples=16, iterations=2, seed=3))
    cem.plan(SpyModel(), FRAME, scorer.encode_goal(SECRET[::-1]), scorer, proposals=SECRET[None])
    assert len(seen) == 2 and all(np.allclose(p, path) for p in seen)  # every iteration, the first proposal's path
    seen.clear()
    cem.plan(SpyModel(), FRAME, scorer.encode_goal(SECRET), scorer)
    assert seen == [None, None]
