"""Depth-Anything through transformers: RGB frames in, depth in metres (or metre-like) out.

Depth-Anything's relative checkpoints (``depth-anything/Depth-Anything-V2-Small-hf``) predict
*relative inverse depth* (a disparity, known only up to an unknown scale and shift). This class
turns it into depth with an affine model of inverse depth::

    1 / depth = scale * disparity + shift        (metres^-1)
    depth     = clip(1 / (scale * disparity + shift), min_depth, max_depth)

``scale`` and ``shift`` are options; ``calibrate(rgb, depth)`` fits them by least squares to a
few frames with known metric depth (navwm's simulator renders it). The metric checkpoints
(``depth-anything/Depth-Anything-V2-Metric-Indoor-Small-hf``, whose config says
``depth_estimation_type="metric"``) predict metres directly; ``metric=None`` reads that from
the config, and then only the clip to ``[min_depth, max_depth]`` applies.

Nothing is downloaded: the model is a local ``save_pretrained`` folder (``model_path``) or a
model id already in the Hugging Face cache (``model_id``, ``cache_dir``).
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np

from navwm_depth.loading import image_processor_dict, load_pretrained, resolve_source

DEFAULT_MODEL_ID = "depth-anything/Depth-Anything-V2-Small-hf"
_RESAMPLE = {0: "nearest", 1: "bilinear", 2: "bilinear", 3: "bicubic", 4: "bilinear", 5: "bicubic"}


def _constrain_to_multiple_of(value: float, multiple: int) -> int:
    """As DPT's image processor: round to a multiple, never below one multiple."""
    x = round(value / multiple) * multiple
    if x < multiple:
        x = math.ceil(value / multiple) * multiple
    return int(x)


def network_input_size(height: int, width: int, target: tuple[int, int], keep_aspect_ratio: bool,
                       multiple: int) -> tuple[int, int]:
    """The (h, w) DPT's image processor resizes an (H, W) image to."""
    scale_h, scale_w = target[0] / height, target[1] / width
    if keep_aspect_ratio:  # scale as little as possible
        if abs(1 - scale_w) < abs(1 - scale_h):
            scale_h = scale_w
        else:
            scale_w = scale_h
    return _constrain_to_multiple_of(scale_h * height, multiple), _constrain_to_multiple_of(scale_w * width, multiple)


