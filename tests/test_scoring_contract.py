"""The shared ``GoalScorer`` contract, run against every scorer class navwm can see.

Which classes: every scorer in the plugin registry (``plugins.get_registry().scorers``: navwm's
built-ins and any installed third-party plugin, e.g. the example plugin's ``colour-hist``), plus
``navwm_cli.scoring.builtin.SCORERS`` directly.

How a class is built here (the convention a plugin author follows):

- ``cls.for_tests(tmp_path)`` when the class defines it: a classmethod that writes tiny or random
  weights under ``tmp_path`` (a ``pathlib.Path``) and loads them through the scorer's *real*
  loading code, returning an instance. No downloads, seconds on a CPU. Scorers without weights
  may simply return ``cls()``;
- otherwise ``cls()``.

What a scorer must do, on N candidates of L imagined 32 x 32 frames (``Imagination`` with rgb,
waypoints, pose, metric depth of 2-5 m and the current frame):

- ``score(imagination, encode_goal(goal))`` is a float array of shape (N,), all finite;
- a candidate that reaches the goal costs less than every random candidate: for an image goal,
  its imagined frames are the goal image; for a point goal, its trajectory ends on the goal
  point. For a text goal, a random-weight model cannot be asked to recognise anything, so the
  class supplies the pair itself: a classmethod ``contract_example(rng, height, width) ->
  (goal_text, matching_frame (H, W, 3) uint8)`` for which its ``for_tests`` scorer is known to
  prefer ``matching_frame``; without one, only this check is skipped, and says so;
- scoring the candidates in chunks gives the same costs as all at once (relative 1e-5), unless
  the scorer's ``batch_relative`` is True (a class attribute, or set per instance);
- ``score`` leaves the imagination's arrays unchanged, and gives the same costs when called again.

Episode terms (``goal_kind = "any"``: ``clearance``, ``revisit``, ``avoid-seen``) are registered the
same way and pass the same checks, with no goal (so not the goal-reaching one).
"""

from __future__ import annotations

import numpy as np
import pytest

from navwm_cli import plugins
from navwm_cli.scoring import GOAL_KINDS, Imagination
from navwm_cli.scoring.builtin import SCORERS

N, L, H, W = 6, 3, 32, 32
POSE = np.array([1.0, -0.5, 0.3])  # the current pose in the odometry frame


def _scorer_classes() -> list[type]:
    classes = list(plugins.get_registry().scorers.values())
    plugins.reset()  # tests start from a fresh plugin state (conftest)
    seen, out = set(), []
    for cls in [*classes, *SCORERS]:
        key = (cls.__module__, cls.__qualname__)
        if key not in seen:
            seen.add(key)
            out.append(cls)
    return out


CLASSES = _scorer_classes()


def build(cls: type, tmp_path) -> object:
    if hasattr(cls, "for_tests"):
        return cls.for_tests(tmp_path)
    try:
        return cls()
    except Exception as exc:
        pytest.fail(f"{cls.__module__}.{cls.__qualname__} has no for_tests(tmp_path) classmethod and cls() failed: "
                    f"{exc.__class__.__name__}: {exc}", pytrace=False)


def _odom_to_robot(xy: np.ndarray) -> np.ndarray:
    x, y, yaw = POSE
    d = xy - np.array([x, y])
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])


