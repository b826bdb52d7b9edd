"""Scorer specs: the command line's ``ID:key=value`` form, parsed in one place into typed Options."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from navwm_cli.scoring.base import ScorerError
from navwm_cli.scoring.spec import ScorerSpec, TermSpec, build_scorer


def registry() -> dict[str, type]:
    from navwm_cli.plugins import get_registry

    return get_registry().scorers


def test_a_spec_parses_into_weighted_parts_and_prints_back():
    spec = ScorerSpec.parse("latent-l2:pool=8,frames=mean + 0.4*clearance:min_clearance=0.3+revisit + 2 * avoid-seen")
    assert spec.terms == (TermSpec("latent-l2", 1.0, {"pool": "8", "frames": "mean"}),
                          TermSpec("clearance", 0.4, {"min_clearance": "0.3"}), TermSpec("revisit"),
                          TermSpec("avoid-seen", 2.0))
    assert str(spec) == "latent-l2:pool=8,frames=mean + 0.4*clearance:min_clearance=0.3 + revisit + 2*avoid-seen"
    assert ScorerSpec.parse(str(spec)) == spec
    assert ScorerSpec.parse("lpips:size=1e+2").terms == (TermSpec("lpips", 1.0, {"size": "1e+2"}),)  # not a '+' part


def test_options_are_parsed_as_their_types_and_defaults_fill_the_rest():
    from navwm_cli.scoring.latent_l2 import LatentL2Scorer
    from navwm_cli.scoring.point import PointScorer

    s = build_scorer("latent-l2:pool=8,use_latents=false,frames=min", "image", registry())
    assert s.options == LatentL2Scorer.Options(pool=8, use_latents=False, frames="min")
    p = build_scorer("point:memory=off,obstacle_weight=0,center=1", "point", registry())
    assert p.options == PointScorer.Options(memory=False, obstacle_weight=0.0, center=1.0)
    assert isinstance(p.options.obstacle_weight, float) and p.map is None


@pytest.mark.parametrize(("spec", "message"), [
    ("latent-l2:pool=eight", "scorer 'latent-l2': option pool=eight is not valid: expected an integer >= 1"),
    ("latent-l2:pool=0", "scorer 'latent-l2': option pool=0 is not valid: expected an integer >= 1"),
    ("latent-l2:frames=first", "scorer 'latent-l2': option frames=first is not valid: expected one of last, mean, min"),
    ("latent-l2:pol=8", "scorer 'latent-l2': unknown option pol=8; its options are: pool, frames, factor, use_latents, "
                        "batch_size"),
    ("point:memory=maybe", "scorer 'point': option memory=maybe is not valid: expected true or false"),
    ("point:center=1.5", r"scorer 'point': option center=1.5 is not valid: expected a number in (0, 1]"),
    ("latent-l2 + revisit:radius=-1", "term 'revisit': option radius=-1 is not valid: expected a number > 0"),
    ("latent-l2 + avoid-seen:weight=2", "term 'avoid-seen': unknown option weight=2; its options are: felt"),
    ("latent-l2 + x*revisit", None),  # 'x*revisit' is no part: a weight must be a number
    ("latent-l2:pool", "option 'pool' of latent-l2 is not key=value"),
    ("nope", "'nope' is not registered; registered scorers and terms: "),
    ("point", "'point' scores point goals, but a image goal was given"),
    ("revisit + clearance", "has only episode terms: add a scorer of image goals"),
])
def test_a_bad_spec_names_the_scorer_the_option_the_value_and_what_is_allowed(spec, message):
    with pytest.raises(ScorerError) as err:
        build_scorer(spec, "point" if spec.startswith("point:") else "image", registry())
    if message is not None:
        assert message in str(err.value)


@pytest.mark.parametrize(("spec", "kind", "message"), [
    ("latent-l2:pool=8,revisit=0.05", "image",
     "scorer 'latent-l2': revisit=0.05 is not an option of it; episode terms are parts of the spec of their own: "
     "write '+ 0.05*revisit' after the scorer"),
    ("latent-l2:obstacle_weight=0.4", "image", "write '+ 0.4*clearance' after the scorer"),
    ("distance:min_clearance=0.3", "image", "write '+ clearance:min_clearance=0.3' after the scorer"),
    ("latent-l2:avoid_seen=1", "image", "scorer 'latent-l2': avoid_seen=1 is not an option of it"),
    ("point:revisit_radius=0.5", "point", "write '+ revisit:radius=0.5' after the scorer"),
])
def test_an_episode_term_written_as_a_scorer_option_is_refused_naming_the_part_to_write(spec, kind, message):
    with pytest.raises(ScorerError) as err:
        build_scorer(spec, kind, registry())
    assert message in str(err.value)


def test_a_scorers_own_option_of_a_term_name_stays_its_own():
    point = build_scorer("point:obstacle_weight=0.2,min_clearance=0.3 + 0.1*revisit", "point", registry())
    assert point.terms[0][0].options.obstacle_weight == 0.2 and point.terms[0][0].options.min_clearance == 0.3
    assert point.terms[1][0].scorer_id == "revisit" and point.terms[1][1] == 0.1 and len(point.terms) == 2


def test_a_plugin_scorer_without_options_gets_json_keyword_arguments():
    class Plain:  # a third-party scorer as the example plugin writes one: no base class, no Options
        scorer_id, goal_kind = "plain", "image"

        def __init__(self, bins: int = 8, name: str = "x") -> None:
            self.bins, self.name = bins, name

        def encode_goal(self, goal):
            return goal

        def score(self, imagination, goal_state):
            return np.zeros(len(imagination))

    table = {**registry(), "plain": Plain}
    s = build_scorer("plain:bins=4,name=hist", "image", table)
    assert isinstance(s, Plain) and s.bins == 4 and s.name == "hist"
    combo = build_scorer("plain:bins=4 + 0.5*revisit", "image", table)
    assert combo.terms[0][0].bins == 4 and combo.terms[1][1] == 0.5
    with pytest.raises(ScorerError, match=r"scorer 'plain': revisit=0.5 is not an option of it.*'\+ 0.5\*revisit'"):
        build_scorer("plain:bins=4,revisit=0.5", "image", table)  # not silently taken away from it

    class Revisiting(Plain):  # its constructor names the option: it is its own
        def __init__(self, revisit: float = 0.0) -> None:
            self.revisit = revisit

    assert build_scorer("plain:revisit=0.5", "image", {**table, "plain": Revisiting}).revisit == 0.5
    with pytest.raises(ScorerError, match=r"scorer 'plain': bad options \{'colour': 3\}"):
        build_scorer("plain:colour=3", "image", table)


def test_navwm_plugins_prints_every_scorers_options(monkeypatch):
    from navwm_cli.cli import render
    from navwm_cli.cli.app import app

    result = CliRunner().invoke(app, ["plugins", "--json"])
    assert result.exit_code == 0, result.output
    rows = {r["name"]: r for r in json.loads(result.stdout)}
    options = rows["navwm_builtins"]["options"]
    pool = next(o for o in options["latent-l2"] if o["name"] == "pool")
    assert pool == {"name": "pool", "type": "int", "default": 1, "allowed": "an integer >= 1",
                    "help": "average-pool the latent maps pool x pool before comparing (a coarse layout match)"}
    assert [o["name"] for o in options["revisit"]] == ["radius"] and [o["name"] for o in options["avoid-seen"]] == ["felt"]
    # render's consoles read COLUMNS once, when first imported (by whichever test came first): set the width.
    monkeypatch.setattr(render.out, "width", 250)
    table = CliRunner().invoke(app, ["plugins"])
    assert "scorer options" in table.stdout and "one of last, mean, min" in table.stdout