class DepthAnything:
    """A Depth-Anything depth provider: ``predict(rgb (..., H, W, 3) uint8) -> depth (..., H, W)``."""

    def __init__(
        self,
        model_path: str | os.PathLike[str] | None = None,
        model_id: str = DEFAULT_MODEL_ID,
        cache_dir: str | os.PathLike[str] | None = None,
        metric: bool | None = None,
        scale: float = 1.0,
        shift: float = 0.0,
        min_depth: float = 0.05,
        max_depth: float | None = None,
        input_size: int | None = None,
        device: str | None = None,
        dtype: str = "float32",
        batch_size: int = 16,
    ) -> None:
        import torch
        from transformers import AutoModelForDepthEstimation

        from navwm_depth.loading import DepthError

        owner = "depth provider 'depth-anything'"
        dtypes = {"float32": torch.float32, "float16": torch.float16, "bfloat16": torch.bfloat16}
        if dtype not in dtypes:
            raise DepthError(f"{owner}: dtype must be one of {sorted(dtypes)}, got {dtype!r}")
        if batch_size < 1:
            raise DepthError(f"{owner}: batch_size must be at least 1, got {batch_size}")
        self.device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
        self.dtype = dtypes[dtype]
        self.source = resolve_source(owner, model_path, model_id, cache_dir)
        self.model = load_pretrained(owner, AutoModelForDepthEstimation, self.source, dtype=self.dtype)
        self.model = self.model.to(self.device).eval()
        config = self.model.config
        self.metric = (getattr(config, "depth_estimation_type", "relative") == "metric") if metric is None else metric
        if max_depth is None:
            max_depth = float(getattr(config, "max_depth", 20.0)) if self.metric else 20.0
        if not 0 < min_depth < max_depth:
            raise DepthError(f"{owner}: need 0 < min_depth < max_depth, got min_depth={min_depth} and max_depth={max_depth}")
        self.scale, self.shift, self.min_depth, self.max_depth = float(scale), float(shift), float(min_depth), float(max_depth)
        self.batch_size = batch_size

        pre = image_processor_dict(owner, self.source)
        size = pre.get("size") or {"height": 518, "width": 518}
        self.target = (input_size, input_size) if input_size else (int(size["height"]), int(size["width"]))
        self.keep_aspect_ratio = bool(pre.get("keep_aspect_ratio", True))
        self.multiple = int(pre.get("ensure_multiple_of", 14))
        self.mode = _RESAMPLE.get(int(pre.get("resample", 3)), "bicubic")
        self.rescale = float(pre.get("rescale_factor", 1 / 255)) if pre.get("do_rescale", True) else 1.0
        self.mean = tuple(pre.get("image_mean", (0.485, 0.456, 0.406)))
        self.std = tuple(pre.get("image_std", (0.229, 0.224, 0.225)))

    # --- the network ------------------------------------------------------------------------------
    def raw(self, rgb: np.ndarray) -> np.ndarray:
        """(N, H, W, 3) uint8 -> (N, H, W) float32: the network's output, resized (bilinear) to the input.

        Disparity for relative checkpoints, metres for metric ones.
        """
        import torch
        import torch.nn.functional as F

        rgb = np.asarray(rgb)
        n, h, w = rgb.shape[:3]
        if n == 0:
            return np.zeros((0, h, w), np.float32)
        net_h, net_w = network_input_size(h, w, self.target, self.keep_aspect_ratio, self.multiple)
        mean = torch.tensor(self.mean, device=self.device).view(1, 3, 1, 1)
        std = torch.tensor(self.std, device=self.device).view(1, 3, 1, 1)
        out = []
        with torch.no_grad():
            for i in range(0, n, self.batch_size):
                x = torch.as_tensor(np.ascontiguousarray(rgb[i:i + self.batch_size]), device=self.device)
                x = x.permute(0, 3, 1, 2).float() * self.rescale  # (b, 3, H, W)
                if (net_h, net_w) != (h, w):
                    x = F.interpolate(x, size=(net_h, net_w), mode=self.mode, antialias=self.mode != "nearest")
                x = ((x - mean) / std).to(self.dtype)  # (b, 3, h', w')
                pred = self.model(pixel_values=x).predicted_depth.float()  # (b, h', w')
                pred = F.interpolate(pred[:, None], size=(h, w), mode="bilinear", align_corners=False)[:, 0]  # (b, H, W)
                out.append(pred.cpu())
        return torch.cat(out).numpy().astype(np.float32)

    # --- depth --------------------------------------------------------------------------------------
    def to_depth(self, raw: np.ndarray) -> np.ndarray:
        """Network output -> depth in metres, clipped to ``[min_depth, max_depth]``."""
        if self.metric:
            return np.clip(raw, self.min_depth, self.max_depth).astype(np.float32)
        inverse = self.scale * raw.astype(np.float64) + self.shift  # metres^-1
        inverse = np.maximum(inverse, 1.0 / self.max_depth)  # non-positive inverse depth: as far as allowed
        return np.clip(1.0 / inverse, self.min_depth, self.max_depth).astype(np.float32)

    def predict(self, rgb: np.ndarray) -> np.ndarray:
        """(..., H, W, 3) uint8 frames -> (..., H, W) float32 depth in metres."""
        rgb = np.asarray(rgb)
        if rgb.ndim < 3 or rgb.shape[-1] != 3:
            from navwm_depth.loading import DepthError

            raise DepthError(f"depth provider 'depth-anything': want (..., H, W, 3) frames, got {rgb.shape}")
        lead, (h, w) = rgb.shape[:-3], rgb.shape[-3:-1]
        flat = rgb.reshape(-1, h, w, 3)  # (N, H, W, 3)
        return self.to_depth(self.raw(flat)).reshape(*lead, h, w)

    __call__ = predict

    def calibrate(self, rgb: np.ndarray, depth: np.ndarray, mask: np.ndarray | None = None) -> tuple[float, float]:
        """Fit ``scale`` and ``shift`` so that ``1/depth ~ scale * disparity + shift``; set and return them.

        ``rgb`` (..., H, W, 3) uint8 and ``depth`` (..., H, W) metres (the ground truth of those
        frames); ``mask`` selects the pixels to fit (default: finite depth inside the clip range).
        """
        from navwm_depth.loading import DepthError

        if self.metric:
            raise DepthError("depth provider 'depth-anything': a metric checkpoint needs no calibration")
        rgb = np.asarray(rgb)
        disparity = self.raw(rgb.reshape(-1, *rgb.shape[-3:])).reshape(np.shape(depth))
        depth = np.asarray(depth, dtype=np.float64)
        valid = np.isfinite(depth) & (depth >= self.min_depth) & (depth <= self.max_depth)
        if mask is not None:
            valid &= np.asarray(mask, dtype=bool)
        if valid.sum() < 2:
            raise DepthError("depth provider 'depth-anything': calibration needs at least 2 valid depth pixels")
        a = np.stack([disparity[valid], np.ones(int(valid.sum()))], axis=1)  # (P, 2)
        (scale, shift), *_ = np.linalg.lstsq(a, 1.0 / depth[valid], rcond=None)
        self.scale, self.shift = float(scale), float(shift)
        return self.scale, self.shift

    def describe(self) -> dict[str, Any]:
        """The settings that decide the output, for logs and reports."""
        return {"model": self.source.location, "metric": self.metric, "scale": self.scale, "shift": self.shift,
                "min_depth": self.min_depth, "max_depth": self.max_depth, "input_size": self.target}
