"""Pieces shared by the world models: the error type, the config base class, embeddings, attention.

Both models (`unet3d`, `cdit`) take the same inputs, so the embeddings of flow time, step size,
frame offsets and actions live here once.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, ClassVar

import torch
import torch.nn.functional as F
from torch import nn

from navwm_cli.errors import NavwmError


class ModelError(NavwmError):
    """A model configuration or a model input is invalid."""


# --------------------------------------------------------------------------------------------
# Config base class: a dataclass that round-trips through a plain dict (stored in checkpoints)
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass
class ModelConfig:
    """Base of every model config. ``to_dict`` adds ``arch`` so ``ModelConfig.from_dict`` can dispatch."""

    arch: ClassVar[str] = ""
    _registry: ClassVar[dict[str, type[ModelConfig]]] = {}

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if cls.arch:
            ModelConfig._registry[cls.arch] = cls

    def __post_init__(self) -> None:
        # YAML and JSON give lists where the dataclass wants tuples.
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, list):
                setattr(self, f.name, tuple(value))
        self.validate()

    def validate(self) -> None:
        """Raise ModelError naming the bad values; subclasses extend."""

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"arch": self.arch}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            d[f.name] = list(value) if isinstance(value, tuple) else value
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModelConfig:
        d = dict(d)
        arch = d.pop("arch", cls.arch)
        if arch not in ModelConfig._registry:
            raise ModelError(f"unknown model arch {arch!r}; known: {sorted(ModelConfig._registry)}")
        target = ModelConfig._registry[arch]
        if cls.arch and target is not cls:
            raise ModelError(f"config is for arch {arch!r}, not {cls.arch!r}")
        names = {f.name for f in dataclasses.fields(target)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ModelError(f"unknown {arch} config key(s) {unknown}; known: {sorted(names)}")
        return target(**d)

    def replace(self, **overrides: Any) -> ModelConfig:
        names = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(overrides) - names)
        if unknown:
            raise ModelError(f"unknown {self.arch} config key(s) {unknown}; known: {sorted(names)}")
        return dataclasses.replace(self, **overrides)


# --------------------------------------------------------------------------------------------
# Embeddings
# --------------------------------------------------------------------------------------------


def sinusoidal_embedding(x: torch.Tensor, dim: int, max_period: float = 10000.0) -> torch.Tensor:
    """(...,) scalars -> (..., dim) cos/sin features (the DiT / ADM timestep embedding)."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, device=x.device, dtype=torch.float32) / half)
    args = x.float()[..., None] * freqs  # (..., half)
    emb = torch.cat([torch.cos(args), torch.sin(args)], dim=-1)  # (..., 2*half)
    if dim % 2:
        emb = F.pad(emb, (0, 1))  # (..., dim)
    return emb


