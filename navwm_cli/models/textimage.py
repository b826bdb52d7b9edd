"""A small text-image dual encoder (CLIP's shape) that navwm trains on its own renders.

Two towers map a 64 px RGB frame and a sentence into one unit-norm embedding space; a frame and a
sentence that the simulator says match (``sim/captions.py``) end up close. Language goals need
it wherever no SigLIP / CLIP weights exist: the ``textimage`` scorer costs an imagined future by
its final frame's distance to the instruction.

- image tower: four stride-2 3x3 convolutions with GroupNorm and SiLU (64 -> 4 px), flattened so
  that where an object is and how much of the view it takes survive, then a linear projection;
- text tower: word embeddings over a fixed vocabulary (unknown words are dropped, so a paraphrase
  is read by the words it shares with the training sentences), a mean and a max over the words,
  an MLP; word order is not read (the sentences navwm states are bags of attributes);
- a learned temperature, as CLIP's ``logit_scale``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn


@dataclass
class TextImageConfig:
    arch: str = "textimage"
    image_size: int = 64  # square RGB frames
    channels: tuple[int, ...] = (32, 64, 96, 128)  # one stride-2 convolution each: 64 -> 4 px
    dim: int = 128  # the joint embedding
    word_dim: int = 96  # word embeddings
    vocabulary: list[str] = field(default_factory=list)  # words the text tower knows, in order
    max_words: int = 24  # longer sentences are cut

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["channels"] = list(self.channels)
        return d


class ImageTower(nn.Module):
    def __init__(self, cfg: TextImageConfig) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        c_in = 3
        for c in cfg.channels:
            layers += [nn.Conv2d(c_in, c, 3, stride=2, padding=1), nn.GroupNorm(8, c), nn.SiLU()]
            c_in = c
        self.convs = nn.Sequential(*layers)
        side = cfg.image_size // 2 ** len(cfg.channels)
        self.proj = nn.Linear(c_in * side * side, cfg.dim)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        h = self.convs(images)  # (B, C, 4, 4)
        return self.proj(h.flatten(1))  # (B, D)


class TextTower(nn.Module):
    def __init__(self, cfg: TextImageConfig) -> None:
        super().__init__()
        self.embed = nn.Embedding(len(cfg.vocabulary) + 1, cfg.word_dim, padding_idx=0)  # 0: padding
        self.mlp = nn.Sequential(nn.Linear(2 * cfg.word_dim, 2 * cfg.dim), nn.SiLU(), nn.Linear(2 * cfg.dim, cfg.dim))

    def forward(self, ids: torch.Tensor) -> torch.Tensor:
        mask = (ids > 0).unsqueeze(-1)  # (B, W, 1)
        e = self.embed(ids)  # (B, W, E)
        mean = (e * mask).sum(1) / mask.sum(1).clamp(min=1)  # (B, E)
        top = e.masked_fill(~mask, -1e4).amax(1).masked_fill(~mask.any(1), 0.0)  # (B, E)
        return self.mlp(torch.cat([mean, top], dim=-1))  # (B, D)


class TextImageModel(nn.Module):
    def __init__(self, cfg: TextImageConfig) -> None:
        super().__init__()
        if cfg.image_size % 2 ** len(cfg.channels):
            raise ValueError(f"image_size {cfg.image_size} is not divisible by 2^{len(cfg.channels)} "
                             f"({len(cfg.channels)} stride-2 layers)")
        if not cfg.vocabulary:
            raise ValueError("the text tower needs a vocabulary (got none)")
        self.config = cfg
        self.image = ImageTower(cfg)
        self.text = TextTower(cfg)
        self.logit_scale = nn.Parameter(torch.tensor(2.659))  # log(1 / 0.07), as CLIP starts
        self.word_index = {w: i + 1 for i, w in enumerate(cfg.vocabulary)}
        self.initialize_weights()

    def initialize_weights(self) -> None:
        for m in self.modules():
            if isinstance(m, nn.Conv2d | nn.Linear):
                nn.init.kaiming_normal_(m.weight, nonlinearity="linear")
                nn.init.zeros_(m.bias)
            elif isinstance(m, nn.Embedding):
                nn.init.normal_(m.weight, std=0.5)
                with torch.no_grad():
                    m.weight[0].zero_()

    def token_ids(self, sentences: list[str]) -> torch.Tensor:
        """(B, W) word ids (0 pads; unknown words dropped)."""
        from navwm_cli.sim.captions import tokens

        rows = [[self.word_index[w] for w in tokens(s) if w in self.word_index][: self.config.max_words]
                for s in sentences]
        out = torch.zeros(len(rows), max(1, max(map(len, rows), default=1)), dtype=torch.long)
        for i, r in enumerate(rows):
            out[i, : len(r)] = torch.tensor(r, dtype=torch.long)
        return out.to(self.logit_scale.device)

    def encode_image(self, images: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) in [-1, 1] -> (B, D) unit vectors."""
        return F.normalize(self.image(images), dim=-1)

    def encode_text(self, sentences: list[str]) -> torch.Tensor:
        """Sentences -> (B, D) unit vectors."""
        return F.normalize(self.text(self.token_ids(sentences)), dim=-1)


TEXT_IMAGE_MODELS: dict[str, dict[str, Any]] = {
    "textimage-tiny": {},  # about 0.5M parameters
    "textimage-micro": {"channels": (8, 16, 16, 16), "dim": 16, "word_dim": 16},  # tests
}


def build_textimage(name_or_config: str | dict[str, Any], vocabulary: list[str] | None = None) -> TextImageModel:
    """A model from a preset name (with ``vocabulary``) or from a saved config dict."""
    if isinstance(name_or_config, str):
        if name_or_config not in TEXT_IMAGE_MODELS:
            raise ValueError(f"unknown text-image model {name_or_config!r}; presets: {', '.join(TEXT_IMAGE_MODELS)}")
        d: dict[str, Any] = {**TEXT_IMAGE_MODELS[name_or_config], "vocabulary": list(vocabulary or [])}
    else:
        d = dict(name_or_config)
    d["channels"] = tuple(d.get("channels", TextImageConfig.channels))
    return TextImageModel(TextImageConfig(**d))