def case(cls: type, seed: int = 0) -> tuple[Imagination, object]:
    """(imagination, goal) where candidate 0 reaches the goal and the others are random."""
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, (N, L, H, W, 3), dtype=np.uint8)
    waypoints = np.concatenate([rng.uniform(-2, 2, (N, L, 2)), rng.uniform(-np.pi, np.pi, (N, L, 1))], axis=2)
    depth = rng.uniform(2.0, 5.0, (N, L, H, W)).astype(np.float32)
    kind = cls.goal_kind
    if kind == "image":
        ys, xs = np.mgrid[0:H, 0:W]
        goal = np.stack([ys * 255 // (H - 1), xs * 255 // (W - 1), np.full_like(ys, 90)], axis=-1).astype(np.uint8)
        rgb[0] = goal
    elif kind == "point":
        goal = np.array([2.5, 0.5])
        waypoints[0, -1, :2] = _odom_to_robot(goal)
        near = 1 + np.flatnonzero(np.linalg.norm(waypoints[1:, -1, :2] - waypoints[0, -1, :2], axis=1) < 0.5)
        waypoints[near, -1, 0] += 1.0  # random ends at least 0.5 m away from the goal
    elif kind == "text":
        if not hasattr(cls, "contract_example"):
            goal = "a red sofa"
        else:
            goal, frame = cls.contract_example(rng, H, W)
            rgb[0] = frame
    elif kind == "any":
        goal = None  # an episode term ignores the goal
    else:
        raise AssertionError(f"{cls.__name__}.goal_kind {kind!r} is not one of {GOAL_KINDS}")
    return Imagination(rgb, waypoints, POSE.copy(), depth, None, rgb[0, 0].copy()), goal


def ids(cls: type) -> str:
    return str(getattr(cls, "scorer_id", cls.__name__))


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """``built(cls)``: one test instance per class for the whole module (some take seconds to build)."""
    cache: dict[type, object] = {}

    def get(cls: type) -> object:
        if cls not in cache:
            cache[cls] = build(cls, tmp_path_factory.mktemp("scorer"))
        return cache[cls]

    return get


pytestmark = pytest.mark.parametrize("cls", CLASSES, ids=[ids(c) for c in CLASSES])


def test_declares_id_and_goal_kind(cls):
    assert isinstance(cls.scorer_id, str) and cls.scorer_id
    assert cls.goal_kind in (*GOAL_KINDS, "any")


def test_costs_are_finite_with_shape_n(cls, built):
    scorer = built(cls)
    imagination, goal = case(cls)
    costs = scorer.score(imagination, scorer.encode_goal(goal))
    assert isinstance(costs, np.ndarray) and costs.shape == (N,), getattr(costs, "shape", type(costs))
    assert np.issubdtype(costs.dtype, np.floating) and np.isfinite(costs).all(), costs


def test_reaching_the_goal_costs_less_than_random(cls, built):
    if cls.goal_kind == "any":
        pytest.skip(f"{cls.__name__} is an episode term: it has no goal")
    if cls.goal_kind == "text" and not hasattr(cls, "contract_example"):
        pytest.skip(f"{cls.__name__} defines no contract_example(rng, height, width) for its text goal")
    scorer = built(cls)
    imagination, goal = case(cls, seed=1)
    costs = scorer.score(imagination, scorer.encode_goal(goal))
    assert (costs[0] < costs[1:]).all(), f"goal-reaching candidate {costs[0]} vs random ones {costs[1:]}"


def test_chunked_scoring_equals_unchunked(cls, built):
    scorer = built(cls)
    if getattr(scorer, "batch_relative", False):  # an instance may decide (e.g. by its cost option)
        pytest.skip(f"{cls.__name__} is batch_relative: its costs depend on the whole batch")
    imagination, goal = case(cls)
    state = scorer.encode_goal(goal)
    whole = scorer.score(imagination, state)
    chunks = np.concatenate([scorer.score(imagination.take(slice(a, b)), state) for a, b in [(0, 1), (1, 4), (4, N)]])
    np.testing.assert_allclose(chunks, whole, rtol=1e-5, atol=1e-9)
    picked = np.array([5, 0, 3])
    np.testing.assert_allclose(scorer.score(imagination.take(picked), state), whole[picked], rtol=1e-5, atol=1e-9)


def test_score_is_pure(cls, built):
    scorer = built(cls)
    imagination, goal = case(cls)
    before = {k: np.copy(getattr(imagination, k)) for k in ("rgb", "waypoints", "pose", "depth", "current")}
    state = scorer.encode_goal(goal)
    first = scorer.score(imagination, state)
    for k, v in before.items():
        np.testing.assert_array_equal(getattr(imagination, k), v, err_msg=f"score() changed imagination.{k}")
    np.testing.assert_allclose(scorer.score(imagination, scorer.encode_goal(goal)), first, rtol=1e-6, atol=1e-12)
