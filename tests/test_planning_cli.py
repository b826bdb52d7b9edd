"""`navwm plan` end to end through the real entry point: the oracle in a scene, and a tiny checkpoint."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from navwm_cli.scoring.base import GoalScorer, Imagination

from .helpers import EndpointScorer, train_tiny


class LastFrameL2(GoalScorer):
    """Image goal: pixel MSE of the last imagined frame (registered for these tests only)."""

    scorer_id, goal_kind = "test-l2", "image"

    def encode_goal(self, goal):
        self.check_goal(goal)
        return np.asarray(goal, np.float32)

    def score(self, imagination: Imagination, goal_state):
        return ((imagination.rgb[:, -1].astype(np.float32) - goal_state) ** 2).mean(axis=(1, 2, 3))


def navwm_plan(args: list[str], capsys) -> tuple[int, str, str]:
    """Run `navwm plan ...` through navwm_cli.cli.app.main with the test scorers registered."""
    from navwm_cli import plugins
    from navwm_cli.cli import app as app_module
    scorers = plugins.get_registry().scorers
    scorers.setdefault("test-l2", LastFrameL2)
    scorers.setdefault("test-endpoint", EndpointScorer)
    code = 0
    try:
        app_module.main(["plan", *args])
    except SystemExit as exc:
        code = int(exc.code or 0)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_plan_with_the_oracle_json_and_picture(tmp_path, capsys):
    code, out, err = navwm_plan(["--checkpoint", "oracle", "--scene", "apartment-7", "--pose", "4.5,2.0,0.0",
                                 "--goal-point", "1.0,0.5", "--scorer", "test-endpoint", "--samples", "8",
                                 "--iterations", "2", "--out", str(tmp_path), "--json"], capsys)
    assert code == 0, err
    result = json.loads(out)
    assert np.asarray(result["velocities"]).shape == (11, 2) and np.asarray(result["waypoints"]).shape == (11, 3)
    assert len(result["iteration_best_costs"]) == 2 and result["scorer"] == "test-endpoint"
    assert Image.open(tmp_path / "plan.png").size[0] == 2 * 200
    assert json.loads((tmp_path / "plan.json").read_text())["cost"] == result["cost"]


def test_plan_errors_are_one_line(tmp_path, capsys):
    code, _, err = navwm_plan(["--checkpoint", "oracle", "--scene", "apartment-7", "--pose", "4.5,2.0,0.0",
                               "--goal-point", "1,0", "--scorer", "nope", "--out", str(tmp_path)], capsys)
    assert code == 1 and "'nope' is not registered" in err and "test-endpoint (point)" in err
    code, _, err = navwm_plan(["--checkpoint", "oracle", "--goal-point", "1,0", "--scorer", "test-endpoint",
                               "--out", str(tmp_path)], capsys)
    assert code == 1 and "--scene" in err
    code, _, err = navwm_plan(["--checkpoint", "oracle", "--scene", "apartment-7", "--pose", "4.5,2.0,0.0",
                               "--goal-point", "1,0", "--goal-text", "the sofa", "--out", str(tmp_path)], capsys)
    assert code == 1 and "exactly one" in err
    code, _, err = navwm_plan(["--checkpoint", "oracle", "--scene", "apartment-7", "--pose", "4.5,2.0",
                               "--goal-point", "1,0", "--scorer", "test-endpoint", "--out", str(tmp_path)], capsys)
    assert code == 1 and "--pose" in err and "3" in err
    code, _, err = navwm_plan(["--checkpoint", "oracle", "--scene", "apartment-7", "--pose", "4.5,2.0,0.0",
                               "--goal-point", "1,0", "--scorer", "point:center=2 + revisit", "--out", str(tmp_path)],
                              capsys)
    assert code == 1 and "scorer 'point': option center=2 is not valid: expected a number in (0, 1]" in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


def tiny_dataset(root, spacing: float = 0.1):
    """One 16-frame 32 px RGB-D trajectory at ``root``, ``metric_waypoint_spacing`` = ``spacing``."""
    from navwm_cli.data import format as fmt

    rng = np.random.default_rng(0)
    T = 16
    poses = np.stack([np.arange(T) * 0.1, np.zeros(T), np.zeros(T)], axis=1)
    fmt.write_trajectory(root / "ds", "traj_0", rng.integers(0, 255, (T, 32, 32, 3), dtype=np.uint8), poses,
                         rng.uniform(0.5, 3, (T, 32, 32)).astype(np.float32))
    fmt.DatasetInfo(fps=4.0, metric_waypoint_spacing=spacing, image_size=[32, 32], source="test").write(root / "ds")
    fmt.write_splits(root / "ds", {"train": ["traj_0"], "test": []})
    return root / "ds"


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    """A random-weights unet3d trained for one step on a 32 px synthetic dataset."""
    root = tmp_path_factory.mktemp("plan-ckpt")
    train_tiny(tiny_dataset(root), root / "run", "train.ckpt_every=1")
    return root


def test_plan_with_a_tiny_checkpoint_and_an_image_goal(tiny_checkpoint, tmp_path, capsys):
    now, goal = tmp_path / "now.png", tmp_path / "goal.png"
    Image.fromarray(np.full((48, 48, 3), 90, np.uint8)).save(now)  # resized to the model's 32 px
    Image.fromarray(np.full((48, 48, 3), 160, np.uint8)).save(goal)
    args = ["--checkpoint", str(tiny_checkpoint / "run"), "--image", str(now), "--goal-image", str(goal),
            "--scorer", "test-l2", "--samples", "6", "--iterations", "2", "--out", str(tmp_path / "o"), "--seed", "1"]
    code, out, err = navwm_plan(args, capsys)
    assert code == 0, err
    assert "best cost" in out and len([ln for ln in out.splitlines() if ln.strip()[:1].isdigit()]) == 11
    code, out_again, _ = navwm_plan([*args, "--json"], capsys)
    again = json.loads(out_again)
    assert again["iterations"] == 2 and len(again["iteration_best_costs"]) == 2
    assert again["elites"] == 4  # min(4, samples) unless --elites
    assert again["mean"] is True  # posterior means by default; --wm-sample samples
    code, out_elites, _ = navwm_plan([*args, "--elites", "2", "--json"], capsys)
    assert code == 0 and json.loads(out_elites)["elites"] == 2
    code, _, err = navwm_plan([*args, "--elites", "7"], capsys)
    assert code != 0 and "elites must be between 1 and samples (6), got 7" in err
    code, out_repeat, _ = navwm_plan([*args, "--json"], capsys)
    assert json.loads(out_repeat)["velocities"] == again["velocities"]  # seeded: the same plan


def test_a_model_trained_on_normalised_actions_plans_in_metres(tmp_path, capsys):
    """data.normalize=true: the checkpoint records its data's metric_waypoint_spacing, load_world_model
    reads it, and the model is given the planned waypoints divided by it."""
    from navwm_cli.motion import waypoints_to_actions
    from navwm_cli.planning.cem import CEM, CEMConfig
    from navwm_cli.planning.models import load_world_model

    run = train_tiny(tiny_dataset(tmp_path, spacing=0.25), tmp_path / "run", "train.ckpt_every=1",
                     "data.normalize=true")
    adapter = load_world_model(run)
    assert adapter.action_scale == 0.25
    seen = []
    imagine = adapter.world_model.imagine
    adapter.world_model.imagine = lambda context, actions, **kw: seen.append(actions) or imagine(context, actions, **kw)
    result = CEM(CEMConfig(samples=4, iterations=1)).plan(adapter, np.zeros((32, 32, 3), np.uint8),
                                                          np.zeros((32, 32, 3), np.float32), LastFrameL2())
    best = int(np.argmin(result.iterations[0].costs))
    expected = waypoints_to_actions(result.iterations[0].waypoints[best:best + 1], scale=0.25)[0]  # (L, 4)
    np.testing.assert_allclose(seen[0][best], expected, atol=1e-5)
    assert np.abs(seen[0][..., :2]).max() > 1.5 * np.abs(result.iterations[0].waypoints[..., :2]).max()
    now = tmp_path / "now.png"
    Image.fromarray(np.full((32, 32, 3), 90, np.uint8)).save(now)
    code, out, err = navwm_plan(["--checkpoint", str(run), "--image", str(now), "--goal-image", str(now),
                                 "--scorer", "test-l2", "--samples", "4", "--iterations", "1",
                                 "--out", str(tmp_path / "o"), "--json"], capsys)
    assert code == 0 and len(json.loads(out)["waypoints"]) == 11, err


def test_plan_with_the_shipped_model_out_of_the_box(tmp_path, capsys):
    """The README's command: the shipped RGB-D model, an image goal, the default scorer (no weights to
    download) and search. Without --depth `shipped` is the RGB-only model, and says so; the RGB-D model
    named without --depth is one line saying to pass it."""
    from navwm_cli.planning.command import WEIGHT_FREE_IMAGE_SCORER

    now, goal, depth = tmp_path / "now.png", tmp_path / "goal.png", tmp_path / "now.npy"
    Image.fromarray(np.full((64, 64, 3), 90, np.uint8)).save(now)
    Image.fromarray(np.full((64, 64, 3), 160, np.uint8)).save(goal)
    np.save(depth, np.full((64, 64), 2.0, np.float32))
    args = ["--checkpoint", "shipped", "--image", str(now), "--goal-image", str(goal), "--out", str(tmp_path / "o")]
    code, out, err = navwm_plan([*args, "--json"], capsys)
    assert code == 0 and json.loads(out)["checkpoint"] == "shipped:unet3d-cpu-rgb-apartments", err
    assert "`shipped` is the shipped RGB-only model" in err
    code, _, err = navwm_plan([*args[:1], "shipped:unet3d-cpu-apartments", *args[2:]], capsys)
    assert code == 1 and "pass --depth FILE" in err and len(err.strip().splitlines()) == 1, err
    code, out, err = navwm_plan([*args, "--depth", str(depth), "--json"], capsys)
    assert code == 0, err
    result = json.loads(out)
    assert result["checkpoint"] == "shipped"
    assert result["scorer"] == str(WEIGHT_FREE_IMAGE_SCORER)
    assert (result["samples"], result["iterations"], result["elites"], result["mean"]) == (16, 2, 4, True)


def test_plan_observes_the_current_depth_before_its_one_step(tmp_path, capsys):
    """`navwm plan` hands the scorer the current frame and depth first, as an episode's first plan step:
    the RGB-only model imagines no depth, so only the observed one can make a wall 0.3 m ahead cost."""
    now, goal = tmp_path / "now.png", tmp_path / "goal.png"
    Image.fromarray(np.full((48, 64, 3), 90, np.uint8)).save(now)
    Image.fromarray(np.full((48, 64, 3), 160, np.uint8)).save(goal)
    costs = {}
    for name, metres in (("wall", 0.3), ("open", 5.0)):
        np.save(tmp_path / f"{name}.npy", np.full((48, 64), metres, np.float32))
        code, out, err = navwm_plan(["--checkpoint", "shipped:unet3d-cpu-rgb-apartments", "--image", str(now),
                                     "--depth", str(tmp_path / f"{name}.npy"), "--goal-image", str(goal),
                                     "--scorer", "latent-l2:pool=8 + 20*clearance:depth=seen", "--out",
                                     str(tmp_path / name), "--json"], capsys)
        assert code == 0, err
        costs[name] = json.loads(out)["cost"]
    # The best plan turns away from the wall, and still pays for the first frames that face it.
    assert costs["wall"] > costs["open"] + 2.0, costs
