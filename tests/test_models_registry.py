"""World-model presets: parameter counts, config round trips, unknown keys, validation messages."""

from __future__ import annotations

import json

import pytest
import torch

from navwm_cli.models import (
    WORLD_MODELS,
    CDiTConfig,
    ModelConfig,
    ModelError,
    UNet3DConfig,
    build_model,
    count_parameters,
)


def params_on_meta(name: str, **overrides) -> int:
    with torch.device("meta"):  # no memory, no init cost
        return count_parameters(build_model(name, **overrides))


def test_registry_holds_both_kinds():
    kinds = {build_model(n).kind for n in ("unet3d-tiny", "cdit-tiny")}
    assert kinds == {"one-step-video", "autoregressive-frame"}
    assert {f"{a}-{s}" for a in ("unet3d", "cdit") for s in ("tiny", "small", "paper")} <= set(WORLD_MODELS)


def test_paper_preset_matches_now_parameter_count():
    n = params_on_meta("unet3d-paper")
    assert abs(n - 175.7e6) / 175.7e6 < 0.02, n


@pytest.mark.parametrize(("size", "low", "high"), [("tiny", 1.5e6, 3e6), ("small", 15e6, 25e6)])
def test_small_presets_are_their_advertised_size(size, low, high):
    assert low < params_on_meta(f"unet3d-{size}") < high


def test_cpu_fast_preset_is_the_cpu_preset_narrowed_without_attention():
    """unet3d-cpu-fast is what its training run built: unet3d-cpu with the overrides its README lists."""
    narrowed = WORLD_MODELS["unet3d-cpu"].replace(channels=(8, 16, 32), attention_levels=(False, False, False),
                                                   norm_groups=4)
    assert WORLD_MODELS["unet3d-cpu-fast"] == narrowed
    assert params_on_meta("unet3d-cpu-fast", in_channels=64, prior_channels=80) < params_on_meta(
        "unet3d-cpu", in_channels=64, prior_channels=80) / 3


def test_cpu_fast_preset_attends_only_in_its_mid_block():
    """What its comment and model card say: no attention at any level, one layer in the mid block."""
    with torch.device("meta"):
        model = build_model("unet3d-cpu-fast", in_channels=64, prior_channels=80)
    attending = sorted(name for name, m in model.named_modules() if getattr(m, "spatial", None) is not None)
    assert attending == ["mid.0"]
    assert model.mid[0].temporal is not None and hasattr(model.mid[0].spatial, "cross_attn")


@pytest.mark.parametrize("size", ["tiny", "small", "paper"])
def test_cdit_matches_unet3d_size(size):
    unet, cdit = params_on_meta(f"unet3d-{size}"), params_on_meta(f"cdit-{size}")
    assert abs(cdit - unet) / unet < 0.10, (unet, cdit)


@pytest.mark.parametrize("name", ["unet3d-tiny", "cdit-tiny"])
def test_config_round_trip_rebuilds_the_same_architecture(name):
    model = build_model(name, in_channels=6)
    d = json.loads(json.dumps(model.config.to_dict()))  # as a checkpoint stores it
    assert d["arch"] == name.split("-")[0]
    assert ModelConfig.from_dict(d) == model.config
    rebuilt = build_model(d)
    shapes = {k: v.shape for k, v in model.state_dict().items()}
    assert shapes == {k: v.shape for k, v in rebuilt.state_dict().items()}
    rebuilt.load_state_dict(model.state_dict())


def test_unknown_config_keys_are_rejected_by_name():
    d = WORLD_MODELS["unet3d-tiny"].to_dict()
    d["chanels"] = [1, 2]
    with pytest.raises(ModelError, match="chanels"):
        ModelConfig.from_dict(d)
    with pytest.raises(ModelError, match="patch"):
        build_model("unet3d-tiny", patch=2)
    with pytest.raises(ModelError, match="'nope'"):
        ModelConfig.from_dict({"arch": "nope"})
    with pytest.raises(ModelError, match="unet3d-huge"):
        build_model("unet3d-huge")
    with pytest.raises(ModelError, match="not 'cdit'"):
        CDiTConfig.from_dict(WORLD_MODELS["unet3d-tiny"].to_dict())


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: UNet3DConfig(channels=(32, 64, 128), attention_levels=(True, True)),
         "got 3 channel levels and 2 attention flags"),
        (lambda: UNet3DConfig(channels=(32, 48), attention_levels=(True, True), norm_groups=32),
         "norm_groups=32 does not divide level channels 48"),
        (lambda: UNet3DConfig(heads=3), "heads=3 does not divide attention channels 128"),
        (lambda: CDiTConfig(input_size=15, patch_size=2), "patch_size=2 does not divide input_size=15"),
        (lambda: CDiTConfig(hidden_size=100, heads=16), "heads=16 does not divide hidden_size=100"),
    ],
)
def test_validation_errors_name_both_values(make, message):
    with pytest.raises(ModelError, match=message):
        make()
