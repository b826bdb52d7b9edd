"""The ``GoalScorer`` contract as a library: what navwm's own test runs, for a plugin author's tests too.

::

    from navwm_cli.testing import check_scorer

    def test_my_scorer_keeps_the_contract(tmp_path):
        check_scorer(MyScorer, tmp_path=tmp_path)

:func:`check_scorer` builds the scorer, runs every check below on N candidates of L imagined
32 x 32 frames and raises ``AssertionError`` naming the scorer, the check and what was wrong. It
returns a :class:`ContractResult` listing the checks that passed and the ones that did not apply
(with the reason), so a test can report them. Each check is also a function of its own
(``check_declaration``, ``check_options``, ``check_costs``, ``check_goal_is_cheapest``,
``check_chunking``, ``check_purity``) for a test that wants one per case.

How a class is built (the convention a plugin author follows):

- ``cls.for_tests(tmp_path)`` when the class defines it: a classmethod that writes tiny or random
  weights under ``tmp_path`` (a ``pathlib.Path``) and loads them through the scorer's *real*
  loading code, returning an instance. No downloads, seconds on a CPU;
- otherwise ``cls()``.

``check_scorer`` also takes a zero-argument factory (``lambda: MyScorer(bins=4)``) or an instance.

The checks:

- *declaration*: ``scorer_id`` is a non-empty string, ``goal_kind`` one of ``image``, ``text``,
  ``point`` (or ``any`` for an episode term); a scorer of several kinds (``goal_kinds``) is checked
  once per kind, bound to it, and its results are named ``costs (text)`` and so on;
- *options*: where the class declares ``Options``, a frozen :class:`~navwm_cli.scoring.ScorerOptions`
  dataclass whose defaults are valid; an unknown option and a value of the wrong type (``abc``
  for a number or a flag, a value outside ``choices``) are each one ``ScorerError`` naming the
  scorer, the option and the value. Without ``Options``, its options are its constructor's keyword
  arguments, and one it does not take is one ``ScorerError`` naming the scorer and the option;
- *costs*: ``score(imagination, encode_goal(goal))`` is a float array of shape (N,), all finite;
- *goal is cheapest*: a candidate that reaches the goal costs less than every random candidate.
  For an image goal its imagined frames are the goal image; for a point goal its trajectory ends
  on the goal point. For a text goal a random-weight model cannot be asked to recognise
  anything, so the class supplies the pair itself: a classmethod ``contract_example(rng, height,
  width) -> (goal_text, matching_frame (H, W, 3) uint8)`` for which its ``for_tests`` scorer is
  known to prefer ``matching_frame`` (or pass ``example=(text, frame)``); without one this check
  does not apply. Episode terms have no goal, so it does not apply to them either;
- *chunking*: scoring the candidates in chunks, or a picked subset, gives the same costs as all at
  once (relative 1e-5), unless the scorer's ``batch_relative`` is True (a class attribute, or set
  per instance);
- *purity*: ``score`` leaves the imagination's arrays unchanged, and gives the same costs when
  called again.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from navwm_cli.scoring.base import GOAL_KINDS, Imagination, ScorerError, bind_goal_kind, kinds_of

N, L, H, W = 6, 3, 32, 32  # candidates, horizon, frame height and width of the contract's imaginations
POSE = np.array([1.0, -0.5, 0.3])  # the current pose in the odometry frame
CHECKS = ("declaration", "options", "costs", "goal_is_cheapest", "chunking", "purity")
BAD_VALUE = "not-a-value"  # what the options check gives a number, a flag or a choice

TextExample = tuple[str, np.ndarray]


@dataclass
class ContractResult:
    """What :func:`check_scorer` ran: the checks that passed, and those that did not apply, with why."""

    scorer_id: str
    passed: list[str] = field(default_factory=list)
    not_applicable: dict[str, str] = field(default_factory=dict)


def build_for_contract(cls: type, tmp_path: str | os.PathLike[str]) -> Any:
    """An instance of ``cls`` to check: ``cls.for_tests(tmp_path)`` where it is defined, else ``cls()``."""
    if hasattr(cls, "for_tests"):
        return cls.for_tests(Path(tmp_path))
    try:
        return cls()
    except Exception as exc:
        raise AssertionError(f"{cls.__module__}.{cls.__qualname__} has no for_tests(tmp_path) classmethod and cls() "
                             f"failed: {exc.__class__.__name__}: {exc}") from exc


def _odom_to_robot(xy: np.ndarray) -> np.ndarray:
    x, y, yaw = POSE
    d = xy - np.array([x, y])
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])


def contract_case(goal_kind: str, seed: int = 0, example: TextExample | None = None) -> tuple[Imagination, Any]:
    """(imagination, goal) where candidate 0 reaches the goal and the other N - 1 are random.

    ``example`` is a text goal's (sentence, matching frame); without one the sentence is
    ``"a red sofa"`` and candidate 0 is as random as the others.
    """
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, (N, L, H, W, 3), dtype=np.uint8)  # (N, L, H, W, 3)
    waypoints = np.concatenate([rng.uniform(-2, 2, (N, L, 2)), rng.uniform(-np.pi, np.pi, (N, L, 1))], axis=2)
    depth = rng.uniform(2.0, 5.0, (N, L, H, W)).astype(np.float32)  # (N, L, H, W) metres
    goal: Any
    if goal_kind == "image":
        ys, xs = np.mgrid[0:H, 0:W]
        goal = np.stack([ys * 255 // (H - 1), xs * 255 // (W - 1), np.full_like(ys, 90)], axis=-1).astype(np.uint8)
        rgb[0] = goal
    elif goal_kind == "point":
        goal = np.array([2.5, 0.5])
        waypoints[0, -1, :2] = _odom_to_robot(goal)
        near = 1 + np.flatnonzero(np.linalg.norm(waypoints[1:, -1, :2] - waypoints[0, -1, :2], axis=1) < 0.5)
        waypoints[near, -1, 0] += 1.0  # random ends at least 0.5 m away from the goal
    elif goal_kind == "text":
        goal = "a red sofa"
        if example is not None:
            goal, frame = example
            rgb[0] = frame
    elif goal_kind == "any":
        goal = None  # an episode term ignores the goal
    else:
        raise AssertionError(f"goal_kind {goal_kind!r} is not one of {(*GOAL_KINDS, 'any')}")
    return Imagination(rgb, waypoints, POSE.copy(), depth, None, rgb[0, 0].copy()), goal


def _name(scorer: Any) -> str:
    return f"scorer {getattr(scorer, 'scorer_id', type(scorer).__name__)!r}"


def _fail(scorer: Any, check: str, detail: str) -> AssertionError:
    return AssertionError(f"{_name(scorer)} fails the navwm scorer contract ({check}): {detail}")


def _costs(scorer: Any, imagination: Imagination, goal_state: Any, check: str) -> np.ndarray:
    costs = scorer.score(imagination, goal_state)
    if not isinstance(costs, np.ndarray):
        raise _fail(scorer, check, f"score() returned {type(costs).__name__}, not a numpy array")
    return costs


# The checks ----------------------------------------------------------------------------------------


def check_declaration(scorer: Any) -> None:
    """``scorer_id`` a non-empty string; ``goal_kind`` one of image, text, point or any (a class or an instance)."""
    sid = getattr(scorer, "scorer_id", None)
    if not isinstance(sid, str) or not sid:
        raise _fail(scorer, "declaration", f"scorer_id must be a non-empty string, got {sid!r}")
    kind = getattr(scorer, "goal_kind", None)
    if kind not in (*GOAL_KINDS, "any"):
        raise _fail(scorer, "declaration", f"goal_kind must be one of {(*GOAL_KINDS, 'any')}, got {kind!r}")


def check_options(cls: type) -> None:
    """``cls.Options`` (where declared) builds with its defaults and refuses bad values naming scorer, option, value;
    without ``Options``, an ``ID:key=value`` option its constructor does not take is refused with one error
    naming the scorer and the option (:func:`check_constructor_options`)."""
    from navwm_cli.scoring.options import ScorerOptions, describe

    options = getattr(cls, "Options", None)
    if options is None:
        check_constructor_options(cls)
        return
    if not (isinstance(options, type) and issubclass(options, ScorerOptions) and dataclasses.is_dataclass(options)):
        raise _fail(cls, "options", "Options must be a dataclass subclassing navwm_cli.scoring.ScorerOptions")
    if not options.__dataclass_params__.frozen:  # type: ignore[attr-defined]
        raise _fail(cls, "options", "Options must be frozen (@dataclass(frozen=True))")
    try:
        options()
        infos = describe(options)
    except (ScorerError, TypeError) as exc:
        raise _fail(cls, "options", f"the defaults of Options do not build: {exc}") from exc
    sid = str(getattr(cls, "scorer_id", ""))
    _expect_refusal(cls, options, {"no_such_option": "1"}, ("no_such_option", sid))
    for info in infos:
        f = next(f for f in dataclasses.fields(options) if f.name == info.name)
        if info.type.startswith("str") and not f.metadata.get("choices"):
            continue  # any string is a valid value
        _expect_refusal(cls, options, {info.name: BAD_VALUE}, (sid, info.name, BAD_VALUE))


def check_constructor_options(cls: type) -> None:
    """A scorer without ``Options``: its ``ID:key=value`` options reach its constructor as keyword arguments
    (``scoring.spec.instantiate``, as the command line builds it), so an option it does not take must come
    back as one :class:`ScorerError` naming the scorer and the option, not another exception. A constructor
    that takes any keyword (``**kwargs``) checks its own options."""
    from navwm_cli.scoring.spec import instantiate

    sid = str(getattr(cls, "scorer_id", ""))
    try:
        instantiate(cls, {"no_such_option": "1"})
    except ScorerError as exc:
        if sid not in str(exc) or "no_such_option" not in str(exc):
            raise _fail(cls, "options", f"the error for the unknown option no_such_option=1 does not name the scorer "
                                        f"and the option: {exc}") from exc
    except Exception as exc:
        raise _fail(cls, "options", f"the unknown option no_such_option=1 raised {type(exc).__name__}: {exc} "
                                    "(expected one ScorerError naming the scorer and the option)") from exc


def _expect_refusal(cls: type, options: Any, raw: dict[str, str], named: tuple[str, ...]) -> None:
    given = ",".join(f"{k}={v}" for k, v in raw.items())
    try:
        options.parse(raw)
    except ScorerError as exc:
        missing = [word for word in named if word not in str(exc)]
        if missing:
            raise _fail(cls, "options", f"the error for {given} does not name {missing}: {exc} (a GoalScorer "
                                        "subclass's Options name it; otherwise set Options.owner)") from exc
        return
    except Exception as exc:
        raise _fail(cls, "options", f"{given} raised {exc.__class__.__name__}: {exc}, not a ScorerError") from exc
    raise _fail(cls, "options", f"{given} was accepted")


def check_costs(scorer: Any, example: TextExample | None = None) -> None:
    """Costs of shape (N,), floating point and finite."""
    imagination, goal = contract_case(scorer.goal_kind, example=example)
    costs = _costs(scorer, imagination, scorer.encode_goal(goal), "costs")
    if costs.shape != (N,):
        raise _fail(scorer, "costs", f"costs have shape {costs.shape} for {N} candidates, expected ({N},)")
    if not np.issubdtype(costs.dtype, np.floating) or not np.isfinite(costs).all():
        raise _fail(scorer, "costs", f"costs must be finite floats, got {costs.dtype} {costs}")


def check_goal_is_cheapest(scorer: Any, example: TextExample) -> None:
    """The candidate that reaches the goal costs less than each random one (``example`` for a text goal)."""
    imagination, goal = contract_case(scorer.goal_kind, seed=1, example=example)
    costs = _costs(scorer, imagination, scorer.encode_goal(goal), "goal_is_cheapest")
    if not (costs[0] < costs[1:]).all():
        raise _fail(scorer, "goal_is_cheapest", f"the goal-reaching candidate costs {costs[0]}, random ones "
                                                f"{costs[1:]}: it must cost less than every one")


def check_chunking(scorer: Any, example: TextExample | None = None) -> None:
    """Chunks and a picked subset of the candidates cost what they cost in the whole batch."""
    imagination, goal = contract_case(scorer.goal_kind, example=example)
    state = scorer.encode_goal(goal)
    whole = _costs(scorer, imagination, state, "chunking")
    chunks = np.concatenate([_costs(scorer, imagination.take(slice(a, b)), state, "chunking")
                             for a, b in [(0, 1), (1, 4), (4, N)]])
    picked = np.array([5, 0, 3])
    subset = _costs(scorer, imagination.take(picked), state, "chunking")
    for what, got, want in (("chunks 0:1, 1:4, 4:6", chunks, whole), ("candidates [5, 0, 3]", subset, whole[picked])):
        if got.shape != want.shape or not np.allclose(got, want, rtol=1e-5, atol=1e-9):
            raise _fail(scorer, "chunking", f"{what} cost {got}, but {want} in the whole batch (a cost that depends "
                                            "on the batch must say batch_relative = True)")


def check_purity(scorer: Any, example: TextExample | None = None) -> None:
    """``score`` changes none of the imagination's arrays and gives the same costs again."""
    imagination, goal = contract_case(scorer.goal_kind, example=example)
    names = ("rgb", "waypoints", "pose", "depth", "current")
    before = {k: np.copy(getattr(imagination, k)) for k in names}
    first = _costs(scorer, imagination, scorer.encode_goal(goal), "purity")
    for k, v in before.items():
        if not np.array_equal(getattr(imagination, k), v):
            raise _fail(scorer, "purity", f"score() changed imagination.{k}")
    again = _costs(scorer, imagination, scorer.encode_goal(goal), "purity")
    if not np.allclose(again, first, rtol=1e-6, atol=1e-12):
        raise _fail(scorer, "purity", f"the same candidates cost {first}, then {again}")


