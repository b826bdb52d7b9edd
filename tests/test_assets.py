"""The shipped assets (``navwm_cli/assets/*/``): they load, and say what made them without the
build machine's filesystem (scene names, the collection command, run-relative checkpoints)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

ASSETS = Path(__file__).resolve().parent.parent / "navwm_cli" / "assets"
NAMES = sorted(p.name for p in ASSETS.iterdir() if (p / "model.safetensors").is_file())
# an absolute path in prose: a slash-rooted path of two or more parts ('/v1/plan' is a route, not a file)
ABSOLUTE = re.compile(r"(?<![\w.:/])/(?:work|home|root|tmp|Users|mnt|data|runs|opt|srv|var)/\S*")


def _strings(value):
    if isinstance(value, str):
        yield value
    elif isinstance(value, dict):
        for v in value.values():
            yield from _strings(v)
    elif isinstance(value, list):
        for v in value:
            yield from _strings(v)


def test_every_asset_is_checked():
    assert NAMES == ["critic-apartments", "gnm-tiny-apartments", "textimage-tiny-apartments", "unet3d-cpu-apartments",
                     "unet3d-cpu-composite-apartments", "unet3d-cpu-distilled-apartments", "unet3d-cpu-fast-apartments",
                     "unet3d-cpu-rgb-apartments"]


@pytest.mark.parametrize("name", NAMES)
def test_an_asset_records_no_absolute_path(name):
    for path in sorted((ASSETS / name).iterdir()):
        if path.suffix == ".json":
            bad = [s for s in _strings(json.loads(path.read_text())) if s.startswith("/") or ABSOLUTE.search(s)]
            assert not bad, f"{path.name}: {bad[:3]}"
        elif path.suffix in (".md", ".jsonl"):
            assert not ABSOLUTE.search(path.read_text()), f"{path.name}: {ABSOLUTE.search(path.read_text())[0]}"


@pytest.mark.parametrize("name", NAMES)
def test_an_asset_says_which_scenes_command_and_step_made_it(name):
    config = json.loads((ASSETS / name / "config.json").read_text())
    card = (ASSETS / name / "MODEL_CARD.md").read_text()
    assert config["collected_with"].startswith(("navwm collect --scenes ", "navwm language train --scenes ",
                                                "navwm critic collect --scenes "))
    assert config["exported_from"] == f"runs/{config['exported_from'].split('/')[1]}/checkpoints/step_{config['step']:08d}"
    assert f"step {config['step']} of the run `runs/" in card and "apartment-10 to apartment-29" in card
    assert "(not recorded)" not in card


def test_the_shipped_models_load():
    from navwm_cli.world.model import WorldModel
    from navwm_cli.world.policy import GoalNetwork

    for name, parameters in (("unet3d-cpu-apartments", 1_410_640), ("unet3d-cpu-composite-apartments", 1_410_640),
                             ("unet3d-cpu-fast-apartments", 261_152), ("unet3d-cpu-distilled-apartments", 261_152),
                             ("unet3d-cpu-rgb-apartments", 1_407_552)):
        wm = WorldModel.from_checkpoint(f"shipped:{name}")
        assert sum(p.numel() for p in wm.model.parameters()) == parameters, name
        assert wm.composite == (name == "unet3d-cpu-composite-apartments"), name
        assert wm.needs_depth == (name != "unet3d-cpu-rgb-apartments"), name  # the RGB-only one: a floor prior
    rgb = WorldModel.from_checkpoint("shipped:unet3d-cpu-rgb-apartments")
    assert (rgb.image_size, rgb.codec.with_depth, rgb.geometric_prior) == ("48x64", False, True)
    assert GoalNetwork.from_checkpoint("shipped:gnm-tiny-apartments") is not None
    from navwm_cli.world.textimage import TextImageEncoder

    encoder = TextImageEncoder.from_checkpoint("shipped:textimage-tiny-apartments")
    assert sum(p.numel() for p in encoder.model.parameters()) == 537_057
    from navwm_cli.world.critic import Critic

    critic = Critic.from_checkpoint()  # the shipped one, the critic scorer's default
    assert sum(p.numel() for p in critic.model.parameters()) == 1_250_122
    assert critic.text_encoder_spec == "shipped:textimage-tiny-apartments"
