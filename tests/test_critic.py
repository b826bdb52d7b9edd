"""The goal-progress critic: geodesic labels, its data (resumable, checked), training through the CLI
(resumable), the ``critic`` scorer's contract for every goal kind, and ``navwm critic evaluate``."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from navwm_cli.config import load_config
from navwm_cli.data.critic import check_critic_data, load_state_file
from navwm_cli.errors import DataError
from navwm_cli.planning.command import resolve_scorer
from navwm_cli.planning.critic_data import collect_critic_data
from navwm_cli.scoring.critic import CriticScorer
from navwm_cli.sim.geodesic import GeodesicMap
from navwm_cli.sim.scene import generate_apartment
from navwm_cli.testing import check_scorer
from tests.helpers import navwm

DATA = ["critic.scenes=apartment-12", "critic.states=2", "critic.states_per_file=1", "critic.candidates=18",
        "critic.proposals=0", "critic.imaginers=[warp, oracle]", "critic.image_goals=2", "critic.text_goals=1",
        "critic.point_goals=2"]
MICRO = ["critic.name=critic-micro", "train.batch_size=2", "train.log_every=1", "train.ckpt_every=2",
         "train.warmup=1"]


@pytest.fixture(scope="module")
def tiny_critic_dir(tmp_path_factory):
    """Where CriticScorer.for_tests trains its tiny critic once for this module."""
    return tmp_path_factory.mktemp("tiny-critic")


@pytest.fixture(scope="module")
def critic_data(tmp_path_factory):
    root = tmp_path_factory.mktemp("critic") / "data"
    collect_critic_data(load_config(None, DATA), root)
    return root


def test_a_point_behind_a_wall_is_labelled_with_the_way_round():
    spec = generate_apartment(12)
    geo = GeodesicMap(spec, radius=0.18)
    centres = geo.grid.origin + geo.resolution * geo.cells[:, ::-1]  # every free cell's centre
    rng = np.random.default_rng(0)
    for _ in range(50):  # a free cell 0.4-0.8 m away in a straight line whose way round is at least 1.5 m
        a = centres[rng.integers(len(centres))]
        field, straight = geo.point_field(a), np.hypot(*(centres - a).T)
        behind = np.flatnonzero((straight > 0.4) & (straight < 0.8) & (field > 1.5))
        if len(behind):
            break
    assert len(behind), "no pair of free cells across a wall was found"
    b = centres[behind[0]]
    label = geo.lookup(field, b[None])[0]
    assert label > 1.5 > 2 * math.hypot(*(b - a))  # the way round, not the straight line
    from navwm_cli.sim.expert import geodesic_distance

    assert label == pytest.approx(geodesic_distance(spec, a, b), rel=0.15)  # the planner's own shortest path
    # in the open the field is the straight line, up to the grid's 8-connected steps
    near = np.flatnonzero(straight < 0.3)
    np.testing.assert_array_less(field[near], straight[near] * 1.09 + 0.06)


def test_critic_data_labels_every_goal_kind_from_the_true_rollout(critic_data):
    z = load_state_file(critic_data / "apartment-12" / "states-0000.npz")
    S, M, N = z["frames"].shape[:3]
    assert (S, M, N) == (1, 2, 18) and list(z["imaginers"]) == ["warp", "oracle"]
    assert z["label_image"].shape == (1, 2, N) and z["label_text"].shape == (1, 1, N) and z["label_point"].shape == (1, 2, N)
    # the oracle's waypoints are where each candidate really went; its end is the label's end point
    np.testing.assert_allclose(z["waypoints"][0, 1, :, -1, :2], z["end"][0], atol=1e-4)
    # a point goal's label is at least the straight line from the true end to the goal
    straight = np.linalg.norm(z["end"][0][None] - z["point_goal"][0][:, None], axis=-1)  # (G, N)
    assert np.all(z["label_point"][0] >= straight - 0.06)
    assert check_critic_data(critic_data)["states"] == 2


def test_critic_collect_resumes_and_refuses_other_settings(critic_data, tmp_path):
    import shutil

    root = tmp_path / "data"
    shutil.copytree(critic_data, root)
    first = root / "apartment-12" / "states-0000.npz"
    before = load_state_file(first)
    first.unlink()
    result = collect_critic_data(load_config(None, DATA), root)
    assert result["written"] == 1  # only the missing file
    again = load_state_file(first)
    for k in ("frames", "label_image", "label_text", "commands", "end"):
        np.testing.assert_array_equal(again[k], before[k])  # state i is a pure function of (seed, scene, i)
    with pytest.raises(DataError, match="candidates"):
        collect_critic_data(load_config(None, [*DATA, "critic.candidates=20"]), root)


def test_critic_train_through_the_cli_resumes_on_the_same_curve(critic_data, tmp_path):
    sets = [a for s in MICRO for a in ("--set", s)]
    navwm("critic", "train", "--data", str(critic_data), "--probe", str(critic_data), "-o", str(tmp_path / "once"),
          "--steps", "4", *sets)
    navwm("critic", "train", "--data", str(critic_data), "-o", str(tmp_path / "twice"), "--steps", "2", *sets)
    navwm("critic", "train", "--data", str(critic_data), "-o", str(tmp_path / "twice"), "--steps", "4", *sets)
    from navwm_cli.checkpoint import load_checkpoint

    a, b = load_checkpoint(tmp_path / "once").weights(), load_checkpoint(tmp_path / "twice").weights()
    for k in a:
        torch.testing.assert_close(a[k], b[k])
    lines = [json.loads(x) for x in (tmp_path / "once" / "metrics.jsonl").read_text().splitlines()]
    assert {"image_huber", "point_rank_kl", "contact_bce"} <= set(lines[0])
    assert "probe_image_spearman" in lines[-1]


def test_the_critic_scorer_keeps_the_contract_for_every_goal_kind(tiny_critic_dir):
    result = check_scorer(CriticScorer, tmp_path=tiny_critic_dir)
    for kind in ("image", "text", "point"):
        assert f"costs ({kind})" in result.passed and f"chunking ({kind})" in result.passed
    assert "goal_is_cheapest (image)" in result.passed and "goal_is_cheapest (point)" in result.passed


def test_one_critic_spec_serves_every_goal_kind_and_composes_with_terms(tiny_critic_dir):
    critic = CriticScorer.for_tests(tiny_critic_dir)
    spec = f"critic:checkpoint={critic.options.checkpoint}"
    for kind in ("image", "text", "point"):
        assert resolve_scorer(spec, kind).goal_kind == kind
        assert resolve_scorer(f"{spec} + 0.05*revisit", kind).goal_kind == kind
    from navwm_cli.scoring.base import ScorerError

    with pytest.raises(ScorerError, match="scores image goals"):
        resolve_scorer("latent-l2", "point")


def test_critic_evaluate_ranks_every_judge_beside_the_controls(critic_data, tmp_path):
    sets = [a for s in MICRO for a in ("--set", s)]
    navwm("critic", "train", "--data", str(critic_data), "-o", str(tmp_path / "run"), "--steps", "2", *sets)
    r = navwm("critic", "evaluate", "--data", str(critic_data), "--critic", f"mine={tmp_path / 'run'}", "--json")
    result = json.loads(r.stdout)
    judges = {(row["judge"], row["kind"]) for row in result["pooled"]}
    assert {("mine", "image"), ("mine", "text"), ("mine", "point"), ("recipe", "image"), ("distance-head", "image"),
            ("straight", "point"), ("random", "image"), ("true-position", "image")} <= judges
    pooled = {(row["judge"], row["kind"], row["imaginer"]): row for row in result["pooled"]}
    # knowing where the goal is orders candidates by the way there far better than chance
    assert pooled[("true-position", "image", "all")]["spearman"] > 0.5
    split = [row for row in result["pooled"] if row["imaginer"].startswith("all, goal")]
    assert split and all(row["kind"] == "image" for row in split)
    assert sum(row["groups"] for row in split if row["judge"] == "random") == pooled[("random", "image", "all")]["groups"]
    for row in result["rows"]:
        assert -1 <= row["spearman"] <= 1 or math.isnan(row["spearman"])
        assert row["regret"] >= 0 and 0 <= row["top1"] <= 1
        assert row["regret_lo"] <= row["regret"] <= row["regret_hi"]
    assert {r["imaginer"] for r in result["contact_auc"]} == {"warp", "oracle"}
    # on the warp each judge also says how far it orders the candidates as it does on the true frames;
    # the straight line reads only the path, commanded on the warp, driven on the true frames: the two
    # differ only where a candidate meets a wall, so the same groups agree nearly everywhere
    rows = {(row["judge"], row["kind"], row["imaginer"]): row for row in result["rows"]}
    assert all("true_agreement" not in row for (_, _, imaginer), row in rows.items() if imaginer == "oracle")
    assert -1 <= rows[("recipe", "image", "warp")]["true_agreement"] <= 1
    assert rows[("straight", "point", "warp")]["true_agreement"] > 0.9


def test_the_rank_intervals_resample_whole_states():
    from navwm_cli.metrics.critic import rank_quality

    rng = np.random.default_rng(0)
    labels = rng.random((60, 8))
    states = np.repeat(np.arange(20), 3)  # three goals of each state
    perfect = rank_quality(labels * 2 + 1, labels, states)
    assert perfect["spearman"] == perfect["spearman_lo"] == perfect["spearman_hi"] == 1.0
    assert perfect["regret"] == perfect["regret_hi"] == 0.0
    noise = rank_quality(rng.random((60, 8)), labels, states)
    assert noise["spearman_lo"] < 0 < noise["spearman_hi"] and noise["spearman_hi"] - noise["spearman_lo"] < 0.5
    assert "spearman_lo" not in rank_quality(labels, labels)  # no states given, no interval


def test_critic_check_names_a_damaged_file(critic_data, tmp_path):
    import shutil

    root = tmp_path / "data"
    shutil.copytree(critic_data, root)
    (root / "apartment-12" / "states-0001.npz").write_bytes(b"not an npz")
    r = navwm("critic", "check", str(root), check=False)
    assert r.returncode == 1 and "states-0001.npz" in r.stderr and "navwm critic collect" in r.stderr


def test_a_row_plans_every_task_with_its_own_scorer():
    from navwm_cli.evaluation.navigation import NavigationEval, _Runner, parse_method

    m = parse_method("wm-critic=shipped,cem=32x3,scorer=critic:contact=0.5 + 0.05*revisit")
    assert (m.name, m.kind, m.search, m.scorer) == ("wm-critic", "world-model", "32x3", "critic:contact=0.5 + 0.05*revisit")
    runner = _Runner(NavigationEval(methods=[m, parse_method("warp")], tasks=["image", "point", "language"]))
    assert {runner.scorer_spec(t, m) for t in ("image", "point", "language")} == {m.scorer}
    assert runner.scorer_spec("point", parse_method("warp")) == "point:felt=true"
    from navwm_cli.errors import ConfigError

    with pytest.raises(ConfigError, match="policy rows do not plan with a scorer"):
        parse_method("policy=shipped:gnm-tiny-apartments,scorer=critic")


def test_a_mirrored_group_is_the_same_state_seen_in_a_mirror(critic_data):
    from navwm_cli.training.critic import CriticData

    data = CriticData([critic_data], "shipped:textimage-tiny-apartments")
    s, m = np.array([0, 0]), np.array([1, 1])
    plain = data.batch(s, m, None, torch.device("cpu"), flip=np.array([False, False]))
    both = data.batch(s, m, None, torch.device("cpu"), flip=np.array([False, True]))
    torch.testing.assert_close(both["frames"][1], plain["frames"][0].flip(-1))
    torch.testing.assert_close(both["current_depth"][1], plain["current_depth"][0].flip(-1))
    torch.testing.assert_close(both["waypoints"][1, ..., 1:], -plain["waypoints"][0, ..., 1:])
    torch.testing.assert_close(both["waypoints"][1, ..., 0], plain["waypoints"][0, ..., 0])
    rows = both["goals"]["point"]["rows"] == 1
    torch.testing.assert_close(both["goals"]["point"]["goal"]["point"][rows][:, 1],
                               -plain["goals"]["point"]["goal"]["point"][rows][:, 1])
    torch.testing.assert_close(both["goals"]["image"]["label"], plain["goals"]["image"]["label"])  # labels stay
    torch.testing.assert_close(both["frames"][0], plain["frames"][0])  # an unflipped group is untouched


def test_the_located_judge_plans_towards_where_the_critic_locates_the_goal(tiny_critic_dir):
    from navwm_cli.scoring.point import PointScorer
    from navwm_cli.testing import contract_case

    scorer = resolve_scorer(f"critic:judge=located,checkpoint={CriticScorer.for_tests(tiny_critic_dir).options.checkpoint}",
                            "image")
    imagination, goal = contract_case("image")
    state = scorer.encode_goal(goal)
    local = scorer.critic.locate(imagination.current, None, state)
    x, y, yaw = imagination.pose
    where = np.array([x + np.cos(yaw) * local[0] - np.sin(yaw) * local[1], y + np.sin(yaw) * local[0] + np.cos(yaw) * local[1]])
    point = PointScorer()
    np.testing.assert_allclose(scorer.score(imagination, state), point.score(imagination, point.encode_goal(where)))
    text = resolve_scorer(f"critic:judge=located,checkpoint={scorer.options.checkpoint}", "text")
    assert text.critic.locate(imagination.current, None, text.encode_goal("the red sofa")).shape == (2,)


def test_a_goal_is_in_view_where_it_projects_into_the_frame_and_no_wall_stands_before_it():
    from navwm_cli.evaluation.critic import goal_in_view

    open_room = np.full((32, 32), 6.0)  # a wall 6 m ahead across the whole frame
    assert goal_in_view(open_room, np.array([3.0, 0.5]), 90.0)
    assert not goal_in_view(open_room, np.array([-1.0, 0.0]), 90.0)  # behind the robot
    assert not goal_in_view(open_room, np.array([1.0, 2.0]), 90.0)  # outside the 90 degree field of view
    walled = open_room.copy()
    walled[:, 12:20] = 1.5  # a wall 1.5 m ahead in the middle columns
    assert not goal_in_view(walled, np.array([3.0, 0.0]), 90.0)
    assert goal_in_view(walled, np.array([1.3, 0.0]), 90.0)  # in front of that wall
