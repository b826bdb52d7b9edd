"""The optional ``open_clip`` backend for the ``siglip`` and ``clip`` scorers.

open_clip_torch imports torchvision, so it is an optional extra (``pip install
navwm-vlm[open-clip]``) and is imported only when ``backend="open_clip"`` is chosen. The model
is an open_clip architecture name (``model_name``, e.g. ``"ViT-B-32"`` or
``"ViT-B-16-SigLIP"``) plus a checkpoint file on disk (``pretrained``, or ``model_path`` pointing
at a folder holding ``open_clip_pytorch_model.bin`` / ``open_clip_model.safetensors``); nothing
is downloaded. Images go through open_clip's own preprocessing transform.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from navwm_cli.scoring.base import ScorerError
from navwm_vlm.loading import ModelNotFoundError, pick_device, pick_dtype
from navwm_vlm.scorers import Backend

CHECKPOINT_NAMES = ("open_clip_model.safetensors", "open_clip_pytorch_model.bin")


def _checkpoint(owner: str, model_path: Any, pretrained: Any) -> str:
    if pretrained is not None:
        path = Path(pretrained).expanduser()
        if not path.is_file():
            raise ModelNotFoundError(f"{owner}: open_clip checkpoint file {path} does not exist")
        return str(path)
    if model_path is None:
        raise ScorerError(f"{owner}: backend='open_clip' needs pretrained=FILE or model_path=DIR "
                          f"(a folder with one of {list(CHECKPOINT_NAMES)})")
    folder = Path(model_path).expanduser()
    for name in CHECKPOINT_NAMES:
        if (folder / name).is_file():
            return str(folder / name)
    raise ModelNotFoundError(f"{owner}: model directory {folder} has none of {list(CHECKPOINT_NAMES)}")


class OpenClipBackend(Backend):
    """Cosine of open_clip's normalised image and text embeddings; scale = exp(logit_scale)."""

    def __init__(self, owner: str, model_path: str | os.PathLike[str] | None, model_id: str,
                 cache_dir: Any, device: str | None, dtype: str, batch_size: int,
                 model_name: str | None = None, pretrained: str | os.PathLike[str] | None = None) -> None:
        try:
            import open_clip
        except ImportError as exc:
            raise ScorerError(f"{owner}: backend='open_clip' needs open_clip_torch "
                              "(pip install 'navwm-vlm[open-clip]')") from exc
        if model_name is None:
            raise ScorerError(f"{owner}: backend='open_clip' needs model_name (an open_clip architecture, e.g. 'ViT-B-32')")
        if model_name.startswith("hf-hub:"):
            raise ScorerError(f"{owner}: model_name {model_name!r} would be fetched from the hub; give the architecture "
                              "name and a local checkpoint (pretrained=FILE) instead")
        self.owner, self.batch_size = owner, batch_size
        self.device, self.dtype = pick_device(device), pick_dtype(owner, dtype)
        checkpoint = _checkpoint(owner, model_path, pretrained)
        model, _, preprocess = open_clip.create_model_and_transforms(model_name, pretrained=checkpoint)
        self.model = model.to(self.device, self.dtype).eval()
        self.preprocess = preprocess
        self.tokenizer = open_clip.get_tokenizer(model_name)
        self.scale = float(self.model.logit_scale.detach().float().exp().item())

    @torch.no_grad()
    def encode_text(self, text: str) -> torch.Tensor:
        emb = self.model.encode_text(self.tokenizer([text]).to(self.device)).float()  # (1, D)
        return torch.nn.functional.normalize(emb, dim=-1)[0]  # (D,)

    @torch.no_grad()
    def similarity(self, images: np.ndarray, text_state: torch.Tensor) -> np.ndarray:
        from PIL import Image

        out = []
        for i in range(0, len(images), self.batch_size):
            chunk = images[i:i + self.batch_size]
            pixels = torch.stack([self.preprocess(Image.fromarray(img)) for img in chunk])  # (m, 3, h, w)
            emb = self.model.encode_image(pixels.to(self.device, self.dtype)).float()  # (m, D)
            out.append(torch.nn.functional.normalize(emb, dim=-1) @ text_state)  # (m,)
        return torch.cat(out).double().cpu().numpy()
