"""Offline model resolution and image preprocessing shared by the transformers scorers.

Nothing here downloads: a model is a local ``save_pretrained`` directory or a model id that is
already in the Hugging Face cache, and ``from_pretrained`` always runs with
``local_files_only=True``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from navwm_cli import hub
from navwm_cli.hub import ModelSource, default_cache_dir, quiet_loading  # noqa: F401  (re-exported)
from navwm_cli.scoring.base import ScorerError


class ModelNotFoundError(ScorerError, hub.ModelNotFoundError):
    """The model directory does not exist, or the model id is not in the local Hugging Face cache."""


# navwm's offline resolver, raising this plugin's own ModelNotFoundError.
resolve_source = functools.partial(hub.resolve_source, error=ModelNotFoundError)
load_pretrained = functools.partial(hub.load_pretrained, error=ModelNotFoundError)
image_processor_dict = functools.partial(hub.image_processor_dict, error=ModelNotFoundError)


_RESAMPLE = {0: "nearest", 1: "bilinear", 2: "bilinear", 3: "bicubic", 4: "bilinear", 5: "bicubic"}


@dataclass(frozen=True)
class ImageTransform:
    """A batched torch version of the CLIP / SigLIP / BLIP image processors (resize, crop, normalise).

    The transformers image processors work image by image through PIL (their fast variants need
    torchvision); a CEM iteration scores hundreds of frames, so this does the same steps on a
    batch tensor, on the scorer's device.
    """

    size: tuple[int, int] | int | None  # (height, width), or the shortest edge, or None: no resize
    crop: tuple[int, int] | None  # centre crop (height, width) after the resize, or None
    mode: str  # interpolation mode for F.interpolate
    rescale: float  # multiplies uint8 values (1/255)
    mean: tuple[float, float, float]
    std: tuple[float, float, float]

    @classmethod
    def from_config(cls, config: dict[str, Any]) -> ImageTransform:
        size: tuple[int, int] | int | None = None
        if config.get("do_resize", True):
            s = config.get("size") or {}
            if isinstance(s, int):
                size = s
            elif "height" in s and "width" in s:
                size = (int(s["height"]), int(s["width"]))
            elif "shortest_edge" in s:
                size = int(s["shortest_edge"])
        crop = None
        if config.get("do_center_crop", False):
            c = config.get("crop_size") or {}
            crop = (int(c), int(c)) if isinstance(c, int) else (int(c["height"]), int(c["width"]))
        rescale = float(config.get("rescale_factor", 1 / 255)) if config.get("do_rescale", True) else 1.0
        if config.get("do_normalize", True):
            mean = tuple(config.get("image_mean", (0.5, 0.5, 0.5)))
            std = tuple(config.get("image_std", (0.5, 0.5, 0.5)))
        else:
            mean, std = (0.0, 0.0, 0.0), (1.0, 1.0, 1.0)
        return cls(size, crop, _RESAMPLE.get(int(config.get("resample", 3)), "bicubic"), rescale, mean, std)  # type: ignore[arg-type]

    def __call__(self, images: np.ndarray, device: torch.device | str, dtype: torch.dtype) -> torch.Tensor:
        """(M, H, W, 3) uint8 -> (M, 3, h, w) model-ready pixel values."""
        x = torch.as_tensor(np.ascontiguousarray(images), device=device).permute(0, 3, 1, 2).float()  # (M, 3, H, W)
        return self.tensor(x, dtype)

    def tensor(self, x: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
        """(M, 3, H, W) float pixel values in [0, 255] -> (M, 3, h, w) model-ready; differentiable."""
        x = x * self.rescale
        h, w = x.shape[-2:]
        if isinstance(self.size, tuple):
            target = self.size
        elif isinstance(self.size, int):
            short, long = (h, w) if h <= w else (w, h)
            long_new = int(self.size * long / short)
            target = (self.size, long_new) if h <= w else (long_new, self.size)
        else:
            target = (h, w)
        if tuple(target) != (h, w):
            if self.mode == "nearest":
                x = F.interpolate(x, size=target, mode="nearest")
            else:
                x = F.interpolate(x, size=target, mode=self.mode, antialias=True, align_corners=False)  # (M, 3, h, w)
        if self.crop is not None:
            ch, cw = self.crop
            top, left = max((x.shape[-2] - ch) // 2, 0), max((x.shape[-1] - cw) // 2, 0)
            x = x[..., top:top + ch, left:left + cw]  # (M, 3, ch, cw)
        mean = torch.tensor(self.mean, device=x.device).view(1, 3, 1, 1)
        std = torch.tensor(self.std, device=x.device).view(1, 3, 1, 1)
        return ((x - mean) / std).to(dtype)


def pick_device(device: str | None) -> torch.device:
    """``None`` picks CUDA when it is available, otherwise the CPU."""
    if device is None:
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


_DTYPES = {"float32": torch.float32, "float16": torch.float16, "bfloat16": torch.bfloat16}


def pick_dtype(owner: str, dtype: str) -> torch.dtype:
    if dtype not in _DTYPES:
        raise ScorerError(f"{owner}: dtype must be one of {sorted(_DTYPES)}, got {dtype!r}")
    return _DTYPES[dtype]
