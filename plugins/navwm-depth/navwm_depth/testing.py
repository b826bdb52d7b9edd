"""A tiny random Depth-Anything checkpoint (a tiny DINOv2 backbone) for tests, built offline.

``build_depth_anything(folder)`` writes config.json, weights and preprocessor_config.json the way
a real checkpoint has them, so ``DepthAnything`` loads it through its real code path.
"""

from __future__ import annotations

import os
from pathlib import Path

from navwm_depth.loading import quiet_loading

NET = 28  # the tiny model's input size: two 14-pixel patches


def build_depth_anything(folder: str | os.PathLike[str], metric: bool = False, seed: int = 0) -> Path:
    """Write a tiny random Depth-Anything (relative, or metric up to 10 m) to ``folder``; return it."""
    import torch
    from transformers import DepthAnythingConfig, DepthAnythingForDepthEstimation, Dinov2Config, DPTImageProcessorPil

    backbone = Dinov2Config(hidden_size=16, num_hidden_layers=2, num_attention_heads=2, intermediate_size=32,
                            image_size=NET, patch_size=14, out_features=["stage1", "stage2"], reshape_hidden_states=False)
    config = DepthAnythingConfig(backbone_config=backbone, patch_size=14, reassemble_hidden_size=16,
                                 reassemble_factors=[2, 1], neck_hidden_sizes=[8, 16], fusion_hidden_size=8,
                                 head_hidden_size=8, depth_estimation_type="metric" if metric else "relative",
                                 max_depth=10 if metric else 1)
    folder = Path(folder)
    if (folder / "config.json").is_file():
        return folder
    with torch.random.fork_rng(), torch.no_grad():  # deterministic; the caller's RNG is left alone
        torch.manual_seed(seed)
        model = DepthAnythingForDepthEstimation(config)
        # transformers' initialisation is near zero at this size: every pixel would come out ~1e-8
        for p in model.parameters():
            if p.dim() > 1:
                p.normal_(0.0, 1.0 / p[0].numel() ** 0.5)
            else:
                p.uniform_(0.0, 0.2)
    with quiet_loading():
        model.save_pretrained(folder)
    # Depth-Anything's real recipe: keep the aspect ratio, sides a multiple of 14, bicubic, ImageNet stats
    DPTImageProcessorPil(size={"height": NET, "width": NET}, keep_aspect_ratio=True, ensure_multiple_of=14,
                         resample=3, image_mean=[0.485, 0.456, 0.406], image_std=[0.229, 0.224, 0.225],
                         do_pad=False).save_pretrained(folder)
    return folder
