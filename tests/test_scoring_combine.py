"""WeightedScorer: weighted sums of scorers with mixed goals, and the three normalisations."""

from __future__ import annotations

import numpy as np
import pytest

from navwm_cli.scoring import Imagination, ScorerError, WeightedScorer
from navwm_cli.scoring.combine import normalise
from navwm_cli.scoring.latent_l2 import LatentL2Scorer
from navwm_cli.scoring.point import PointScorer

from .helpers import imagination


def _case(n: int = 5, seed: int = 0):
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, (n, 2, 8, 8, 3), dtype=np.uint8)
    wp = np.concatenate([rng.uniform(-2, 2, (n, 2, 2)), np.zeros((n, 2, 1))], axis=2)
    return Imagination(rgb, wp, np.zeros(3)), rgb[0, -1].copy()


def test_weighted_sum_of_mixed_goals():
    im, goal_image = _case()
    img, pt = LatentL2Scorer(), PointScorer(obstacle_weight=0.0)
    goal_point = np.array([1.0, -1.0])
    c_img = img.score(im, img.encode_goal(goal_image))
    c_pt = pt.score(im, pt.encode_goal(goal_point))
    combo = WeightedScorer([(img, 2.0, img.encode_goal(goal_image)), (pt, 0.5, pt.encode_goal(goal_point))])
    assert not combo.batch_relative
    np.testing.assert_allclose(combo.score(im), 2.0 * c_img + 0.5 * c_pt, rtol=1e-12)
    np.testing.assert_allclose(combo.parts(im), np.stack([c_img, c_pt]), rtol=1e-12)
    same = WeightedScorer.from_goals([(img, 2.0, goal_image), (pt, 0.5, goal_point)])
    np.testing.assert_allclose(same.score(im, same.encode_goal()), combo.score(im), rtol=1e-12)


def test_normalisations():
    c = np.array([3.0, 1.0, 2.0, 1.0, 10.0])
    np.testing.assert_allclose(normalise(c, "none"), c)
    np.testing.assert_allclose(normalise(c, "rank"), [3 / 4, 0.5 / 4, 2 / 4, 0.5 / 4, 1.0])  # the tie shares rank 0.5
    z = normalise(c, "zscore")
    assert z.mean() == pytest.approx(0.0, abs=1e-12) and z.std() == pytest.approx(1.0)
    np.testing.assert_array_equal(normalise(np.full(4, 7.0), "zscore"), np.zeros(4))
    np.testing.assert_array_equal(normalise(np.array([5.0]), "rank"), [0.0])


def test_per_term_normalisation_makes_the_combination_batch_relative():
    im, goal_image = _case()
    img, pt = LatentL2Scorer(), PointScorer(obstacle_weight=0.0)
    gi, gp = img.encode_goal(goal_image), pt.encode_goal([1.0, -1.0])
    combo = WeightedScorer([(img, 1.0, gi, "rank"), (pt, 1.0, gp)], normalize="zscore")
    assert combo.batch_relative
    want = normalise(img.score(im, gi), "rank") + normalise(pt.score(im, gp), "zscore")
    np.testing.assert_allclose(combo.score(im), want, rtol=1e-12)
    assert WeightedScorer([(img, 1.0, gi)], normalize="z-score").terms[0][3] == "zscore"


def test_bad_terms_are_named():
    im, _ = _case()
    img = LatentL2Scorer()
    with pytest.raises(ScorerError, match="at least one"):
        WeightedScorer([])
    with pytest.raises(ScorerError, match=r"term 0 \('latent-l2'\) weight must be a finite number, got nan"):
        WeightedScorer([(img, float("nan"), None)])
    with pytest.raises(ScorerError, match="normalize must be one of"):
        WeightedScorer([(img, 1.0, None)], normalize="softmax")
    with pytest.raises(ScorerError, match=r"term 1 must be \(scorer, weight\[, goal_state\[, normalize\]\]\)"):
        WeightedScorer([(img, 1.0, None), (img,)])

    class Broken:
        scorer_id = "broken"

        def score(self, imagination, goal_state):
            return np.array([np.inf] * len(imagination))

    with pytest.raises(ScorerError, match="'broken' returned non-finite costs"):
        WeightedScorer([(Broken(), 1.0, None)]).score(im)


def test_a_copied_weighted_scorer_still_scores_the_planners_goal():
    """navwm serve deep-copies a scorer per session: the planner-goal marker must survive copying."""
    import copy
    import pickle

    from navwm_cli.planning.command import WEIGHT_FREE_IMAGE_SCORER, resolve_scorer
    from navwm_cli.scoring.combine import PLANNER_GOAL

    assert copy.deepcopy(PLANNER_GOAL) is PLANNER_GOAL and pickle.loads(pickle.dumps(PLANNER_GOAL)) is PLANNER_GOAL
    scorer = resolve_scorer(WEIGHT_FREE_IMAGE_SCORER, "image")
    twin = copy.deepcopy(scorer)
    goal = np.full((32, 32, 3), 120, np.uint8)
    rng = np.random.default_rng(0)
    im = imagination(rng.integers(0, 255, (4, 11, 32, 32, 3), dtype=np.uint8), depth=rng.uniform(0.3, 3, (4, 11, 32, 32)))
    np.testing.assert_array_equal(twin.score(im, twin.encode_goal(goal)), scorer.score(im, scorer.encode_goal(goal)))
