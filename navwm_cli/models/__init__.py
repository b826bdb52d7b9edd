"""World models: ``unet3d`` (the paper's one-step video model) and ``cdit`` (NWM's baseline).

``WORLD_MODELS`` maps a preset name to its config; ``build_model`` builds from a preset name, a
config, or a config dict (as stored in a checkpoint), with keyword overrides::

    model = build_model("unet3d-tiny", in_channels=64)
    again = build_model(model.config.to_dict())

Each model class has ``kind``: ``"one-step-video"`` (all L frames in one pass) or
``"autoregressive-frame"`` (one frame per pass, rolled out by the caller).
"""

from __future__ import annotations

from typing import Any

from torch import nn

from navwm_cli.models import cdit, unet3d
from navwm_cli.models.cdit import CDiT, CDiTConfig
from navwm_cli.models.common import ModelConfig, ModelError, count_parameters
from navwm_cli.models.unet3d import UNet3D, UNet3DConfig

WORLD_MODELS: dict[str, ModelConfig] = {**unet3d.PRESETS, **cdit.PRESETS}

MODEL_CLASSES: dict[str, type[nn.Module]] = {"unet3d": UNet3D, "cdit": CDiT}


def build_model(name_or_config: str | ModelConfig | dict[str, Any], **overrides: Any) -> nn.Module:
    """Build a world model from a preset name, a config, or a config dict; overrides replace fields."""
    if isinstance(name_or_config, str):
        if name_or_config not in WORLD_MODELS:
            raise ModelError(f"unknown world model {name_or_config!r}; known: {sorted(WORLD_MODELS)}")
        config = WORLD_MODELS[name_or_config]
    elif isinstance(name_or_config, dict):
        config = ModelConfig.from_dict(name_or_config)
    elif isinstance(name_or_config, ModelConfig):
        config = name_or_config
    else:
        raise ModelError(f"expected a preset name, config or dict, got {type(name_or_config).__name__}")
    if overrides:
        config = config.replace(**overrides)
    return MODEL_CLASSES[config.arch](config)


__all__ = [
    "MODEL_CLASSES",
    "WORLD_MODELS",
    "CDiT",
    "CDiTConfig",
    "ModelConfig",
    "ModelError",
    "UNet3D",
    "UNet3DConfig",
    "build_model",
    "count_parameters",
]
