"""CEM on a toy problem with a spy model: cost falls, seeds reproduce, one batched call per iteration."""

from __future__ import annotations

import numpy as np
import pytest

from navwm_cli.planning import CEM, CEMConfig, PlanningError
from tests.helpers import EndpointScorer


class SpyModel:
    """A fake world model (4 px frames whose brightness is the step index) that counts its calls."""

    horizon, context_frames, image_size, dt, max_v, max_w = 11, 1, 4, 0.25, 0.5, 1.0

    def __init__(self) -> None:
        self.batches: list[int] = []

    def imagine(self, context, actions, velocities=None, seed=0):
        assert context.shape[1:] == (1, 4, 4, 3) and actions.shape[1:] == (11, 4) and velocities.shape[1:] == (11, 2)
        self.batches.append(len(actions))
        rgb = np.broadcast_to(np.arange(11, dtype=np.uint8)[None, :, None, None, None], (len(actions), 11, 4, 4, 3))
        return {"rgb": rgb.copy(), "depth": None, "latents": None}


FRAME = np.zeros((4, 4, 3), np.uint8)


def run(init="anchor", seed=0, iterations=5, goal=(0.9, 0.7), **kw):
    """A 32-sample search (unless ``samples`` says otherwise) of ``iterations`` rounds."""
    model, scorer = SpyModel(), EndpointScorer()
    cfg = CEMConfig(init=init, seed=seed, iterations=iterations, **{"samples": 32, **kw})
    return CEM(cfg).plan(model, FRAME, scorer.encode_goal(goal), scorer), model, scorer


@pytest.mark.parametrize("init", ["anchor", "random"])
def test_cost_falls_toward_a_reachable_goal(init):
    """Over seeds 0-4 (the default 4 elites), the best cost never rises and falls well below the first
    iteration's: to a few per cent of it from the anchors, by a third or more from random starts (the
    ratio spread 0.35-0.62 over seeds 0-9 when measured)."""
    ratios = []
    for seed in range(5):
        result, _, _ = run(init, seed=seed)
        best = [it.costs.min() for it in result.iterations]
        assert result.cost == pytest.approx(min(best)) and result.cost <= best[0]
        assert np.linalg.norm(result.waypoints[-1, :2] - [0.9, 0.7]) == pytest.approx(result.cost)
        ratios.append(min(best) / best[0])
    if init == "anchor":  # the anchors start near the goal's arc; random starts around standing still
        assert max(ratios) < 0.1, ratios
    else:
        assert max(ratios) < 0.75 and float(np.median(ratios)) < 0.6, ratios


def test_one_batched_model_call_and_one_scorer_call_per_iteration():
    result, model, scorer = run(iterations=4, samples=16, elites=3)
    assert model.batches == [16, 16, 16, 16] and scorer.calls == [16, 16, 16, 16]
    assert [len(it.costs) for it in result.iterations] == [16, 16, 16, 16]


def test_anchor_init_scores_the_anchor_grid_first():
    from navwm_cli.planning import VelocityLimits, anchor_grid

    result, _, _ = run("anchor")
    np.testing.assert_array_equal(result.iterations[0].velocities, anchor_grid(32, 11, VelocityLimits.of_robot(0.5, 1.0)))


def test_seeded_runs_reproduce_and_seeds_differ():
    a, b, c = run("random", seed=3)[0], run("random", seed=3)[0], run("random", seed=4)[0]
    np.testing.assert_array_equal(a.velocities, b.velocities)
    for x, y in zip(a.iterations, b.iterations, strict=True):
        np.testing.assert_array_equal(x.costs, y.costs)
    assert not np.array_equal(a.velocities, c.velocities)


def test_candidates_stay_within_limits_and_forward_only():
    result, _, _ = run("random", goal=(-3.0, 0.0))  # a goal behind: still no reversing
    for it in result.iterations:
        assert it.velocities[..., 0].min() >= 0 and it.velocities[..., 0].max() <= 0.5
        assert np.abs(it.velocities[..., 1]).max() <= 1.0


def test_warm_start_joins_the_first_iteration_and_shifts():
    first, _, _ = run()
    warm = first.shifted(4)
    np.testing.assert_array_equal(warm[:7], first.velocities[4:])
    np.testing.assert_array_equal(warm[7:], np.repeat(first.velocities[-1:], 4, axis=0))
    model, scorer = SpyModel(), EndpointScorer()
    again = CEM(CEMConfig(iterations=1, samples=32)).plan(model, FRAME, np.array([0.9, 0.7]), scorer,
                                                         warm_start=first.velocities)
    assert model.batches == [33]
    assert again.cost <= first.cost + 1e-12  # the previous winner is among the candidates


def test_frames_of_the_winner_and_bad_inputs():
    result, _, _ = run(iterations=2)
    assert result.rgb.shape == (11, 4, 4, 3) and result.rgb[5, 0, 0, 0] == 5
    with pytest.raises(PlanningError, match="elites"):
        CEMConfig(samples=4, elites=5)
    with pytest.raises(PlanningError, match="init"):
        CEMConfig(init="zeros")  # type: ignore[arg-type]
    with pytest.raises(PlanningError, match="context"):
        CEM().plan(SpyModel(), np.zeros((8, 8, 3), np.uint8), np.zeros(2), EndpointScorer())

    class Broken(EndpointScorer):
        def score(self, imagination, goal_state):
            return np.zeros(3)

    with pytest.raises(PlanningError, match="shape"):
        CEM().plan(SpyModel(), FRAME, np.zeros(2), Broken())


