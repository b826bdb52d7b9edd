"""The one-step video world model: a 3D U-Net that predicts all future frames in one pass.

Re-implements the world model of "An Efficient and Multi-Modal Navigation System with One-Step
World Model" (Shen et al., 2026; robotnav-bot/NOW), with two changes:

* every frame's spatial tokens cross-attend to the WHOLE sequence of action tokens (NOW gives
  each frame only its own waypoint as a single key, which reduces cross-attention to a bias),
  with a query-side embedding of the frame's own offset so it can find its own waypoint;
* the last context latent is concatenated along channels to every frame's input (as Stable
  Video Diffusion does), so future frames see the current frame from the first step of
  training instead of only through the zero-initialised temporal attention.

Layout (NOW's, which is diffusers' UNet3D with SD-style transformer blocks): each level is
``layers_per_block`` x (ResNet block -> spatial transformer -> temporal transformer), then a
2x spatial downsample (frames are never downsampled); a middle block; and the mirrored up path
with ``layers_per_block + 1`` ResNet blocks per level fed by skip connections.

Inside the network every frame is one image of the batch: activations are (B*T, C, H, W), so
convolutions and group norms act per frame without a reshape around each of them, and only the
attention blocks regroup tokens. Inputs and outputs stay (B, C, T, H, W). The input convolution
is applied per input group (noisy frames, repeated current frame, geometric prior) and summed,
which is the same linear map as one convolution of their concatenation, without building a
(B*T, 2C + Cp, H, W) tensor: the repeated current frame is convolved once per sample, not once
per frame (on 2 CPU cores that concatenation was a fifth of a planning forward pass).

Read top-down: small blocks, the model, the presets.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import torch
import torch.nn.functional as F
from einops import rearrange, repeat
from torch import nn
from torch.autograd.profiler import record_function

from navwm_cli.models.common import (
    ActionEncoder,
    Attention,
    GEGLUFeedForward,
    ModelConfig,
    ModelError,
    ScalarEmbedder,
    check_inputs,
    sinusoidal_embedding,
)

# --------------------------------------------------------------------------------------------
# Config
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass
class UNet3DConfig(ModelConfig):
    arch: ClassVar[str] = "unet3d"

    in_channels: int = 4  # latent channels of x_t and context; the output has as many
    channels: tuple[int, ...] = (128, 256, 512, 512)  # feature channels per U-Net level
    attention_levels: tuple[bool, ...] = (True, True, True, False)  # spatial+temporal attention at each level
    layers_per_block: int = 2  # ResNet(+attention) layers per down level; up levels have one more
    heads: int = 8  # attention heads at every level (head width = channels / heads)
    cross_attention_dim: int = 512  # width of the action tokens
    temporal_window: int = 4  # temporal attention runs in m x m spatial windows over all frames
    context_frames: int = 1  # Tc: context latents prepended on the frame axis
    horizon: int = 11  # L: future frames predicted in one pass
    concat_context: bool = True  # concatenate the last context latent to every frame's input channels
    scale_shift: bool = True  # FiLM (scale and shift) time conditioning in ResNet blocks; False adds a bias (NOW)
    norm_groups: int = 32  # GroupNorm groups; must divide every level's channels
    dropout: float = 0.0  # dropout inside ResNet blocks and attention
    zero_out: bool = False  # zero-initialise the output conv (the model starts by predicting 0)
    frame_film: bool = False  # FiLM every frame's ResBlocks by the embedding of its own action and offset
    prior_channels: int = 0  # extra input channels per frame: the geometric prior (models/prior.py); 0 = none
    in_kernel: int = 3  # kernel of the input conv; 1 embeds each latent cell alone (cheap with many input channels)

    def validate(self) -> None:
        if len(self.channels) != len(self.attention_levels):
            raise ModelError(
                f"got {len(self.channels)} channel levels and {len(self.attention_levels)} attention flags"
            )
        for name in ("in_channels", "layers_per_block", "heads", "cross_attention_dim", "temporal_window",
                     "context_frames", "horizon", "norm_groups"):
            if int(getattr(self, name)) < 1:
                raise ModelError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not self.channels:
            raise ModelError("channels must name at least one level, got ()")
        for c in self.channels:
            if c % self.norm_groups:
                raise ModelError(f"norm_groups={self.norm_groups} does not divide level channels {c}")
        attn_channels = [c for c, a in zip(self.channels, self.attention_levels, strict=True) if a] + [self.channels[-1]]
        for c in attn_channels:
            if c % self.heads:
                raise ModelError(f"heads={self.heads} does not divide attention channels {c}")
        if not 0.0 <= self.dropout < 1.0:
            raise ModelError(f"dropout must be in [0, 1), got {self.dropout}")
        if self.in_kernel not in (1, 3):
            raise ModelError(f"in_kernel must be 1 or 3, got {self.in_kernel}")
        if self.prior_channels and self.prior_channels <= self.in_channels:
            raise ModelError(f"prior_channels must exceed in_channels ({self.in_channels}): the warped latents plus "
                             f"at least one mask channel, got {self.prior_channels}")


# --------------------------------------------------------------------------------------------
# Small blocks
# --------------------------------------------------------------------------------------------


def to_frames(x: torch.Tensor) -> torch.Tensor:
    """(B, C, T, H, W) -> (B*T, C, H, W): every frame is one image of the batch.

    Plain (NCHW) memory: channels-last made CPU group norms 1.2-2.3x slower at these widths
    (16-48 channels) and convolutions at most 1.1x faster (measured)."""
    return rearrange(x, "b c t h w -> (b t) c h w").contiguous()


class ResBlock(nn.Module):
    """GroupNorm -> SiLU -> conv3x3 -> time conditioning -> GroupNorm -> SiLU -> dropout -> conv3x3, plus skip.

    Frames travel as the batch (B*T images), so convolutions and group norms never mix frames
    (diffusers' UNet3D normalises per frame too).
    """

    def __init__(self, cin: int, cout: int, temb_dim: int, groups: int, dropout: float, scale_shift: bool) -> None:
        super().__init__()
        self.scale_shift = scale_shift
        self.norm1 = nn.GroupNorm(groups, cin, eps=1e-5)
        self.conv1 = nn.Conv2d(cin, cout, 3, padding=1)
        self.time_proj = nn.Linear(temb_dim, cout * (2 if scale_shift else 1))
        self.norm2 = nn.GroupNorm(groups, cout, eps=1e-5)
        self.dropout = nn.Dropout(dropout)
        self.conv2 = nn.Conv2d(cout, cout, 3, padding=1)
        self.skip = nn.Conv2d(cin, cout, 1) if cin != cout else nn.Identity()

    def forward(self, x: torch.Tensor, emb: torch.Tensor) -> torch.Tensor:
        """x (B*T, Cin, H, W); emb (B*T, D): each frame's conditioning (time, step size, and its own action)."""
        h = self.conv1(F.silu(self.norm1(x)))  # (B*T, Cout, H, W)
        cond = self.time_proj(F.silu(emb))[:, :, None, None]  # (B*T, k*Cout, 1, 1), k = 2 with scale_shift
        if self.scale_shift:
            scale, shift = cond.chunk(2, dim=1)  # (B*T, Cout, 1, 1) each
            h = self.norm2(h) * (1 + scale) + shift
        else:
            h = self.norm2(h + cond)
        h = self.conv2(self.dropout(F.silu(h)))  # (B*T, Cout, H, W)
        return self.skip(x) + h


class Downsample(nn.Module):
    """Strided 3x3 conv: halves H and W of every frame."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(channels, channels, 3, stride=2, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(x)  # (B*T, C, H/2, W/2)


class Upsample(nn.Module):
    """Nearest 2x in space (frames are never resampled), then a 3x3 conv."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(channels, channels, 3, padding=1)

    def forward(self, x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
        x = F.interpolate(x, size=size, mode="nearest")  # (B*T, C, 2H, 2W)
        return self.conv(x)


class SpatialTransformer(nn.Module):
    """Per frame: self-attention over H*W, cross-attention to all L action tokens, GEGLU MLP.

    Queries of the cross-attention get a projection of the frame's own offset embedding added,
    so a frame can pick out its own waypoint among the L keys (which carry the same offsets)
    while still seeing the whole action sequence.
    """

    def __init__(self, channels: int, heads: int, context_dim: int, frame_dim: int, groups: int, dropout: float) -> None:
        super().__init__()
        self.norm = nn.GroupNorm(groups, channels, eps=1e-6)
        self.proj_in = nn.Linear(channels, channels)
        self.norm1 = nn.LayerNorm(channels)
        self.self_attn = Attention(channels, heads, dropout=dropout)
        self.norm2 = nn.LayerNorm(channels)
        self.frame_query = nn.Linear(frame_dim, channels, bias=False)
        self.cross_attn = Attention(channels, heads, context_dim=context_dim, dropout=dropout)
        self.norm3 = nn.LayerNorm(channels)
        self.ff = GEGLUFeedForward(channels, dropout=dropout)
        self.proj_out = nn.Linear(channels, channels)  # zero-initialised: the block starts as identity

    def forward(self, x: torch.Tensor, tokens: torch.Tensor, frame_emb: torch.Tensor) -> torch.Tensor:
        """x (B*T, C, H, W), tokens (B*T, L, Dc) each frame's action tokens, frame_emb (B*T, Df) offset features."""
        BT, C, H, W = x.shape
        h = self.norm(x).permute(0, 2, 3, 1).reshape(BT, H * W, C)  # (B*T, H*W, C)
        h = self.proj_in(h)
        h = h + self.self_attn(self.norm1(h))
        q_bias = self.frame_query(frame_emb)[:, None]  # (B*T, 1, C)
        h = h + self.cross_attn(self.norm2(h), context=tokens, q_bias=q_bias)
        h = h + self.ff(self.norm3(h))
        h = self.proj_out(h)
        return x + h.reshape(BT, H, W, C).permute(0, 3, 1, 2)  # (B*T, C, H, W)


def window_side(window: int, size: int) -> int:
    """The side of the temporal-attention windows along an axis of ``size`` cells: ``window`` where it
    divides ``size`` (every square feature map of the presets), else the largest divisor of ``size``
    below it (3 on the 6 rows of a 4:3 map, 6 x 8), so that windows tile every feature map."""
    m = min(window, size)
    while size % m:
        m -= 1
    return m


class TemporalTransformer(nn.Module):
    """Attention across all frames within m x m spatial windows (global over space when H, W <= m).

    Keys and queries carry rotary embeddings of the frames' time offsets (context at 0 and below,
    future frames at their offsets), so attention knows how far apart two frames are in time.
    """

    def __init__(self, channels: int, heads: int, window: int, groups: int, dropout: float) -> None:
        super().__init__()
        self.window = window
        self.norm = nn.GroupNorm(groups, channels, eps=1e-6)
        self.proj_in = nn.Linear(channels, channels)
        self.norm1 = nn.LayerNorm(channels)
        self.attn = Attention(channels, heads, dropout=dropout)
        self.norm2 = nn.LayerNorm(channels)
        self.ff = GEGLUFeedForward(channels, dropout=dropout)
        self.proj_out = nn.Linear(channels, channels)  # zero-initialised: the block starts as identity

    def forward(self, x: torch.Tensor, times: torch.Tensor) -> torch.Tensor:
        """x (B*T, C, H, W), times (B, T) frame offsets."""
        B, T = times.shape
        H, W = x.shape[-2:]
        mh, mw = window_side(self.window, H), window_side(self.window, W)
        h = self.norm(x).permute(0, 2, 3, 1)  # (B*T, H, W, C)
        h = rearrange(h, "(b t) (nh mh) (nw mw) c -> (b nh nw) (t mh mw) c", t=T, mh=mh, mw=mw)  # (B*nW, T*m*m, C)
        nwin = h.shape[0] // B
        pos = repeat(times, "b t -> (b n) (t m)", n=nwin, m=mh * mw)  # (B*nW, T*m*m)
        h = self.proj_in(h)
        h = h + self.attn(self.norm1(h), positions=pos)
        h = h + self.ff(self.norm2(h))
        h = self.proj_out(h)
        h = rearrange(h, "(b nh nw) (t mh mw) c -> (b t) (nh mh) (nw mw) c", b=B, nh=H // mh, t=T, mh=mh)
        return x + h.permute(0, 3, 1, 2).contiguous()  # (B*T, C, H, W)


class Layer(nn.Module):
    """One U-Net layer: a ResBlock, then (optionally) spatial and temporal transformers."""

    def __init__(self, cin: int, cout: int, attention: bool, cfg: UNet3DConfig, temb_dim: int, frame_dim: int) -> None:
        super().__init__()
        g, p = cfg.norm_groups, cfg.dropout
        self.res = ResBlock(cin, cout, temb_dim, g, p, cfg.scale_shift)
        self.spatial = SpatialTransformer(cout, cfg.heads, cfg.cross_attention_dim, frame_dim, g, p) if attention else None
        self.temporal = TemporalTransformer(cout, cfg.heads, cfg.temporal_window, g, p) if attention else None

    def forward(self, x: torch.Tensor, emb: torch.Tensor, tokens: torch.Tensor, frame_emb: torch.Tensor,
                times: torch.Tensor) -> torch.Tensor:
        """x (B*T, Cin, H, W), emb (B*T, D), tokens (B*T, L, Dc), frame_emb (B*T, Df), times (B, T)."""
        x = self.res(x, emb)  # (B*T, Cout, H, W)
        if self.spatial is not None:
            x = self.spatial(x, tokens, frame_emb)
            x = self.temporal(x, times)
        return x


# --------------------------------------------------------------------------------------------
# The model
# --------------------------------------------------------------------------------------------


class UNet3D(nn.Module):
    """forward(x_t, t, d, context, actions, offsets=None, prior=None) -> (B, C, L, H, W), all L frames in one pass.

    ``frame_film``: besides cross-attending to the whole action sequence, every frame's ResBlocks
    are scaled and shifted (FiLM, as DiT's adaLN and NWM condition on actions) by an embedding of
    its own action and offset added to the time embedding; context frames get the identity pose at
    their (non-positive) offsets. This reaches every level, the full-resolution one included,
    where the tiny preset has no attention. ``prior_channels``: ``prior`` (B, Cp, L, H, W) is
    concatenated to the future frames' input channels (the geometric prior, ``models/prior.py``);
    context frames get their own latents and an all-ones mask in those channels.
    """

    kind: ClassVar[str] = "one-step-video"

    def __init__(self, config: UNet3DConfig) -> None:
        super().__init__()
        self.config = config
        cfg = config
        ch = cfg.channels
        temb_dim = 4 * ch[0]
        self.frame_dim = ch[0]  # width of the sinusoidal frame-offset features fed to every frame query

        # conditioning: flow time t and step size d (half the embedding each, as NOW), action tokens
        self.t_embed = ScalarEmbedder(temb_dim // 2, freq_dim=ch[0], scale=1000.0)
        self.d_embed = ScalarEmbedder(temb_dim - temb_dim // 2, freq_dim=ch[0], scale=1000.0)
        self.action_embed = ActionEncoder(cfg.cross_attention_dim)
        self.offset_embed = ScalarEmbedder(cfg.cross_attention_dim, freq_dim=self.frame_dim)

        self.frame_cond = nn.Linear(cfg.cross_attention_dim, temb_dim) if cfg.frame_film else None
        cin = cfg.in_channels * (2 if cfg.concat_context else 1) + cfg.prior_channels
        self.conv_in = nn.Conv2d(cin, ch[0], cfg.in_kernel, padding=cfg.in_kernel // 2)

        self.down = nn.ModuleList()
        self.downsamplers = nn.ModuleList()
        skip_channels = [ch[0]]
        c_prev = ch[0]
        for i, (c, attn) in enumerate(zip(ch, cfg.attention_levels, strict=True)):
            layers = nn.ModuleList()
            for j in range(cfg.layers_per_block):
                layers.append(Layer(c_prev if j == 0 else c, c, attn, cfg, temb_dim, self.frame_dim))
                skip_channels.append(c)
            self.down.append(layers)
            last = i == len(ch) - 1
            self.downsamplers.append(nn.Identity() if last else Downsample(c))
            if not last:
                skip_channels.append(c)
            c_prev = c

        self.mid = nn.ModuleList([
            Layer(ch[-1], ch[-1], True, cfg, temb_dim, self.frame_dim),
            Layer(ch[-1], ch[-1], False, cfg, temb_dim, self.frame_dim),
        ])

        self.up = nn.ModuleList()
        self.upsamplers = nn.ModuleList()
        for i, (c, attn) in reversed(list(enumerate(zip(ch, cfg.attention_levels, strict=True)))):
            layers = nn.ModuleList()
            for _ in range(cfg.layers_per_block + 1):
                layers.append(Layer(c_prev + skip_channels.pop(), c, attn, cfg, temb_dim, self.frame_dim))
                c_prev = c
            self.up.append(layers)
            self.upsamplers.append(Upsample(c) if i > 0 else nn.Identity())

        self.norm_out = nn.GroupNorm(cfg.norm_groups, ch[0], eps=1e-5)
        self.conv_out = nn.Conv2d(ch[0], cfg.in_channels, 3, padding=1)
        self.initialize_weights()

    def initialize_weights(self) -> None:
        """All initialisation in one place.

        PyTorch's default init for convs and linears (as diffusers' UNets use), unit/zero
        norms, and zero-initialised out-projections of every spatial and temporal transformer,
        so each starts as the identity. The output conv is NOT zeroed: with the concat path the
        freshly built network already maps the context frame into every future frame, and its
        outputs depend on t, d and the context from step one. ``zero_out`` zeroes it anyway: when
        the model predicts the change from the current frame in data space, a zero output is
        copy-the-current-frame, and training starts from that baseline instead of from noise.
        """
        for m in self.modules():
            if isinstance(m, nn.Linear | nn.Conv2d):
                m.reset_parameters()
            elif isinstance(m, nn.GroupNorm | nn.LayerNorm):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)
        for m in self.modules():
            if isinstance(m, SpatialTransformer | TemporalTransformer):
                nn.init.zeros_(m.proj_out.weight)
                nn.init.zeros_(m.proj_out.bias)
        if self.frame_cond is not None:  # per-frame FiLM starts at zero: the model starts as without it
            nn.init.zeros_(self.frame_cond.weight)
            nn.init.zeros_(self.frame_cond.bias)
        if self.config.zero_out:
            nn.init.zeros_(self.conv_out.weight)
            nn.init.zeros_(self.conv_out.bias)

    def _embed_input(self, x_t: torch.Tensor, context: torch.Tensor, prior: torch.Tensor | None) -> torch.Tensor:
        """conv_in of [frames | repeated current frame | prior] per frame, one input group at a time.

        x_t (B, C, L, H, W), context (B, C, Tc, H, W), prior (B, Cp, L, H, W) -> (B*T, C0, H, W).
        Context frames get their own latents and an all-ones mask in the prior's channels.
        """
        cfg = self.config
        B, C, Tc = context.shape[:3]
        L = x_t.shape[2]
        w, pad = self.conv_in.weight, self.conv_in.padding
        w_frame, rest = w[:, :C], w[:, C:]  # the noisy / context frame's own channels first
        h = F.conv2d(to_frames(torch.cat([context, x_t], dim=2)), w_frame, self.conv_in.bias, padding=pad)
        h = h.view(B, Tc + L, *h.shape[1:])  # (B, T, C0, H, W)
        if cfg.concat_context:
            w_last, rest = rest[:, :C], rest[:, C:]
            h = h + F.conv2d(context[:, :, -1], w_last, padding=pad)[:, None]  # once per sample, every frame
        if prior is not None:
            w_warp, w_mask = rest[:, :C], rest[:, C:]
            fut = F.conv2d(to_frames(prior.to(x_t.dtype)), rest, padding=pad).view(B, L, *h.shape[2:])
            ones = context.new_ones((B * Tc, cfg.prior_channels - C, *context.shape[-2:]))
            ctx = F.conv2d(to_frames(context), w_warp, padding=pad) + F.conv2d(ones, w_mask, padding=pad)
            h = h + torch.cat([ctx.view(B, Tc, *h.shape[2:]), fut], dim=1)  # a context frame is its own warp
        return h.reshape(B * (Tc + L), *h.shape[2:])

    def check_inputs(self, x_t: torch.Tensor, t: torch.Tensor, d: torch.Tensor, context: torch.Tensor,
                     actions: torch.Tensor, offsets: torch.Tensor | None, prior: torch.Tensor | None) -> torch.Tensor:
        """:meth:`forward`'s inputs checked (a :class:`ModelError` naming both values); the offsets (B, L)."""
        cfg = self.config
        offsets = check_inputs(x_t, t, d, context, actions, offsets, in_channels=cfg.in_channels,
                               context_frames=cfg.context_frames, horizon=cfg.horizon)
        if cfg.prior_channels and (prior is None or prior.shape != (x_t.shape[0], cfg.prior_channels, *x_t.shape[2:])):
            got = "none" if prior is None else tuple(prior.shape)
            raise ModelError(f"this model reads a geometric prior of shape (B, {cfg.prior_channels}, L, H, W) = "
                             f"{(x_t.shape[0], cfg.prior_channels, *x_t.shape[2:])}; got {got}")
        if not cfg.prior_channels and prior is not None:
            raise ModelError("this model was built without a geometric prior (prior_channels=0) but got one")
        return offsets

    def conditioning(self, t: torch.Tensor, d: torch.Tensor, actions: torch.Tensor, offsets: torch.Tensor,
                     context_frames: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Every frame's conditioning: t d (B,), actions (B, L, 4), offsets (B, L) -> emb (B, T, 4*C0) of
        each frame's ResBlocks, action tokens (B, L, Dc), frame offset features (B, T, C0), times (B, T)."""
        B, Tc = actions.shape[0], context_frames
        T = Tc + actions.shape[1]
        ctx_times = torch.arange(1 - Tc, 1, device=actions.device).expand(B, Tc)  # (B, Tc): last context at 0
        times = torch.cat([ctx_times.to(offsets.dtype), offsets], dim=1).float()  # (B, Tc+L)
        emb = torch.cat([self.t_embed(t), self.d_embed(d)], dim=1)  # (B, 4*C0)
        tokens = self.action_embed(actions) + self.offset_embed(offsets.float())  # (B, L, Dc)
        frame_emb = sinusoidal_embedding(times, self.frame_dim).to(tokens.dtype)  # (B, T, C0)
        if self.frame_cond is not None:
            identity = actions.new_tensor([0.0, 0.0, 1.0, 0.0]).expand(B, Tc, 4)  # context frames: no motion
            ctx_tokens = self.action_embed(identity) + self.offset_embed(ctx_times.float())  # (B, Tc, Dc)
            per_frame = emb[:, None] + self.frame_cond(torch.cat([ctx_tokens, tokens], dim=1))  # (B, T, 4*C0)
        else:
            per_frame = emb[:, None].expand(B, T, emb.shape[1])  # (B, T, 4*C0)
        return per_frame, tokens, frame_emb, times

    def forward(
        self,
        x_t: torch.Tensor,
        t: torch.Tensor,
        d: torch.Tensor,
        context: torch.Tensor,
        actions: torch.Tensor,
        offsets: torch.Tensor | None = None,
        prior: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """x_t (B, C, L, H, W) noisy futures, t d (B,), context (B, C, Tc, H, W), actions (B, L, 4), offsets (B, L),
        prior (B, Cp, L, H, W) when the model was built with prior_channels = Cp."""
        offsets = self.check_inputs(x_t, t, d, context, actions, offsets, prior)
        Tc, T = context.shape[2], context.shape[2] + x_t.shape[2]
        emb, tokens, frame_emb, times = self.conditioning(t, d, actions, offsets, Tc)
        emb = emb.flatten(0, 1)  # (B*T, 4*C0): every frame's own conditioning
        tokens = repeat(tokens, "b l d -> (b t) l d", t=T)  # (B*T, L, Dc): every frame sees every action
        frame_emb = frame_emb.flatten(0, 1)  # (B*T, C0)

        with record_function("conv_in"):  # a profiler label (benchmarks/plan_step.py --profile)
            x = self._embed_input(x_t, context, prior)  # (B*T, C0, H, W)

        skips = [x]
        for layers, downsample in zip(self.down, self.downsamplers, strict=True):
            for layer in layers:
                x = layer(x, emb, tokens, frame_emb, times)
                skips.append(x)
            if not isinstance(downsample, nn.Identity):
                x = downsample(x)  # (B*T, Ci, H/2, W/2)
                skips.append(x)

        for layer in self.mid:
            x = layer(x, emb, tokens, frame_emb, times)

        for layers, upsample in zip(self.up, self.upsamplers, strict=True):
            for layer in layers:
                x = torch.cat([x, skips.pop()], dim=1)  # (B*T, Ci + Cskip, h, w)
                x = layer(x, emb, tokens, frame_emb, times)
            if not isinstance(upsample, nn.Identity):
                x = upsample(x, size=tuple(skips[-1].shape[-2:]))  # (B*T, Ci, 2h, 2w)

        with record_function("conv_out"):
            x = self.conv_out(F.silu(self.norm_out(x)))  # (B*T, C, H, W)
        x = rearrange(x, "(b t) c h w -> b c t h w", t=T)  # (B, C, T, H, W)
        return x[:, :, Tc:].contiguous()  # (B, C, L, H, W)


# --------------------------------------------------------------------------------------------
# Presets
# --------------------------------------------------------------------------------------------

PRESETS: dict[str, UNet3DConfig] = {
    # CPU-trainable: 64 px RGB+depth through the pixel codec (space-to-depth 4 -> 64 ch at 16x16)
    # is built with in_channels=64; the default 4 matches SD-VAE latents. No attention at the
    # full-resolution level: there it took 60% of a training step on 2 CPU cores (measured).
    "unet3d-tiny": UNet3DConfig(
        channels=(32, 48, 64), attention_levels=(False, True, True), layers_per_block=1, heads=4,
        cross_attention_dim=128, norm_groups=8,
    ),
    # The planning model for CPUs: narrower, attention only at the coarsest level, a 1x1 input conv
    # (the geometric prior brings 80 input channels more), per-frame FiLM so actions reach every
    # level. Measured by benchmarks/plan_step.py; used with model.geometric_prior=true.
    "unet3d-cpu": UNet3DConfig(
        channels=(16, 32, 64), attention_levels=(False, False, True), layers_per_block=1, heads=4,
        cross_attention_dim=128, norm_groups=8, frame_film=True, in_kernel=1,
    ),
    # A faster, weaker planning model: half as wide again and no attention at any down or up level.
    # Its one attention layer is the mid block's (every preset has it: spatial + temporal attention
    # and the cross-attention to the actions, at the coarsest 4 x 4 of a 16 x 16 input); elsewhere the
    # actions reach the network through per-frame FiLM and the geometric prior.
    # One 33-candidate pass 0.25-0.27 s against unet3d-cpu's 0.80-0.88, a plan step 2.34 s against
    # 3.44 s on 2 CPU cores (docs/results.md, "A narrower planning model"); ships as
    # unet3d-cpu-fast-apartments.
    "unet3d-cpu-fast": UNet3DConfig(
        channels=(8, 16, 32), attention_levels=(False, False, False), layers_per_block=1, heads=4,
        cross_attention_dim=128, norm_groups=4, frame_film=True, in_kernel=1,
    ),
    "unet3d-small": UNet3DConfig(
        channels=(64, 128, 192, 192), attention_levels=(True, True, True, False), layers_per_block=1, heads=8,
        cross_attention_dim=256, norm_groups=32,
    ),
    # NOW's config/model.json: 128/256/512/512, 2 layers, 8 heads, 512-wide action tokens,
    # 16x16x4 SD-VAE latents from 128 px. Time conditioning is additive as in NOW (FiLM would add
    # 4.1M parameters and miss the paper's 175.7M count).
    "unet3d-paper": UNet3DConfig(
        channels=(128, 256, 512, 512), attention_levels=(True, True, True, False), layers_per_block=2, heads=8,
        cross_attention_dim=512, norm_groups=32, scale_shift=False,
    ),
}
