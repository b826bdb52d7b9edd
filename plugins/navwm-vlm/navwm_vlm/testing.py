"""Tiny random SigLIP / CLIP / BLIP checkpoints for tests, built offline.

``build(kind, folder)`` writes a folder that looks like a real checkpoint (config.json, weights,
tokenizer files, preprocessor_config.json), so scorers load it through their real code path.
The weights are random (and deterministic), so a test can only ask that a scorer agrees with the
model it loaded, never that it understands language; ``preferred_frame`` finds a frame the model
is known to prefer for a sentence.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

WORDS = ["[PAD]", "[UNK]", "[CLS]", "[SEP]", "a", "the", "go", "to", "red", "blue", "green",
         "sofa", "chair", "table", "cabinet", "bed", "door", "near"]
IMAGE = 32  # the tiny models' input size (pixels)
TEXT_LEN = 16  # the tiny models' text length (tokens)
SEEDS = {"siglip": 0, "clip": 1, "blip": 2}
KINDS = tuple(SEEDS)

_VISION = dict(hidden_size=16, intermediate_size=32, num_hidden_layers=1, num_attention_heads=2, image_size=IMAGE,
               patch_size=8)


def tiny_tokenizer() -> Any:
    """A WordLevel tokenizer over ``WORDS``, wrapped as a transformers fast tokenizer."""
    from tokenizers import Tokenizer, models, pre_tokenizers, processors
    from transformers import PreTrainedTokenizerFast

    tk = Tokenizer(models.WordLevel({w: i for i, w in enumerate(WORDS)}, unk_token="[UNK]"))
    tk.pre_tokenizer = pre_tokenizers.Whitespace()
    tk.post_processor = processors.TemplateProcessing(single="[CLS] $A [SEP]", special_tokens=[("[CLS]", 2), ("[SEP]", 3)])
    return PreTrainedTokenizerFast(tokenizer_object=tk, pad_token="[PAD]", unk_token="[UNK]", cls_token="[CLS]",
                                   sep_token="[SEP]", bos_token="[CLS]", eos_token="[SEP]", model_max_length=TEXT_LEN)


def _text_config(**extra: Any) -> dict[str, Any]:
    return dict(vocab_size=len(WORDS), hidden_size=16, intermediate_size=32, num_hidden_layers=1, num_attention_heads=2,
                max_position_embeddings=TEXT_LEN, pad_token_id=0, bos_token_id=2, eos_token_id=3, **extra)


def _tiny_model(kind: str) -> tuple[Any, Any]:
    """(random model, image processor) of ``kind``."""
    from transformers import (
        BlipConfig,
        BlipForImageTextRetrieval,
        BlipImageProcessorPil,
        CLIPConfig,
        CLIPImageProcessorPil,
        CLIPModel,
        SiglipConfig,
        SiglipImageProcessorPil,
        SiglipModel,
    )

    if kind == "siglip":
        model = SiglipModel(SiglipConfig(text_config=_text_config(), vision_config=_VISION))
        processor = SiglipImageProcessorPil(size={"height": IMAGE, "width": IMAGE})
    elif kind == "clip":
        model = CLIPModel(CLIPConfig(text_config=_text_config(), vision_config=_VISION, projection_dim=8))
        # CLIP's real recipe: resize the shortest edge, then centre-crop
        processor = CLIPImageProcessorPil(size={"shortest_edge": IMAGE}, crop_size={"height": IMAGE, "width": IMAGE})
    elif kind == "blip":
        # BLIP's vision initializer_range defaults to 1e-10, under which every image embeds alike
        model = BlipForImageTextRetrieval(BlipConfig(text_config=_text_config(encoder_hidden_size=16),
                                                     vision_config=dict(_VISION, initializer_range=0.02),
                                                     projection_dim=8, image_text_hidden_size=8))
        processor = BlipImageProcessorPil(size={"height": IMAGE, "width": IMAGE})
    else:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    return model, processor


def build(kind: str, folder: str | os.PathLike[str]) -> Path:
    """Write a tiny random checkpoint of ``kind`` (siglip | clip | blip) to ``folder``; return it."""
    import torch

    folder = Path(folder)
    if (folder / "config.json").is_file():
        return folder
    with torch.random.fork_rng():  # the same weights every time; the caller's RNG is left alone
        torch.manual_seed(SEEDS[kind])
        model, processor = _tiny_model(kind)
    from navwm_vlm.loading import quiet_loading

    with quiet_loading():
        model.save_pretrained(folder)
    tiny_tokenizer().save_pretrained(folder)
    processor.save_pretrained(folder)
    return folder


def preferred_frame(scorer: Any, text: str, height: int, width: int, candidates: int = 256,
                    seed: int = 0) -> np.ndarray:
    """(H, W, 3) uint8: of ``candidates`` smooth random frames, the one ``scorer`` finds most similar to ``text``.

    With the tiny random models the best of 256 smooth frames is far above what uniform-noise
    frames reach (several standard deviations of their similarity), so it serves as the
    "matching" frame of navwm's contract test.
    """
    import torch

    rng = np.random.default_rng(seed)
    coarse = torch.tensor(rng.integers(0, 256, size=(candidates, 3, 2, 2)), dtype=torch.float64)
    frames = torch.nn.functional.interpolate(coarse, size=(height, width), mode="bilinear", align_corners=True)
    frames = frames.permute(0, 2, 3, 1).round().clamp(0, 255).to(torch.uint8).numpy()  # (K, H, W, 3)
    sims = scorer.backend.similarity(frames, scorer.encode_goal(text))  # (K,)
    return frames[int(np.argmax(sims))]


def imagination(rgb: np.ndarray) -> Any:
    """An Imagination around ``rgb`` (N, L, H, W, 3) with straight-ahead waypoints."""
    from navwm_cli.scoring.base import Imagination

    n, horizon = rgb.shape[:2]
    waypoints = np.zeros((n, horizon, 3))
    waypoints[..., 0] = np.linspace(0.25, 0.25 * horizon, horizon)
    return Imagination(rgb=rgb, waypoints=waypoints, pose=np.zeros(3))


def random_frames(n: int, horizon: int, size: tuple[int, int] = (IMAGE, IMAGE), seed: int = 0) -> np.ndarray:
    """(N, L, H, W, 3) uint8 frames: smooth random images (bilinear upsampling of 4 x 4 noise)."""
    import torch

    rng = np.random.default_rng(seed)
    coarse = torch.tensor(rng.integers(0, 256, size=(n * horizon, 3, 4, 4)), dtype=torch.float64)
    fine = torch.nn.functional.interpolate(coarse, size=size, mode="bilinear", align_corners=True)  # (N L, 3, H, W)
    out = fine.permute(0, 2, 3, 1).round().clamp(0, 255).to(torch.uint8).numpy()
    return out.reshape(n, horizon, *size, 3)
