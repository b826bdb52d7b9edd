"""The transformers backends of the scorers: SigLIP / CLIP dual encoders and BLIP retrieval."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from navwm_vlm.scorers import Backend


def _pooled(output: Any) -> torch.Tensor:
    """``get_*_features`` returns a tensor (transformers 4) or an output whose pooler_output is it (5)."""
    return output if isinstance(output, torch.Tensor) else output.pooler_output


class _HFBase(Backend):
    def __init__(self, owner: str, loader: Any, model_path: Any, model_id: str, cache_dir: Any,
                 device: str | None, dtype: str, batch_size: int) -> None:
        from transformers import AutoTokenizer

        from navwm_vlm.loading import (
            ImageTransform,
            image_processor_dict,
            load_pretrained,
            pick_device,
            pick_dtype,
            resolve_source,
        )

        self.owner, self.batch_size = owner, batch_size
        self.device, self.dtype = pick_device(device), pick_dtype(owner, dtype)
        self.source = resolve_source(owner, model_path, model_id, cache_dir)
        self.model = load_pretrained(owner, loader, self.source, dtype=self.dtype).to(self.device).eval()
        self.tokenizer = load_pretrained(owner, AutoTokenizer, self.source)
        self.transform = ImageTransform.from_config(image_processor_dict(owner, self.source))

    def pixels(self, images: np.ndarray) -> torch.Tensor:
        return self.transform(images, self.device, self.dtype)  # (M, 3, h, w)

    def similarity_tensor(self, pixels: torch.Tensor, text_state: Any) -> torch.Tensor:
        raise NotImplementedError

    @torch.no_grad()
    def similarity(self, images: np.ndarray, text_state: Any) -> np.ndarray:
        """(M, H, W, 3) uint8 -> (M,) float64, in chunks of ``batch_size`` images."""
        out = [self.similarity_tensor(self.pixels(images[i:i + self.batch_size]), text_state)
               for i in range(0, len(images), self.batch_size)]
        return torch.cat(out).double().cpu().numpy()


class DualEncoderBackend(_HFBase):
    """SigLIP and CLIP: cosine of the projected image and text embeddings."""

    def __init__(self, owner: str, loader: Any, text_padding: str, **kwargs: Any) -> None:
        super().__init__(owner, loader, **kwargs)
        self.text_padding = text_padding
        scale = self.model.logit_scale.detach().float().exp().item()
        self.scale = float(scale)

    @torch.no_grad()
    def encode_text(self, text: str) -> torch.Tensor:
        max_length = self.model.config.text_config.max_position_embeddings
        tokens = self.tokenizer([text], padding=self.text_padding, truncation=True, max_length=max_length,
                                return_tensors="pt").to(self.device)
        inputs = {k: v for k, v in tokens.items() if k in ("input_ids", "attention_mask")}
        if self.text_padding == "max_length":
            inputs.pop("attention_mask", None)  # SigLIP is trained on padded text without a mask
        emb = _pooled(self.model.get_text_features(**inputs)).float()  # (1, D)
        return torch.nn.functional.normalize(emb, dim=-1)[0]  # (D,)

    def similarity_tensor(self, pixels: torch.Tensor, text_state: torch.Tensor) -> torch.Tensor:
        """(m, 3, h, w) pixel values -> (m,) cosine similarity to the text."""
        emb = _pooled(self.model.get_image_features(pixel_values=pixels)).float()  # (m, D)
        return torch.nn.functional.normalize(emb, dim=-1) @ text_state  # (m,)


class BlipBackend(_HFBase):
    """BLIP retrieval model: the ITM head's match log-odds, or the contrastive cosine."""

    #: BLIP's contrastive temperature at initialisation; the transformers checkpoint drops the learned value
    ITC_TEMPERATURE = 0.07

    def __init__(self, owner: str, head: str, **kwargs: Any) -> None:
        from transformers import BlipForImageTextRetrieval

        super().__init__(owner, BlipForImageTextRetrieval, **kwargs)
        self.head = head
        self.scale = 1.0 if head == "itm" else 1.0 / self.ITC_TEMPERATURE

    @torch.no_grad()
    def encode_text(self, text: str) -> Any:
        tokens = self.tokenizer([text], padding=True, truncation=True, return_tensors="pt").to(self.device)
        ids, mask = tokens["input_ids"], tokens["attention_mask"]
        if self.head == "itm":
            return ids, mask  # the ITM head cross-attends to each image, so text is encoded per image
        hidden = self.model.text_encoder(input_ids=ids, attention_mask=mask).last_hidden_state  # (1, S, C)
        return torch.nn.functional.normalize(self.model.text_proj(hidden[:, 0, :]).float(), dim=-1)[0]  # (D,)

    def similarity_tensor(self, pixels: torch.Tensor, text_state: Any) -> torch.Tensor:
        """(m, 3, h, w) pixel values -> (m,) match log-odds (ITM head) or cosine (contrastive)."""
        if self.head == "itm":
            ids, mask = text_state
            m = len(pixels)
            logits = self.model(input_ids=ids.expand(m, -1), attention_mask=mask.expand(m, -1),
                                pixel_values=pixels, use_itm_head=True).itm_score.float()  # (m, 2)
            return logits[:, 1] - logits[:, 0]  # (m,) match log-odds
        hidden = self.model.vision_model(pixel_values=pixels).last_hidden_state  # (m, P, C)
        emb = self.model.vision_proj(hidden[:, 0, :]).float()  # (m, D)
        return torch.nn.functional.normalize(emb, dim=-1) @ text_state  # (m,)