# All of them ---------------------------------------------------------------------------------------


def text_example(scorer: Any, example: TextExample | None = None) -> TextExample | None:
    """The (sentence, matching frame) for a text scorer: ``example``, else its ``contract_example``, else None."""
    if example is not None or not hasattr(scorer, "contract_example"):
        return example
    return scorer.contract_example(np.random.default_rng(1), H, W)


def not_applicable(scorer: Any, check: str, example: TextExample | None = None) -> str | None:
    """Why ``check`` does not apply to ``scorer`` (an instance), or None when it does."""
    kind = getattr(scorer, "goal_kind", None)
    if check == "goal_is_cheapest" and kind == "any":
        return f"{_name(scorer)} is an episode term: it has no goal"
    if check == "goal_is_cheapest" and kind == "text" and text_example(scorer, example) is None:
        return (f"{_name(scorer)} defines no contract_example(rng, height, width) for its text goal "
                "(or pass example=(text, frame))")
    if check == "chunking" and getattr(scorer, "batch_relative", False):
        return f"{_name(scorer)} is batch_relative: its costs depend on the whole batch"
    return None


def run_check(scorer: Any, check: str, example: TextExample | None = None) -> None:
    """Run one of ``CHECKS`` on an instance (the caller has asked :func:`not_applicable` first)."""
    if check == "declaration":
        check_declaration(scorer)
    elif check == "options":
        check_options(type(scorer))
    elif check == "goal_is_cheapest":
        check_goal_is_cheapest(scorer, text_example(scorer, example))  # type: ignore[arg-type]
    else:
        {"costs": check_costs, "chunking": check_chunking, "purity": check_purity}[check](
            scorer, text_example(scorer, example))