class ScalarEmbedder(nn.Module):
    """A scalar (flow time, step size, frame offset) -> sinusoid -> 2-layer MLP, as DiT's TimestepEmbedder.

    ``scale`` maps the scalar's natural range onto the sinusoid's: t and d live in [0, 1], so they
    are multiplied by 1000 (the diffusion-step range the frequencies were designed for).
    """

    def __init__(self, out_dim: int, freq_dim: int = 256, scale: float = 1.0) -> None:
        super().__init__()
        self.freq_dim = freq_dim
        self.scale = scale
        self.mlp = nn.Sequential(nn.Linear(freq_dim, out_dim), nn.SiLU(), nn.Linear(out_dim, out_dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        freqs = sinusoidal_embedding(x * self.scale, self.freq_dim)  # (..., F)
        return self.mlp(freqs.to(self.mlp[0].weight.dtype))  # (..., D)


class ActionEncoder(nn.Module):
    """(x, y, cos phi, sin phi) -> 4-layer MLP (NOW's widths 64, 128, 512 scaled to ``dim``)."""

    def __init__(self, dim: int, action_dim: int = 4) -> None:
        super().__init__()
        widths = [action_dim, max(dim // 8, 16), max(dim // 4, 32), dim, dim]
        layers: list[nn.Module] = []
        for i in range(4):
            layers.append(nn.Linear(widths[i], widths[i + 1]))
            if i < 3:
                layers.append(nn.SiLU())
        self.mlp = nn.Sequential(*layers)

    def forward(self, actions: torch.Tensor) -> torch.Tensor:
        return self.mlp(actions)  # (B, L, 4) -> (B, L, D)


def default_offsets(actions: torch.Tensor) -> torch.Tensor:
    """Frame offsets 1..L for (B, L, 4) actions when the caller gives none."""
    B, L = actions.shape[:2]
    return torch.arange(1, L + 1, device=actions.device).expand(B, L)  # (B, L)


def check_inputs(
    x_t: torch.Tensor,
    t: torch.Tensor,
    d: torch.Tensor,
    context: torch.Tensor,
    actions: torch.Tensor,
    offsets: torch.Tensor | None,
    *,
    in_channels: int,
    context_frames: int,
    horizon: int,
) -> torch.Tensor:
    """Validate the shared forward() inputs, naming both values on a mismatch; return offsets."""
    if x_t.ndim != 5:
        raise ModelError(f"x_t must be (B, C, L, H, W), got shape {tuple(x_t.shape)}")
    B, C, L, H, W = x_t.shape
    if in_channels != C:
        raise ModelError(f"x_t has {C} channels but the model was built for in_channels={in_channels}")
    if horizon != L:
        raise ModelError(f"x_t has {L} frames but the model was built for horizon={horizon}")
    if context.ndim != 5 or context.shape[0] != B or context.shape[1] != C or context.shape[3:] != (H, W):
        raise ModelError(f"context must be (B, C, Tc, H, W) = ({B}, {C}, Tc, {H}, {W}), got {tuple(context.shape)}")
    if context.shape[2] != context_frames:
        raise ModelError(
            f"context has {context.shape[2]} frames but the model was built for context_frames={context_frames}"
        )
    if actions.shape != (B, L, 4):
        raise ModelError(f"actions must be (B, L, 4) = ({B}, {L}, 4), got {tuple(actions.shape)}")
    for name, v in (("t", t), ("d", d)):
        if v.shape != (B,):
            raise ModelError(f"{name} must be (B,) = ({B},), got {tuple(v.shape)}")
    if offsets is None:
        return default_offsets(actions)
    if offsets.shape != (B, L):
        raise ModelError(f"offsets must be (B, L) = ({B}, {L}), got {tuple(offsets.shape)}")
    return offsets


# --------------------------------------------------------------------------------------------
# Attention
# --------------------------------------------------------------------------------------------


def apply_rotary(x: torch.Tensor, pos: torch.Tensor, base: float = 10000.0) -> torch.Tensor:
    """Rotary position embedding on the last dim of (..., N, Dh) with positions (..., N) (any real)."""
    dh = x.shape[-1]
    half = dh // 2
    freqs = base ** (-torch.arange(half, device=x.device, dtype=torch.float32) / max(half, 1))
    ang = pos.float()[..., None] * freqs  # (..., N, half)
    cos, sin = torch.cos(ang).to(x.dtype), torch.sin(ang).to(x.dtype)
    x1, x2 = x[..., :half], x[..., half : 2 * half]
    rotated = torch.cat([x1 * cos - x2 * sin, x1 * sin + x2 * cos], dim=-1)  # (..., N, 2*half)
    return torch.cat([rotated, x[..., 2 * half :]], dim=-1)  # (..., N, Dh)


class Attention(nn.Module):
    """Multi-head attention; self-attention when ``context`` is None. Bias-free q/k/v as in Stable Diffusion."""

    def __init__(self, dim: int, heads: int, context_dim: int | None = None, dropout: float = 0.0) -> None:
        super().__init__()
        self.heads = heads
        self.dropout = dropout
        kv_dim = context_dim or dim
        self.to_q = nn.Linear(dim, dim, bias=False)
        self.to_k = nn.Linear(kv_dim, dim, bias=False)
        self.to_v = nn.Linear(kv_dim, dim, bias=False)
        self.to_out = nn.Linear(dim, dim)

    def forward(
        self,
        x: torch.Tensor,
        context: torch.Tensor | None = None,
        q_bias: torch.Tensor | None = None,
        positions: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """x (B, N, D), context (B, M, Dc), q_bias (B, 1 or N, D) added to queries, positions (B?, N) rotary."""
        kv = x if context is None else context
        q, k, v = self.to_q(x), self.to_k(kv), self.to_v(kv)  # (B, N, D), (B, M, D), (B, M, D)
        if q_bias is not None:
            q = q + q_bias  # (B, N, D)
        q, k, v = (t.unflatten(-1, (self.heads, -1)).transpose(1, 2) for t in (q, k, v))  # (B, h, N, Dh)
        if positions is not None:
            q = apply_rotary(q, positions[:, None] if positions.ndim == 2 else positions)
            k = apply_rotary(k, positions[:, None] if positions.ndim == 2 else positions)
        dtype = q.dtype
        p = self.dropout if self.training else 0.0
        if q.device.type == "cpu" and dtype == torch.bfloat16:
            # PyTorch's CPU flash-attention backward is ~8x slower in bf16 than in fp32 at these
            # head widths (measured); attention runs in fp32, the matmuls and convs around it in bf16.
            with torch.autocast("cpu", enabled=False):
                out = F.scaled_dot_product_attention(q.float(), k.float(), v.float(), dropout_p=p).to(dtype)
        else:
            out = F.scaled_dot_product_attention(q, k, v, dropout_p=p)  # (B, h, N, Dh)
        return self.to_out(out.transpose(1, 2).flatten(2))  # (B, N, D)


class GEGLUFeedForward(nn.Module):
    """Linear -> GEGLU -> Linear with a 4x hidden width (Stable Diffusion's transformer MLP)."""

    def __init__(self, dim: int, mult: int = 4, dropout: float = 0.0) -> None:
        super().__init__()
        self.proj_in = nn.Linear(dim, dim * mult * 2)
        self.drop = nn.Dropout(dropout)
        self.proj_out = nn.Linear(dim * mult, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, gate = self.proj_in(x).chunk(2, dim=-1)  # (..., 4D), (..., 4D)
        return self.proj_out(self.drop(h * F.gelu(gate)))  # (..., D)


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
