"""The shared ``GoalScorer`` contract (``navwm_cli.testing``), run against every scorer navwm ships.

Which classes: every scorer and term in the plugin registry (navwm's built-ins and any installed
plugin), ``navwm_cli.scoring.builtin.SCORERS``, the plugins in this checkout's ``plugins/``
(``siglip``, ``clip``, ``blip``, ``point-da``: tiny random weights from their ``testing`` modules,
through ``for_tests``) and the example plugin in ``examples/navwm-example-scorer`` (``colour-hist``).
The plugins and the example are imported from this checkout, not from wherever an installed copy
lives. One test per class and check, so a failure names both.

The second half checks the contract itself: a scorer that breaks each rule is caught.
"""

from __future__ import annotations

import importlib
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from navwm_cli import plugins
from navwm_cli.scoring import GoalScorer, ScorerOptions, option
from navwm_cli.scoring.builtin import SCORERS
from navwm_cli.testing import CHECKS, N, build_for_contract, check_scorer, not_applicable, run_check

REPO = Path(__file__).resolve().parent.parent
CHECKOUT = {  # module -> the folder of this checkout it is imported from
    "navwm_vlm": REPO / "plugins" / "navwm-vlm",
    "navwm_depth": REPO / "plugins" / "navwm-depth",
    "navwm_example_scorer": REPO / "examples" / "navwm-example-scorer",
}
PLUGIN_CLASSES = {"navwm_vlm": ("SigLIPScorer", "CLIPScorer", "BLIPScorer"),
                  "navwm_depth": ("PointDepthAnythingScorer",), "navwm_example_scorer": ("ColourHistogramScorer",)}


def _from_checkout(module: str) -> object:
    """``module`` imported from this checkout's folder (first on sys.path, unless already imported)."""
    folder = str(CHECKOUT[module])
    if module not in sys.modules and folder not in sys.path:
        sys.path.insert(0, folder)
    return importlib.import_module(module)


def _scorer_classes() -> list[type]:
    shipped = [getattr(_from_checkout(m), name) for m, names in PLUGIN_CLASSES.items() for name in names]
    classes = list(plugins.get_registry().scorers.values())
    plugins.reset()  # tests start from a fresh plugin state (conftest)
    seen, out = set(), []
    for cls in [*classes, *SCORERS, *shipped]:
        key = (cls.__module__, cls.__qualname__)
        if key not in seen:
            seen.add(key)
            out.append(cls)
    return out


CLASSES = _scorer_classes()


def test_every_shipped_plugin_and_example_is_checked():
    where = {m: Path(sys.modules[m].__file__).resolve() for m in CHECKOUT}
    for module, folder in CHECKOUT.items():
        assert where[module].is_relative_to(folder), f"{module} came from {where[module]}, not from {folder}"
    ids = {c.scorer_id for c in CLASSES}
    assert {"lpips", "latent-l2", "distance", "point", "clearance", "revisit", "avoid-seen", "siglip", "clip", "blip",
            "point-da", "colour-hist"} <= ids, ids


@pytest.mark.parametrize("cls", CLASSES, ids=[c.scorer_id for c in CLASSES])
def test_every_scorer_declares_typed_options(cls):
    """A bad ``ID:key=value`` is one clear error only where the class declares Options."""
    assert isinstance(getattr(cls, "Options", None), type), f"{cls.__qualname__} declares no Options"


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """``built(cls)``: one test instance per class for the whole module (some take seconds to build)."""
    cache: dict[type, object] = {}

    def get(cls: type) -> object:
        if cls not in cache:
            cache[cls] = build_for_contract(cls, tmp_path_factory.mktemp("scorer"))
        return cache[cls]

    return get


@pytest.mark.parametrize("check", CHECKS)
@pytest.mark.parametrize("cls", CLASSES, ids=[c.scorer_id for c in CLASSES])
def test_contract(cls, check, built):
    scorer = built(cls)
    why = not_applicable(scorer, check)
    if why is not None:
        pytest.skip(why)
    run_check(scorer, check)


# The contract catches what it says it checks ---------------------------------------------------------


class Good(GoalScorer):
    """Distance of the last frame's mean colour to the goal's: keeps every rule."""

    scorer_id, goal_kind = "good", "image"

    @dataclass(frozen=True)
    class Options(ScorerOptions):
        scale: float = option(1.0, "cost multiplier", above=0)
        frames: str = option("last", "which frames", choices=("last",))

    def __init__(self, options: ScorerOptions | None = None, **values: object) -> None:
        self.options = self.make_options(options, values)

    def encode_goal(self, goal: np.ndarray) -> np.ndarray:
        return goal.reshape(-1, 3).mean(axis=0)

    def score(self, imagination, goal_state: np.ndarray) -> np.ndarray:
        means = imagination.rgb[:, -1].reshape(len(imagination), -1, 3).mean(axis=1)  # (N, 3)
        return self.options.scale * np.abs(means - goal_state).sum(axis=1)


class WrongShape(Good):
    def score(self, imagination, goal_state):
        return super().score(imagination, goal_state)[:, None]  # (N, 1)