def test_world_model_adapter_scales_positions_and_ignores_velocities():
    from types import SimpleNamespace

    from navwm_cli.planning import WorldModelAdapter

    seen = {}

    class FakeWorldModel:
        image_size = 4
        cfg = SimpleNamespace(data=SimpleNamespace(normalize=True, sampling="uniform", stride=2, horizon=11, context=1),
                              robot=SimpleNamespace(fps=4.0, max_v=0.5, max_w=1.0))

        def imagine(self, context, actions, steps=1, seed=0, mean=False):
            seen.update(actions=actions, steps=steps, seed=seed, mean=mean)
            return {"rgb": np.zeros((len(actions), 11, 4, 4, 3), np.uint8), "depth": None, "latents": None}

    with pytest.raises(PlanningError, match="action_scale"):
        WorldModelAdapter(FakeWorldModel())
    adapter = WorldModelAdapter(FakeWorldModel(), steps=2, action_scale=0.25)
    assert adapter.dt == 0.5 and adapter.horizon == 11 and adapter.max_w == 1.0
    actions = np.ones((3, 11, 4), np.float32)
    adapter.imagine(np.zeros((3, 1, 4, 4, 3), np.uint8), actions, velocities=None, seed=7)
    np.testing.assert_allclose(seen["actions"][..., :2], 4.0)
    np.testing.assert_allclose(seen["actions"][..., 2:], 1.0)
    assert seen["steps"] == 2 and seen["seed"] == 7 and actions[0, 0, 0] == 1.0  # the caller's array is untouched
    assert seen["mean"] is False
    WorldModelAdapter(FakeWorldModel(), action_scale=0.25, mean=True).imagine(np.zeros((1, 1, 4, 4, 3), np.uint8), actions[:1])
    assert seen["mean"] is True


def test_context_depth_reaches_the_model_only_when_given():
    """RGB-D models get the observations' depth (aligned with the padded context); depth-free fakes get nothing."""
    seen = {}

    class DepthModel(SpyModel):
        context_frames = 2

        def imagine(self, context, actions, velocities=None, seed=0, **kw):
            seen.update(kw)
            n = len(actions)
            return {"rgb": np.zeros((n, 11, 4, 4, 3), np.uint8), "depth": None, "latents": None}

    scorer = EndpointScorer()
    CEM(CEMConfig(iterations=1)).plan(DepthModel(), FRAME, np.zeros(2), scorer)
    assert seen == {}
    depth = np.full((4, 4), 1.5, np.float32)
    CEM(CEMConfig(iterations=1, samples=6)).plan(DepthModel(), FRAME, np.zeros(2), scorer, context_depth=depth)
    assert seen["context_depth"].shape == (6, 2, 4, 4) and np.all(seen["context_depth"] == 1.5)  # padded to Tc = 2
    with pytest.raises(PlanningError, match="context_depth must be"):
        CEM().plan(DepthModel(), FRAME, np.zeros(2), scorer, context_depth=np.zeros((3, 3)))


class RankScorer(EndpointScorer):
    """The endpoint distance rank-normalised within its batch: every batch's best costs 0."""

    batch_relative = True

    def score(self, imagination, goal_state):
        d = super().score(imagination, goal_state)
        return np.argsort(np.argsort(d, kind="stable"), kind="stable") / max(1, len(d) - 1)


class SoftmaxScorer(EndpointScorer):
    """The paper's text cost shape: 1 - softmax(-distance / tau) over the batch's candidates."""

    batch_relative = True

    def score(self, imagination, goal_state):
        logits = -super().score(imagination, goal_state) / 0.05
        p = np.exp(logits - logits.max())
        return 1.0 - p / p.sum()


@pytest.mark.parametrize("scorer_cls", [RankScorer, SoftmaxScorer])
def test_a_batch_relative_cost_is_decided_inside_the_final_batch(scorer_cls):
    """Costs of different batches are not comparable when each batch normalises its own: the plan
    is the final batch's best (which holds the re-scored incumbent), not the first batch's."""
    goal = np.array([0.9, 0.7])
    scorer = scorer_cls()
    relative = CEM(CEMConfig(iterations=4)).plan(SpyModel(), FRAME, scorer.encode_goal(goal), scorer)
    last = relative.iterations[-1]
    np.testing.assert_array_equal(relative.velocities, last.velocities[int(np.argmin(last.costs))])
    first = relative.iterations[0]
    first_best = first.velocities[int(np.argmin(first.costs))]
    distance = lambda v: np.linalg.norm(v_end(v) - goal)  # noqa: E731
    assert distance(relative.velocities) < 0.5 * distance(first_best)  # the search's progress is kept
    assert distance(relative.velocities) < 0.1


def v_end(velocities: np.ndarray) -> np.ndarray:
    from navwm_cli.motion import integrate_unicycle

    return integrate_unicycle(velocities[None], SpyModel.dt)[0, -1, :2]


def test_the_winners_frames_do_not_hold_the_whole_batch():
    result, _, _ = run(iterations=2)
    assert result.rgb.base is None or result.rgb.base.nbytes == result.rgb.nbytes  # a copy, not a view of (N, ...)
