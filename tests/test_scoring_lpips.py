"""LPIPS: parity with the reference lpips package, weight loading, and the ``lpips`` scorer."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from navwm_cli.scoring import ScorerError
from navwm_cli.scoring.lpips import (
    LPIPSScorer,
    check_lpips_images,
    find_lpips_weights,
    hub_checkpoints_dir,
    load_lpips,
    lpips_distance,
    lpips_input,
)
from navwm_cli.scoring.lpips_testdata import ALEXNET_FILE, HEADS_FILE, image_pairs, save_lpips_weights
from tests.helpers import imagination

FIXTURE = Path(__file__).parent / "fixtures" / "lpips_reference.json"


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    return save_lpips_weights(tmp_path_factory.mktemp("lpips"), seed=json.loads(FIXTURE.read_text())["seed"])


@pytest.fixture(scope="module")
def net(weights):
    return load_lpips(*weights)


def _ours(net, pair) -> float:
    if pair["uint8"]:
        a, b = lpips_input(pair["a"]), lpips_input(pair["b"])
    else:
        a, b = torch.from_numpy(pair["a"])[None], torch.from_numpy(pair["b"])[None]
    return float(lpips_distance(a, b, net)[0])


def test_parity_with_reference_lpips_package(net):
    """Same weights, same images: navwm's network gives the reference package's numbers."""
    ref = {row["name"]: row["lpips"] for row in json.loads(FIXTURE.read_text())["pairs"]}
    pairs = image_pairs(seed=0)
    assert len(ref) == len(pairs) + 1
    for pair in pairs:
        assert _ours(net, pair) == pytest.approx(ref[pair["name"]], rel=1e-5, abs=1e-7), pair["name"]
    batch = torch.from_numpy(np.stack([pairs[0]["b"], pairs[1]["b"]]))
    got = lpips_distance(batch, torch.from_numpy(pairs[0]["a"])[None], net)  # N against 1 broadcasts
    assert got.shape == (2,)
    assert got.tolist() == pytest.approx(ref["batch-64-near-mid-vs-64-near-a"], rel=1e-5)
    # the comparison has teeth: other weights give other numbers
    assert len({round(v, 6) for k, v in ref.items() if k != "batch-64-near-mid-vs-64-near-a"}) == len(pairs)


def test_other_weights_break_parity(tmp_path):
    other = load_lpips(*save_lpips_weights(tmp_path, seed=1))
    ref = json.loads(FIXTURE.read_text())["pairs"][1]["lpips"]
    assert abs(_ours(other, image_pairs(seed=0)[1]) - ref) > 1e-3


def test_identical_images_are_at_distance_zero_and_distance_is_symmetric(net):
    a, b = (torch.from_numpy(image_pairs()[1][k])[None] for k in ("a", "b"))
    assert float(lpips_distance(a, a, net)[0]) == 0.0
    assert float(lpips_distance(a, b, net)[0]) == pytest.approx(float(lpips_distance(b, a, net)[0]), rel=1e-6)


def test_missing_weights_name_both_files_and_the_directory(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "th"))
    monkeypatch.setattr("navwm_cli.scoring.lpips._lpips_package_weights", lambda: None)
    hub = tmp_path / "th" / "hub" / "checkpoints"
    assert hub_checkpoints_dir() == hub
    with pytest.raises(ScorerError) as err:
        load_lpips()
    msg = str(err.value)
    assert str(hub / ALEXNET_FILE) in msg and str(hub / HEADS_FILE) in msg and "never downloads" in msg
    with pytest.raises(ScorerError, match=r"heads alex\.pth: looked for .*nowhere\.pth"):
        LPIPSScorer(alexnet=tmp_path / "nope.pth", heads=tmp_path / "nowhere.pth")


def test_loads_from_torch_home_hub_checkpoints(tmp_path, monkeypatch, net):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path))
    monkeypatch.setattr("navwm_cli.scoring.lpips._lpips_package_weights", lambda: None)
    save_lpips_weights(tmp_path / "hub" / "checkpoints", seed=0)
    assert find_lpips_weights() == (tmp_path / "hub" / "checkpoints" / ALEXNET_FILE,
                                    tmp_path / "hub" / "checkpoints" / HEADS_FILE)
    pair = image_pairs()[0]
    a, b = torch.from_numpy(pair["a"])[None], torch.from_numpy(pair["b"])[None]
    assert float(lpips_distance(a, b)[0]) == pytest.approx(_ours(net, pair), rel=1e-6)  # default weights path


def test_wrong_files_are_named(tmp_path, weights):
    alex, heads = weights
    with pytest.raises(ScorerError, match=r"alex\.pth is not a torchvision AlexNet checkpoint.*features\.0\.bias"):
        load_lpips(alexnet=heads, heads=heads)
    bad = tmp_path / "bad.pth"
    sd = torch.load(heads, weights_only=True)
    sd["lin2.model.1.weight"] = torch.zeros(1, 7, 1, 1)
    torch.save(sd, bad)
    with pytest.raises(ScorerError, match=r"lin2\.model\.1\.weight has shape \(1, 7, 1, 1\), expected \(1, 384, 1, 1\)"):
        load_lpips(alexnet=alex, heads=bad)
    (tmp_path / "junk.pth").write_bytes(b"not a checkpoint")
    with pytest.raises(ScorerError, match=r"cannot read AlexNet features from .*junk\.pth"):
        load_lpips(alexnet=tmp_path / "junk.pth", heads=heads)


def test_input_checks():
    with pytest.raises(ScorerError, match=r"at least 31x31, got 16x16"):
        check_lpips_images(torch.zeros(1, 3, 16, 16))
    with pytest.raises(ScorerError, match=r"uint8 \(H, W, 3\).*float64"):
        lpips_input(np.zeros((8, 8, 3)))


def test_scorer_last_and_mean_frames(tmp_path, net):
    rng = np.random.default_rng(0)
    goal = rng.integers(0, 256, (32, 32, 3), dtype=np.uint8)
    frames = rng.integers(0, 256, (3, 2, 32, 32, 3), dtype=np.uint8)
    frames[0, -1] = goal
    last = LPIPSScorer.for_tests(tmp_path)
    costs = last.score(imagination(frames), last.encode_goal(goal))
    assert costs.shape == (3,) and costs.dtype == np.float64 and costs[0] < 1e-9 and (costs[1:] > 0.01).all()
    expect = lpips_distance(lpips_input(frames[:, -1]), lpips_input(goal), last.net).numpy()
    np.testing.assert_allclose(costs, expect, rtol=1e-6)
    mean = LPIPSScorer.for_tests(tmp_path, frames="mean", batch_size=2)
    per_frame = [lpips_distance(lpips_input(frames[:, t]), lpips_input(goal), mean.net).numpy() for t in range(2)]
    np.testing.assert_allclose(mean.score(imagination(frames), mean.encode_goal(goal)), np.mean(per_frame, 0), rtol=1e-5)


def test_scorer_options_and_goal_checks(tmp_path):
    with pytest.raises(ScorerError, match=r"scorer 'lpips': option frames=all is not valid: expected one of last, mean"):
        LPIPSScorer.for_tests(tmp_path, frames="all")
    with pytest.raises(ScorerError, match=r"option size=8 is not valid: expected an integer >= 31, or none"):
        LPIPSScorer.for_tests(tmp_path, size=8)
    s = LPIPSScorer.for_tests(tmp_path)
    with pytest.raises(ScorerError, match=r"wants a image goal, got str"):
        s.encode_goal("a red sofa")
    goal = s.encode_goal(np.zeros((32, 32, 3), np.uint8))
    with pytest.raises(ScorerError, match=r"frames are 48x48 but the goal is 32x32; set `size`"):
        s.score(imagination(np.zeros((1, 1, 48, 48, 3), np.uint8)), goal)
    small = LPIPSScorer.for_tests(tmp_path, size=32)  # 16 px frames resized up to 32
    costs = small.score(imagination(np.zeros((2, 1, 16, 16, 3), np.uint8)), small.encode_goal(np.zeros((24, 24, 3), np.uint8)))
    assert costs.shape == (2,) and np.allclose(costs, 0.0)