class NotFinite(Good):
    def score(self, imagination, goal_state):
        costs = super().score(imagination, goal_state)
        costs[-1] = np.nan
        return costs


class PrefersRandom(Good):
    def score(self, imagination, goal_state):
        return -super().score(imagination, goal_state)


class SecretlyBatchRelative(Good):
    def score(self, imagination, goal_state):
        costs = super().score(imagination, goal_state)
        return costs - costs.mean()


class Mutates(Good):
    def score(self, imagination, goal_state):
        imagination.rgb[:, -1] = 0
        return super().score(imagination, goal_state)


class Forgetful(Good):
    calls = 0

    def score(self, imagination, goal_state):
        self.calls += 1
        return super().score(imagination, goal_state) + self.calls


class Nameless:  # Options without GoalScorer: its errors would not say whose option was bad
    scorer_id, goal_kind = "nameless", "image"
    Options = ScorerOptions  # no fields, and its owner is only "scorer"

    def encode_goal(self, goal):
        return goal

    def score(self, imagination, goal_state):
        return np.zeros(len(imagination))


class NoKind(Good):
    goal_kind = "smell"


@pytest.mark.parametrize(("cls", "check", "message"), [
    (WrongShape, "costs", f"costs have shape ({N}, 1) for {N} candidates"),
    (NotFinite, "costs", "costs must be finite floats"),
    (PrefersRandom, "goal_is_cheapest", "the goal-reaching candidate costs"),
    (SecretlyBatchRelative, "chunking", "must say batch_relative = True"),
    (Mutates, "purity", "score() changed imagination.rgb"),
    (Forgetful, "purity", "the same candidates cost"),
    (Nameless, "options", "does not name ['nameless']"),
    (NoKind, "declaration", "goal_kind must be one of"),
])
def test_a_scorer_that_breaks_a_rule_fails_that_check(cls, check, message, tmp_path):
    with pytest.raises(AssertionError) as err:
        check_scorer(cls, tmp_path=tmp_path, checks=(check,))
    text = str(err.value)
    assert f"fails the navwm scorer contract ({check})" in text and message in text, text


def test_a_scorer_that_keeps_every_rule_passes_every_check():
    result = check_scorer(Good)
    assert result.scorer_id == "good" and result.passed == list(CHECKS) and result.not_applicable == {}
    assert check_scorer(lambda: Good(scale=2.0)).passed == list(CHECKS)  # a factory, and an instance
    assert check_scorer(Good(), checks=("costs",)).passed == ["costs"]


def test_options_that_accept_a_bad_value_fail(tmp_path):
    class Lax(Good):
        @dataclass(frozen=True)
        class Options(ScorerOptions):
            frames: str = option("last", "which frames", choices=("last",))

            @classmethod
            def parse(cls, raw):  # ignores what it was given
                return cls()

    with pytest.raises(AssertionError, match=r"\(options\): no_such_option=1 was accepted"):
        check_scorer(Lax, checks=("options",))


def test_what_does_not_apply_is_reported_not_passed():
    class Text(Good):
        scorer_id, goal_kind, batch_relative = "text-good", "text", True

        def encode_goal(self, goal):
            return np.zeros(3)

    result = check_scorer(Text)
    assert set(result.not_applicable) == {"goal_is_cheapest", "chunking"}
    assert "defines no contract_example" in result.not_applicable["goal_is_cheapest"]
    assert result.passed == ["declaration", "options", "costs", "purity"]
    frame = np.full((32, 32, 3), 255, np.uint8)  # an example given: the goal check applies (and this scorer fails it)
    with pytest.raises(AssertionError, match=r"\(goal_is_cheapest\)"):
        check_scorer(Text, example=("a black wall", frame), checks=("goal_is_cheapest",))


def test_a_scorer_that_inherits_its_options_has_errors_that_name_it():
    from navwm_cli.scoring import ScorerError

    class Other(Good):
        scorer_id = "other"

    assert Other.Options is not Good.Options and issubclass(Other.Options, Good.Options)
    with pytest.raises(ScorerError, match=r"^scorer 'other': option scale=abc is not valid: expected a number > 0"):
        Other.Options.parse({"scale": "abc"})
    assert Good.Options.owner == "scorer 'good'" and Other(scale=2.0).options.scale == 2.0


def test_the_example_in_the_plugin_docs_runs(tmp_path):
    """docs/plugins.md's paste-in test, run on the example plugin's scorer."""
    doc = (REPO / "docs" / "plugins.md").read_text()
    block = next(b for b in (part.split("```")[0] for part in doc.split("```python")[1:]) if "check_scorer" in b)
    assert "from my_package.plugin import MyScorer" in block
    code = block.replace("from my_package.plugin import MyScorer",
                         "from navwm_example_scorer import ColourHistogramScorer as MyScorer")
    namespace: dict = {}
    exec(compile(code, "docs/plugins.md", "exec"), namespace)
    namespace["test_my_scorer_keeps_the_navwm_contract"](tmp_path)
