"""navwm-depth: DepthAnything loads tiny random checkpoints offline; point-da composes it with point."""

from __future__ import annotations

import importlib.metadata as md
from dataclasses import fields

import numpy as np
import pytest
import torch
from navwm_depth import DEPTH_OPTIONS, DepthAnything, ModelNotFoundError, PointDepthAnythingScorer, register_scorers
from navwm_depth.depth_anything import network_input_size
from navwm_depth.testing import NET

from navwm_cli.scoring.base import Imagination, ScorerError


def frames(n: int, h: int, w: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, size=(n, h, w, 3), dtype=np.uint8)


def reference_raw(folder, rgb: np.ndarray) -> np.ndarray:
    """The model's output through the real (PIL) image processor, resized back to the input."""
    from transformers import AutoImageProcessor, AutoModelForDepthEstimation

    processor = AutoImageProcessor.from_pretrained(folder, local_files_only=True)
    model = AutoModelForDepthEstimation.from_pretrained(folder, local_files_only=True).eval()
    with torch.no_grad():
        pred = model(**processor(images=list(rgb), return_tensors="pt")).predicted_depth  # (N, h, w)
        pred = torch.nn.functional.interpolate(pred[:, None], size=rgb.shape[1:3], mode="bilinear")[:, 0]
    return pred.numpy()


def test_predict_gives_finite_positive_depth_at_the_input_size(tiny_depth):
    da = DepthAnything(model_path=tiny_depth, device="cpu", batch_size=2)
    assert not da.metric
    depth = da.predict(frames(3, 40, 56))
    assert depth.shape == (3, 40, 56) and depth.dtype == np.float32
    assert np.isfinite(depth).all() and (depth >= da.min_depth).all() and (depth <= da.max_depth).all()
    # any leading axes: (N, L, H, W, 3) -> (N, L, H, W), the same values as frame by frame
    stacked = frames(6, 28, 28, seed=1).reshape(2, 3, 28, 28, 3)
    np.testing.assert_allclose(da(stacked), da.predict(stacked.reshape(6, 28, 28, 3)).reshape(2, 3, 28, 28), rtol=1e-5)


def test_network_output_matches_the_model_through_its_own_processor(tiny_depth):
    da = DepthAnything(model_path=tiny_depth, device="cpu")
    rgb = frames(2, NET, NET, seed=2)  # already at the network size: preprocessing is exact
    ours, theirs = da.raw(rgb), reference_raw(tiny_depth, rgb)
    assert np.ptp(theirs) > 1e-4
    np.testing.assert_allclose(ours, theirs, rtol=1e-4, atol=1e-5)


def test_network_input_size_follows_dpts_processor(tiny_depth):
    from transformers import AutoImageProcessor

    processor = AutoImageProcessor.from_pretrained(tiny_depth, local_files_only=True)
    for h, w in [(40, 56), (64, 64), (30, 90), (120, 80)]:
        got = processor(images=[frames(1, h, w)[0]], return_tensors="pt")["pixel_values"].shape[-2:]
        assert network_input_size(h, w, (NET, NET), True, 14) == tuple(got), (h, w)


def test_relative_output_is_converted_as_affine_inverse_depth(tiny_depth):
    da = DepthAnything(model_path=tiny_depth, device="cpu", scale=2.0, shift=0.1, max_depth=50.0, min_depth=0.01)
    rgb = frames(2, 32, 32, seed=3)
    disparity = da.raw(rgb)
    expected = np.clip(1 / np.maximum(2.0 * disparity + 0.1, 1 / 50.0), 0.01, 50.0)
    np.testing.assert_allclose(da.predict(rgb), expected, rtol=1e-5)


def test_calibrate_recovers_scale_and_shift(tiny_depth):
    da = DepthAnything(model_path=tiny_depth, device="cpu", max_depth=1e3, min_depth=1e-3)
    rgb = frames(2, 32, 32, seed=4)
    disparity = da.raw(rgb)
    inverse = 3.0 * (disparity - disparity.min()) / np.ptp(disparity) + 0.2  # positive, metres^-1
    scale, shift = da.calibrate(rgb, 1.0 / inverse)
    np.testing.assert_allclose(scale * disparity + shift, inverse, rtol=1e-4)
    np.testing.assert_allclose(da.predict(rgb), 1.0 / inverse, rtol=1e-4)


def test_metric_checkpoint_gives_metres_directly(tiny_metric_depth):
    da = DepthAnything(model_path=tiny_metric_depth, device="cpu")
    assert da.metric and da.max_depth == 10.0
    rgb = frames(2, NET, NET, seed=5)
    np.testing.assert_allclose(da.predict(rgb), np.clip(reference_raw(tiny_metric_depth, rgb), da.min_depth, 10.0),
                               rtol=1e-4, atol=1e-5)


