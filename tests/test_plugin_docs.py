"""docs/plugins.md's code runs as a plugin author pastes it: its example scorer (with ``Options``) and
a scorer without ``Options`` both pass the contract test the page tells them to paste."""

from __future__ import annotations

import re
import sys
import types
from pathlib import Path

import numpy as np
import pytest

from navwm_cli.scoring import GoalScorer

DOC = Path(__file__).resolve().parents[1] / "docs" / "plugins.md"


def python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", DOC.read_text(encoding="utf-8"), flags=re.DOTALL)


def block_with(text: str) -> str:
    [block] = [b for b in python_blocks() if text in b]
    return block


class PlainScorer(GoalScorer):
    """No ``Options``: the mean absolute pixel difference of the last imagined frame to the goal image."""

    scorer_id, goal_kind = "plain", "image"

    def encode_goal(self, goal):
        return np.asarray(goal, np.float32)

    def score(self, imagination, goal_state):
        return np.abs(imagination.rgb[:, -1].astype(np.float32) - goal_state).mean(axis=(1, 2, 3))


def plugin_module(monkeypatch) -> types.ModuleType:
    """An importable ``my_package.plugin``, empty, as the page's snippets name it."""
    package, plugin = types.ModuleType("my_package"), types.ModuleType("my_package.plugin")
    package.plugin = plugin
    monkeypatch.setitem(sys.modules, "my_package", package)
    monkeypatch.setitem(sys.modules, "my_package.plugin", plugin)
    return plugin


def documented_scorer(monkeypatch) -> type:
    """The page's ``MyScorer``, its code run as the module ``my_package.plugin``."""
    plugin = plugin_module(monkeypatch)
    exec(block_with("class MyScorer(GoalScorer)"), plugin.__dict__)  # the page's own code
    return plugin.MyScorer


@pytest.mark.parametrize("which", ["the page's scorer, with Options", "a scorer without Options"])
def test_the_pasted_contract_test_passes_as_written(which, tmp_path, monkeypatch):
    if "page" in which:
        documented_scorer(monkeypatch)
    else:
        plugin_module(monkeypatch).MyScorer = PlainScorer
    namespace: dict = {"__name__": "test_my_plugin"}
    exec(block_with("def test_my_scorer_keeps_the_navwm_contract"), namespace)
    namespace["test_my_scorer_keeps_the_navwm_contract"](tmp_path)


def test_the_contract_still_fails_a_scorer_without_options_whose_constructor_misbehaves():
    from navwm_cli.testing import check_scorer

    class Strict(PlainScorer):
        scorer_id = "strict"

        def __init__(self, **values):
            if values:
                raise ValueError("no")  # not a ScorerError naming the scorer and the option

    with pytest.raises(AssertionError, match=r"no_such_option=1 raised ValueError"):
        check_scorer(Strict, checks=("options",))


def test_the_documented_options_are_parsed_and_named(monkeypatch):
    from navwm_cli.scoring.base import ScorerError
    from navwm_cli.scoring.spec import instantiate

    cls = documented_scorer(monkeypatch)
    assert instantiate(cls, {"bins": "16"}).options.bins == 16 and cls(bins=4).options.bins == 4
    assert cls.Options.owner == "scorer 'my-id'"
    with pytest.raises(ScorerError, match=r"scorer 'my-id'.*bins"):
        instantiate(cls, {"bins": "0"})
