"""The planning section of the configuration and the model registry, through the real entry point."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from navwm_cli.config import Config, PlanningSection, load_config
from navwm_cli.errors import ConfigError
from navwm_cli.planning.registry import ModelSpec, ModelSpecError, checkpoint_dir, load_model, parse_model

from .test_planning_cli import LastFrameL2, navwm_plan, tiny_dataset, train_tiny


def test_the_planning_section_is_the_measured_planner_and_the_one_source_of_it():
    """The planning section (docs/notebook.md, "A search that fits 1.5 s: CEM 16 x 2": 16 x 2, 4 elites, 4
    commands, posterior means) is the one source of every planner default: CEMConfig, MPCConfig, serve, the protocol."""
    from navwm_cli.evaluation.protocol import APARTMENTS_V1
    from navwm_cli.planning.cem import CEMConfig
    from navwm_cli.planning.command import DEFAULT_SCORERS, WEIGHT_FREE_IMAGE_SCORER, WEIGHT_FREE_TEXT_SCORER
    from navwm_cli.planning.defaults import PLANNER
    from navwm_cli.serve.app import ServeConfig

    p = Config().planning
    assert (p.samples, p.iterations, p.elites, p.init, p.execute_steps, p.wm_mean) == (16, 2, 4, "anchor", 4, True)
    assert p.scorers == {"image": "latent-l2:pool=8 + 0.4*clearance:depth=map + 0.05*revisit + avoid-seen + 0.1*follow",
                         "text": "textimage:frames=min + 0.4*clearance + 0.05*revisit + avoid-seen",
                         "point": "point:felt=true"}
    # the protocol writes its scorers out: the recipes it was defined with, whatever the defaults are now
    assert APARTMENTS_V1.scorers == {"image": "latent-l2:pool=8 + 0.4*clearance + 0.05*revisit + avoid-seen",
                                     "language": p.text_scorer, "point": "point"}
    assert p == PLANNER and p.scorers == DEFAULT_SCORERS
    assert (str(WEIGHT_FREE_IMAGE_SCORER), str(WEIGHT_FREE_TEXT_SCORER)) == (p.image_scorer, p.text_scorer)
    c = APARTMENTS_V1.cem
    assert (c.samples, c.iterations, c.elites, APARTMENTS_V1.execute_steps) == (16, 2, 4, 4)
    assert ServeConfig().planning == p
    # one elites rule: CEMConfig's default is the planning section's min(4, samples), as the CLI's
    assert CEMConfig(samples=32).elites == 4 and CEMConfig(samples=3).elites == 3


def test_cem_and_mpc_defaults_are_the_planning_section():
    from navwm_cli.evaluation.navigation import NavigationEval, parse_method
    from navwm_cli.planning.cem import CEMConfig
    from navwm_cli.planning.defaults import cem_config
    from navwm_cli.planning.mpc import MPCConfig
    from navwm_cli.planning.session import PlanSession

    p = Config().planning
    assert CEMConfig() == cem_config(p)
    assert (CEMConfig().samples, CEMConfig().iterations, CEMConfig().elites, CEMConfig().init) == (
        p.samples, p.iterations, p.elites, p.init)
    assert (MPCConfig().execute_steps, MPCConfig().max_steps) == (p.execute_steps, p.max_steps)
    nav = NavigationEval(methods=[parse_method("baseline")])
    assert nav.cem == CEMConfig() and nav.mpc == MPCConfig() and nav.init == p.init
    assert nav.scorers == {"image": p.image_scorer, "point": p.point_scorer, "language": p.text_scorer}
    assert PlanSession(None, None, None, None, None).execute_steps == p.execute_steps


def test_planning_keys_and_values_are_checked_by_name(tmp_path):
    cfg = load_config(None, ["planning.samples=8", "planning.wm_mean=false", "planning.point_scorer=point"])
    assert (cfg.planning.samples, cfg.planning.wm_mean) == (8, False)
    assert cfg.planning.elites_for(3) == 3 and cfg.planning.elites_for(8, 6) == 6
    for override, message in (("planning.sampels=8", "did you mean 'planning.samples'"),
                              ("planning.samples=0", "planning.samples: got 0"),
                              ("planning.wm_mean=maybe", "planning.wm_mean: got 'maybe'"),
                              ("planning.init=zeros", "planning.init: got 'zeros'"),
                              ("planning.image_scorer=' '", "planning.image_scorer")):
        with pytest.raises(ConfigError, match=message):
            load_config(None, [override])
    (tmp_path / "p.yaml").write_text("planning:\n  elites: 2\n  execute_steps: 3\n")
    assert (load_config(tmp_path / "p.yaml").planning.elites, load_config(tmp_path / "p.yaml").planning.execute_steps) == (2, 3)


def test_model_specs_parse_in_one_place():
    assert parse_model("oracle") == ModelSpec("oracle") and parse_model("copy").checkpoint is None
    assert parse_model("shipped:unet3d-cpu-fast-apartments") == ModelSpec("world-model", "shipped:unet3d-cpu-fast-apartments")
    assert parse_model("blind=shipped") == parse_model("blind:shipped") == parse_model("blind=blind:shipped") \
        == ModelSpec("blind", "shipped")
    assert parse_model("policy:shipped:gnm-tiny-apartments") == ModelSpec("policy", "shipped:gnm-tiny-apartments")
    assert str(parse_model("blind:runs/x")) == "blind=runs/x"
    for bad, message in (("blind=", "no checkpoint after blind"), ("blind=warp", "blind takes a checkpoint"),
                         ("", "empty")):
        with pytest.raises(ModelSpecError, match=message):
            parse_model(bad)
    with pytest.raises(ModelSpecError, match=r"--checkpoint 'runs/nowhere': no model there; expected shipped\[:NAME\]"):
        load_model("runs/nowhere")
    with pytest.raises(ModelSpecError, match="give --scene"):
        load_model("oracle")
    with pytest.raises(ModelSpecError, match="a goal network drives by its own waypoints"):
        load_model("policy=shipped:gnm-tiny-apartments")
    warp = load_model("warp")
    assert warp.horizon == 11 and warp.world_model.name == "warp"
    # a file of a checkpoint names its directory
    shipped = checkpoint_dir("shipped")
    assert checkpoint_dir(str(shipped / "config.json")) == checkpoint_dir(str(shipped / "model.safetensors")) == shipped


def _now_and_depth(tmp_path: Path) -> list[str]:
    Image.fromarray(np.full((64, 64, 3), 120, np.uint8)).save(tmp_path / "now.png")
    np.save(tmp_path / "now.npy", np.full((64, 64), 2.0, np.float32))
    return ["--checkpoint", "warp", "--image", str(tmp_path / "now.png"), "--depth", str(tmp_path / "now.npy"),
            "--goal-point", "1.0,0.3", "--out", str(tmp_path / "o"), "--json"]


def test_plan_reads_the_planning_section_and_its_flags_win(tmp_path, capsys):
    base = _now_and_depth(tmp_path)
    code, out, err = navwm_plan([*base, "--set", "planning.samples=6", "--set", "planning.iterations=1"], capsys)
    assert code == 0, err
    result = json.loads(out)
    assert (result["samples"], result["iterations"], result["elites"], result["scorer"]) == (6, 1, 4, "point")
    (tmp_path / "plan.yaml").write_text("planning:\n  samples: 6\n  iterations: 1\n  elites: 2\n  init: random\n")
    code, out, err = navwm_plan([*base, "-c", str(tmp_path / "plan.yaml"), "--samples", "5", "--init", "anchor"], capsys)
    assert code == 0, err
    result = json.loads(out)
    assert (result["samples"], result["iterations"], result["elites"], result["init"]) == (5, 1, 2, "anchor")
    code, _, err = navwm_plan([*base, "--set", "planning.sampels=6"], capsys)
    assert code == 1 and "unknown config key 'planning.sampels'; did you mean 'planning.samples'?" in err
    code, _, err = navwm_plan([*base, "--set", "planning.point_scorer=nope", "--set", "planning.iterations=1"], capsys)
    assert code == 1 and "planning.point_scorer 'nope'" in err and "not registered" in err
    code, _, err = navwm_plan([*base[:-1], "--checkpoint", "runs/nowhere"], capsys)
    assert code == 1 and "no model there; expected shipped[:NAME]" in err


def test_a_model_trained_with_normalize_plans_and_generates_through_the_registry(tmp_path):
    """data.normalize: the registry's model gets the checkpoint's action_scale, so plan and generate
    (which gave the model metres before) both hand it metres / 0.25."""
    from navwm_cli.evaluation.imagine import generate_frames
    from navwm_cli.planning.command import plan_from_files
    from navwm_cli.plugins import get_registry
    from navwm_cli.world.model import WorldModel

    run = train_tiny(tiny_dataset(tmp_path, spacing=0.25), tmp_path / "run", "train.ckpt_every=1", "data.normalize=true")
    assert load_model(str(run)).action_scale == 0.25
    get_registry().scorers.setdefault("test-l2", LastFrameL2)
    seen: list[np.ndarray] = []
    imagine = WorldModel.imagine

    def spy(self, context, actions, **kw):
        seen.append(np.asarray(actions).copy())
        return imagine(self, context, actions, **kw)

    Image.fromarray(np.full((32, 32, 3), 90, np.uint8)).save(tmp_path / "now.png")
    (tmp_path / "waypoints.json").write_text(json.dumps([[0.1 * (k + 1), 0.0, 0.0] for k in range(11)]))
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(WorldModel, "imagine", spy)
        generate_frames(str(run), tmp_path / "gen", image=tmp_path / "now.png", waypoints=tmp_path / "waypoints.json")
        np.testing.assert_allclose(seen[-1][0, :, 0], [0.4 * (k + 1) for k in range(11)], atol=1e-5)  # metres / 0.25
        info = plan_from_files(str(run), tmp_path / "plan", image=tmp_path / "now.png", goal_image=tmp_path / "now.png",
                               scorer_id="test-l2", planning=PlanningSection(samples=4, iterations=1))
    end = np.asarray(info["waypoints"])[-1, :2]
    best = np.argmin(np.abs(seen[-1][:, -1, :2] * 0.25 - end).sum(axis=1))
    np.testing.assert_allclose(seen[-1][best, -1, :2], end / 0.25, atol=1e-3)  # the plan's waypoints, in model units


def test_exports_record_where_they_came_from_as_given_never_an_absolute_path(tmp_path, monkeypatch):
    from navwm_cli.checkpoint import export_checkpoint, source_label

    monkeypatch.chdir(tmp_path)
    out = export_checkpoint("shipped:unet3d-cpu-fast-apartments", tmp_path / "a")
    assert json.loads((out / "config.json").read_text())["exported_from"] == "shipped:unet3d-cpu-fast-apartments"
    assert "- exported from: shipped:unet3d-cpu-fast-apartments" in (out / "MODEL_CARD.md").read_text()
    again = export_checkpoint(Path("a"), tmp_path / "b")  # relative, as given
    assert json.loads((again / "config.json").read_text())["exported_from"] == "a"
    third = export_checkpoint(tmp_path / "b", tmp_path / "c")  # absolute, below the working directory
    assert json.loads((third / "config.json").read_text())["exported_from"] == "b"
    elsewhere = Path("/elsewhere/runs/apt7/checkpoints/step_00000100")
    assert source_label(elsewhere, elsewhere) == "apt7/checkpoints/step_00000100"
    assert not any(str(tmp_path) in (d / "config.json").read_text() for d in (out, again, third))


@pytest.mark.parametrize("command", [["evaluate", "navigation", "--method", "warp"], ["generate", "--checkpoint", "warp"],
                                     ["export", "-o", "x", "--checkpoint", "shipped"], ["serve", "--no-auth"],
                                     ["evaluate", "generation", "--data", "d", "--checkpoint", "shipped"]])
def test_every_planning_command_takes_config_and_set_and_names_a_bad_key(command, tmp_path, capsys):
    from navwm_cli.cli import app as app_module

    with pytest.raises(SystemExit) as exc:
        app_module.main([*command, "--set", "planning.elite=2"])
    assert exc.value.code == 1
    assert "unknown config key 'planning.elite'; did you mean 'planning.elites'?" in capsys.readouterr().err


def test_a_protocol_refuses_a_planning_section_it_would_ignore(capsys):
    from navwm_cli.cli import app as app_module

    with pytest.raises(SystemExit) as exc:
        app_module.main(["evaluate", "navigation", "--protocol", "apartments-v1", "--method", "baseline",
                         "--set", "planning.samples=8"])
    assert exc.value.code == 1 and "--protocol apartments-v1 fixes the planner" in capsys.readouterr().err