def test_missing_model_is_named(tmp_path):
    with pytest.raises(ModelNotFoundError, match="does not exist"):
        DepthAnything(model_path=tmp_path / "nope")
    with pytest.raises(ModelNotFoundError) as err:
        DepthAnything(cache_dir=tmp_path / "cache")
    assert "depth-anything/Depth-Anything-V2-Small-hf" in str(err.value) and str(tmp_path / "cache") in str(err.value)
    assert isinstance(err.value, ScorerError)


def test_hook_registers_point_da():
    got: list[type] = []
    register_scorers(got.append)
    assert [(c.scorer_id, c.goal_kind) for c in got] == [("point-da", "point")]


def test_installed_plugin_is_loaded_by_navwm():
    try:
        md.distribution("navwm-depth")
    except md.PackageNotFoundError:
        pytest.skip("navwm-depth is not installed (pip install -e plugins/navwm-depth)")
    from navwm_cli import plugins

    plugins.reset()
    try:
        assert plugins.get_registry().scorers["point-da"] is PointDepthAnythingScorer
    finally:
        plugins.reset()


def test_point_da_scores_with_depth_anything_as_the_depth_source(tiny_depth):
    scorer = PointDepthAnythingScorer(model_path=str(tiny_depth), device="cpu")
    assert isinstance(scorer.depth, DepthAnything)
    calls: list[tuple[int, ...]] = []
    predict = scorer.depth.predict

    def spy(rgb):
        calls.append(np.shape(rgb))
        return predict(rgb)

    scorer.depth.predict = spy  # type: ignore[method-assign]
    n, horizon = 4, 3
    waypoints = np.zeros((n, horizon, 3))
    waypoints[..., 0] = np.linspace(0.2, 0.6, horizon)
    waypoints[:, :, 1] = np.arange(n)[:, None] * 0.2
    im = Imagination(rgb=frames(n * horizon, 32, 32).reshape(n, horizon, 32, 32, 3), waypoints=waypoints,
                     pose=np.zeros(3))
    costs = scorer.score(im, scorer.encode_goal(np.array([1.0, 0.0])))
    assert costs.shape == (n,) and np.isfinite(costs).all()
    assert calls or scorer.depth.predict is not spy, "point-da should take its depth from DepthAnything"


def test_point_da_options_are_typed_and_split_between_depth_and_point(tiny_depth):
    from navwm_cli.scoring.point import PointScorer

    scorer = PointDepthAnythingScorer(model_path=tiny_depth, device="cpu", min_clearance=0.3, memory=False,
                                      max_depth=8.0)
    assert scorer.point.options == PointScorer.Options(min_clearance=0.3, memory=False)
    assert scorer.depth.max_depth == 8.0 and set(DEPTH_OPTIONS).isdisjoint(f.name for f in fields(PointScorer.Options))
    assert {f.name for f in fields(PointDepthAnythingScorer.Options)} == {
        *(f.name for f in fields(PointScorer.Options)), *DEPTH_OPTIONS}


@pytest.mark.parametrize(("spec", "message"), [
    ("point-da:min_depth=abc", "scorer 'point-da': option min_depth=abc is not valid: expected a number > 0"),
    ("point-da:memory=maybe", "scorer 'point-da': option memory=maybe is not valid: expected true or false"),
    ("point-da:dtype=int8", "scorer 'point-da': option dtype=int8 is not valid: expected one of float32, float16, "
                            "bfloat16"),
    ("point-da:colour=red", "scorer 'point-da': unknown option colour=red; its options are: distance_weight,"),
])
def test_a_bad_point_da_value_is_one_error_before_any_model_loads(spec, message):
    from navwm_cli.plugins import get_registry
    from navwm_cli.scoring.spec import build_scorer

    with pytest.raises(ScorerError) as err:  # no model_path: it would fail to load if it got that far
        build_scorer(spec, "point", get_registry().scorers)
    assert str(err.value).startswith(message), str(err.value)


def test_point_da_maps_what_it_observes(tiny_depth):
    from navwm_cli.sim.robot import RobotConfig

    scorer = PointDepthAnythingScorer(model_path=str(tiny_depth), device="cpu", depth_source="provider")
    wall = np.full((32, 32), 1.0)  # the camera's own depth: a wall 1 m ahead
    scorer.observe(frames(1, 32, 32)[0], wall, np.zeros(3), RobotConfig())
    # depth_source="provider": the map comes from Depth-Anything's estimate, not the camera's depth
    estimated = scorer.point.map
    expected = type(estimated)()
    expected.integrate(scorer.depth.predict(frames(1, 32, 32))[0], np.zeros(3), RobotConfig())
    np.testing.assert_array_equal(estimated.occupied, expected.occupied)
    from_camera = type(estimated)()
    from_camera.integrate(wall, np.zeros(3), RobotConfig())
    assert from_camera.occupied.any() and not np.array_equal(from_camera.occupied, estimated.occupied)
    scorer.reset()
    assert not scorer.point.map.occupied.any()