@contextlib.contextmanager
def _folder(tmp_path: str | os.PathLike[str] | None) -> Iterator[Path]:
    if tmp_path is not None:
        yield Path(tmp_path)
        return
    with tempfile.TemporaryDirectory(prefix="navwm-contract-") as tmp:
        yield Path(tmp)


def check_scorer(scorer: type | Callable[[], Any] | Any, *, tmp_path: str | os.PathLike[str] | None = None,
                 example: TextExample | None = None, checks: tuple[str, ...] = CHECKS) -> ContractResult:
    """Run the contract (module docstring) on a scorer class, a zero-argument factory or an instance.

    A class is built with ``for_tests(tmp_path)`` (a temporary folder when ``tmp_path`` is None)
    or ``cls()``. Raises ``AssertionError`` at the first check that fails.
    """
    unknown = [c for c in checks if c not in CHECKS]
    if unknown:
        raise ValueError(f"unknown contract checks {unknown}; the checks are {CHECKS}")
    with _folder(tmp_path) as folder:
        if isinstance(scorer, type):
            check_declaration(scorer)
            instance = build_for_contract(scorer, folder)
        elif callable(scorer) and not hasattr(scorer, "score"):
            instance = scorer()
        else:
            instance = scorer
        result = ContractResult(str(getattr(instance, "scorer_id", type(instance).__name__)))
        kinds = kinds_of(instance)
        for kind in kinds:  # a scorer of several goal kinds keeps the contract for each
            bound = bind_goal_kind(instance, kind)
            for check in checks:
                name = check if len(kinds) == 1 else f"{check} ({kind})"
                why = not_applicable(bound, check, example)
                if why is not None:
                    result.not_applicable[name] = why
                    continue
                run_check(bound, check, example)
                result.passed.append(name)
    return result
