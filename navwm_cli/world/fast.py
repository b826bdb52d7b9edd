"""The planning runtime of a ``unet3d`` network: the same weights, the same function, run faster on CPUs.

:class:`FastUNet3D` wraps a trained :class:`~navwm_cli.models.unet3d.UNet3D` (it shares its
parameters; nothing is copied or retrained) and computes the same forward pass with three
changes that do not change what the network computes, only how much memory it moves:

* **channels-last activations.** Every frame's feature map is stored (H, W, C), the layout
  oneDNN's convolutions run in without a reorder before and after every call: at the widths of
  the CPU presets (16-64 channels on 4 x 4 to 16 x 16 maps) a 3 x 3 convolution took 1.3-3.5x
  less time in it than in plain NCHW (``benchmarks/plan_step.py --profile`` prints the layers).
  The attention blocks read that layout as tokens without a permute.
* **fused group norms.** A GroupNorm, the ResBlock's FiLM scale and shift after it and the SiLU
  after that are one per-(frame, channel) affine map ``x * a + b`` (its statistics from one sum
  and one sum of squares per channel) and one in-place SiLU: two passes over the activations
  where eager PyTorch made five, and none of them a reorder.
* **the current frame once.** When every row of the batch has the same context (the planner's
  candidates all start from the current frame) and the same flow time and step size, the context
  frames' features do not depend on the candidate until the first layer that mixes frames or
  reads the actions (a spatial or temporal transformer): those levels compute them once and
  broadcast them.

The outputs equal the eager network's to float32 rounding (the sums are associated differently):
``tests/test_world_fast.py`` holds them to :data:`PARITY_TOLERANCE` on the shipped models.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import ClassVar

import torch
import torch.nn.functional as F
from einops import rearrange, repeat
from torch import nn
from torch.autograd.profiler import record_function

from navwm_cli.models.common import Attention, GEGLUFeedForward
from navwm_cli.models.unet3d import Layer, ResBlock, SpatialTransformer, TemporalTransformer, UNet3D, window_side

#: Largest |fast - eager| allowed on the network's outputs (latents of order 1), float32.
PARITY_TOLERANCE = 1e-4
SHORT_SEQUENCE = 64  # attention over at most this many queries and keys runs as plain matrix products
CHANNELS_LAST = torch.channels_last


def norm_affine(x: torch.Tensor, norm: nn.GroupNorm, scale: torch.Tensor | None = None,
                shift: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """(a, b), each (N, C, 1, 1), with ``norm(x) * (1 + scale) + shift == x * a + b`` for x (N, C, H, W).

    The group statistics come from one sum and one sum of squares per channel (float64 where they
    are combined, so that the variance does not lose digits to the mean), which on these small maps
    is a tenth of the time of a two-pass variance."""
    N, C = x.shape[:2]
    G = norm.num_groups
    flat = x.permute(0, 2, 3, 1).reshape(N, -1, C)  # (N, H*W, C): a view of a channels-last map
    count = flat.shape[1] * (C // G)
    s1 = flat.sum(1).double().view(N, G, -1).sum(-1) / count  # (N, G) group means
    s2 = (flat * flat).sum(1).double().view(N, G, -1).sum(-1) / count  # (N, G) group means of squares
    rstd = (s2 - s1 * s1).clamp_min(0.0).add(norm.eps).rsqrt()  # (N, G)
    rstd, mean = (v.repeat_interleave(C // G, dim=1).float() for v in (rstd, s1))  # (N, C) each
    a = rstd * norm.weight  # (N, C)
    b = norm.bias - mean * a  # (N, C)
    if scale is not None:
        a, b = a * (1 + scale), b * (1 + scale)
    if shift is not None:
        b = b + shift
    return a[:, :, None, None], b[:, :, None, None]


def norm_silu(x: torch.Tensor, norm: nn.GroupNorm, scale: torch.Tensor | None = None,
              shift: torch.Tensor | None = None) -> torch.Tensor:
    """``silu(norm(x) * (1 + scale) + shift)`` in two passes, in x's memory layout."""
    a, b = norm_affine(x, norm, scale, shift)
    return F.silu(torch.addcmul(b, x, a), inplace=True)


def res_block(block: ResBlock, x: torch.Tensor, emb: torch.Tensor) -> torch.Tensor:
    """:class:`~navwm_cli.models.unet3d.ResBlock` on channels-last x (N, Cin, H, W); emb (N, D)."""
    h = block.conv1(norm_silu(x, block.norm1))  # (N, Cout, H, W)
    cond = block.time_proj(F.silu(emb))  # (N, k*Cout)
    if block.scale_shift:
        scale, shift = cond.chunk(2, dim=1)  # (N, Cout) each
        h = norm_silu(h, block.norm2, scale, shift)
    else:  # the bias goes in before the norm: norm(h + cond) is h's norm with its mean moved by cond
        h = F.silu(F.group_norm(h + cond[:, :, None, None], block.norm2.num_groups, block.norm2.weight,
                                block.norm2.bias, block.norm2.eps))
    h = block.conv2(h)  # (N, Cout, H, W)
    return h.add_(block.skip(x))


def attend(attn: Attention, q: torch.Tensor, k: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Multi-head attention of projected q (B, N, D) over k, v (B, M, D), then ``attn``'s output projection.

    Short sequences by two matrix products and a softmax, which beat PyTorch's fused CPU kernel
    1.1-3.5x at 16 tokens and lose to it at 192 (measured)."""
    q, k, v = (t.unflatten(-1, (attn.heads, -1)).transpose(1, 2) for t in (q, k, v))  # (B, h, N, Dh)
    if max(q.shape[2], k.shape[2]) > SHORT_SEQUENCE:
        out = F.scaled_dot_product_attention(q, k, v)  # (B, h, N, Dh)
    else:
        scores = torch.matmul(q, k.transpose(-1, -2)).mul_(q.shape[-1] ** -0.5)  # (B, h, N, M)
        out = torch.matmul(scores.softmax(-1), v)  # (B, h, N, Dh)
    return attn.to_out(out.transpose(1, 2).flatten(2))  # (B, N, D)


def rotary_tables(positions: torch.Tensor, heads: int, head_dim: int) -> tuple[torch.Tensor, torch.Tensor]:
    """cos, sin (B, N, heads*head_dim) with ``x * cos + rotate_half(x) * sin`` equal to
    :func:`~navwm_cli.models.common.apply_rotary` on every head of x (B, N, heads*head_dim)."""
    half = head_dim // 2
    freqs = 10000.0 ** (-torch.arange(half, device=positions.device, dtype=torch.float32) / max(half, 1))
    ang = positions.float()[..., None] * freqs  # (B, N, half), as apply_rotary computes it
    rest = head_dim - 2 * half  # an odd head width leaves its last value unrotated
    cos = torch.cat([ang.cos(), ang.cos(), ang.new_ones((*ang.shape[:-1], rest))], -1)  # (B, N, Dh)
    sin = torch.cat([ang.sin(), ang.sin(), ang.new_zeros((*ang.shape[:-1], rest))], -1)
    return cos.repeat(1, 1, heads), sin.repeat(1, 1, heads)  # (B, N, heads*Dh)


def rotated_weight(w: torch.Tensor, heads: int) -> torch.Tensor:
    """The rows of a projection (heads*Dh, Din) permuted and negated as rotate_half permutes and negates its
    outputs (per head: the second half negated first, then the first half), so ``x @ rotated.T`` is
    ``rotate_half(x @ w.T)`` exactly."""
    out = torch.zeros_like(w).view(heads, -1, w.shape[1])  # (heads, Dh, Din)
    per_head = w.view(heads, -1, w.shape[1])
    half = per_head.shape[1] // 2
    out[:, :half] = -per_head[:, half:2 * half]
    out[:, half:2 * half] = per_head[:, :half]
    return out.view_as(w)


def rotary_attention(attn: Attention, x: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    """Self-attention with rotary positions (:class:`~navwm_cli.models.common.Attention` with ``positions``):
    each rotated projection as one matrix product with the rotation folded into its weights."""
    heads = attn.heads
    qq = F.linear(x, torch.cat([attn.to_q.weight, rotated_weight(attn.to_q.weight, heads)]))  # (B, N, 2D)
    kk = F.linear(x, torch.cat([attn.to_k.weight, rotated_weight(attn.to_k.weight, heads)]))  # (B, N, 2D)
    D = qq.shape[-1] // 2
    q = torch.addcmul(qq[..., :D] * cos, qq[..., D:], sin)  # (B, N, D)
    k = torch.addcmul(kk[..., :D] * cos, kk[..., D:], sin)
    return attend(attn, q, k, attn.to_v(x))


def feed_forward(ff: GEGLUFeedForward, x: torch.Tensor) -> torch.Tensor:
    """:class:`~navwm_cli.models.common.GEGLUFeedForward` (eval) with its two halves as two matrix products:
    the GELU then reads a contiguous array (2.5x faster than the strided half of one product's output)."""
    w, b = ff.proj_in.weight, ff.proj_in.bias
    half = w.shape[0] // 2
    gate = F.gelu(F.linear(x, w[half:], b[half:]))  # (..., 4D)
    return ff.proj_out(gate.mul_(F.linear(x, w[:half], b[:half])))  # (..., D)


def spatial(block: SpatialTransformer, x: torch.Tensor, tokens: torch.Tensor, frame_emb: torch.Tensor) -> torch.Tensor:
    """:class:`~navwm_cli.models.unet3d.SpatialTransformer` on channels-last x (B*T, C, H, W); ``tokens``
    (B, L, Dc) once per sample (their keys and values are every frame's of the sample)."""
    BT, C, H, W = x.shape
    B = tokens.shape[0]
    a, b = norm_affine(x, block.norm)
    h = torch.addcmul(b, x, a).permute(0, 2, 3, 1).reshape(BT, H * W, C)  # (B*T, H*W, C): a view
    h = block.proj_in(h)
    sa, ca = block.self_attn, block.cross_attn
    n = block.norm1(h)
    h = h.add_(attend(sa, sa.to_q(n), sa.to_k(n), sa.to_v(n)))
    q = ca.to_q(block.norm2(h)).add_(block.frame_query(frame_emb)[:, None])  # (B*T, H*W, C)
    k, v = (repeat(f(tokens), "b l c -> (b t) l c", t=BT // B) for f in (ca.to_k, ca.to_v))  # (B*T, L, C)
    h = h.add_(attend(ca, q, k, v))
    h = h.add_(feed_forward(block.ff, block.norm3(h)))
    h = block.proj_out(h)  # (B*T, H*W, C)
    return h.view(BT, H, W, C).permute(0, 3, 1, 2).add_(x)  # (B*T, C, H, W) channels-last


def temporal(block: TemporalTransformer, x: torch.Tensor, times: torch.Tensor) -> torch.Tensor:
    """:class:`~navwm_cli.models.unet3d.TemporalTransformer` on channels-last x (B*T, C, H, W)."""
    B, T = times.shape
    C, H, W = x.shape[1:]
    mh, mw = window_side(block.window, H), window_side(block.window, W)
    a, b = norm_affine(x, block.norm)
    h = torch.addcmul(b, x, a).permute(0, 2, 3, 1)  # (B*T, H, W, C)
    h = rearrange(h, "(b t) (nh mh) (nw mw) c -> (b nh nw) (t mh mw) c", t=T, mh=mh, mw=mw)  # (B*nW, T*m*m, C)
    pos = repeat(times, "b t -> (b n) (t m)", n=h.shape[0] // B, m=mh * mw)  # (B*nW, T*m*m)
    cos, sin = rotary_tables(pos, block.attn.heads, C // block.attn.heads)  # (B*nW, T*m*m, C) each
    h = block.proj_in(h)
    h = h.add_(rotary_attention(block.attn, block.norm1(h), cos, sin))
    h = h.add_(feed_forward(block.ff, block.norm2(h)))
    h = block.proj_out(h)
    h = rearrange(h, "(b nh nw) (t mh mw) c -> (b t) (nh mh) (nw mw) c", b=B, nh=H // mh, t=T, mh=mh)
    return h.permute(0, 3, 1, 2).add_(x)  # (B*T, C, H, W) channels-last


def layer(block: Layer, x: torch.Tensor, emb: torch.Tensor, tokens: torch.Tensor, frame_emb: torch.Tensor,
          times: torch.Tensor) -> torch.Tensor:
    """:class:`~navwm_cli.models.unet3d.Layer` on channels-last x (B*T, Cin, H, W)."""
    x = res_block(block.res, x, emb)
    if block.spatial is not None:
        x = spatial(block.spatial, x, tokens, frame_emb)
        x = temporal(block.temporal, x, times)
    return x



def frames_cl(x: torch.Tensor) -> torch.Tensor:
    """(B, C, T, H, W) -> (B*T, C, H, W) channels-last: every frame one image (a view when x is stored (B, T, H, W, C))."""
    B, C, T, H, W = x.shape
    return x.permute(0, 2, 3, 4, 1).reshape(B * T, H, W, C).permute(0, 3, 1, 2)


def nhwc(x: torch.Tensor) -> torch.Tensor:
    """A channels-last (N, C, H, W) map as the (N, H, W, C) array it is stored as (a view)."""
    return x.permute(0, 2, 3, 1)


def from_nhwc(x: torch.Tensor) -> torch.Tensor:
    """(..., H, W, C) -> (N, C, H, W) channels-last, N the product of the leading axes."""
    return x.reshape(-1, *x.shape[-3:]).permute(0, 3, 1, 2)


class Frames:
    """One level's activations of B samples x T = Tc + L frames, channels-last, in one of three forms.

    ``split``: the context frames of ``Bc`` samples (``ctx``, Bc*Tc rows; Bc = 1 when every sample has the
    same context) and every sample's futures (``fut``, B*L rows), before the first layer that mixes frames
    or reads the actions. ``joined``: ``all``, B*T rows, each sample's Tc context frames before its L
    futures (the eager network's order), from that layer to the last such layer. ``futures``: ``fut``
    alone after it, where the context frames' features feed only their own outputs, which are dropped."""

    def __init__(self, B: int, Tc: int, ctx: torch.Tensor | None = None, fut: torch.Tensor | None = None,
                 all: torch.Tensor | None = None) -> None:
        self.B, self.Tc, self.ctx, self.fut, self.all = B, Tc, ctx, fut, all

    @property
    def form(self) -> str:
        return "joined" if self.all is not None else "split" if self.ctx is not None else "futures"

    def map(self, fn: Callable[..., torch.Tensor], emb: Frames | None = None) -> Frames:
        """A per-frame function ``fn(x)``, or ``fn(x, e)`` with ``emb`` in the same form, on every row kept."""
        def run(name: str) -> torch.Tensor | None:
            x = getattr(self, name)
            if x is None:
                return None
            return fn(x) if emb is None else fn(x, getattr(emb, name))

        return Frames(self.B, self.Tc, run("ctx"), run("fut"), run("all"))

    def joined(self) -> torch.Tensor:
        """(B*T, C, H, W) channels-last: every sample's context frames, then its futures."""
        if self.all is not None:
            return self.all
        if self.ctx is None or self.fut is None:
            raise ValueError("the context frames were dropped after the last layer that reads them")
        B, Tc = self.B, self.Tc
        C, H, W = self.fut.shape[1:]
        out = self.fut.new_empty((B, Tc + self.fut.shape[0] // B, H, W, C))  # (B, T, H, W, C)
        out[:, :Tc] = nhwc(self.ctx).view(-1, Tc, H, W, C)  # Bc = 1 broadcasts over the samples
        out[:, Tc:] = nhwc(self.fut).view(B, -1, H, W, C)
        return from_nhwc(out)

    def futures(self) -> torch.Tensor:
        """(B*L, C, H, W) channels-last: the futures' rows alone."""
        if self.fut is not None:
            return self.fut
        assert self.all is not None
        C, H, W = self.all.shape[1:]
        return from_nhwc(nhwc(self.all).view(self.B, -1, H, W, C)[:, self.Tc:].contiguous())

    def cat(self, skip: Frames) -> Frames:
        """Channels of ``self`` then ``skip`` (the U-Net's skip connection), in ``self``'s form, one copy."""
        if self.form == "split":
            if skip.form != "split":
                raise ValueError(f"a {skip.form} skip cannot follow split frames")
            return Frames(self.B, self.Tc, cat_channels(self.ctx, skip.ctx), cat_channels(self.fut, skip.fut))
        if self.form == "futures":
            return Frames(self.B, self.Tc, fut=cat_channels(self.fut, skip.futures()))
        if skip.form == "joined":
            return Frames(self.B, self.Tc, all=cat_channels(self.all, skip.all))
        assert self.all is not None and skip.ctx is not None and skip.fut is not None
        B, Tc = self.B, self.Tc
        Cx, H, W = self.all.shape[1:]
        Cs = skip.fut.shape[1]
        out = self.all.new_empty((B, self.all.shape[0] // B, H, W, Cx + Cs))  # (B, T, H, W, Cx + Cs)
        out[..., :Cx] = nhwc(self.all).view(B, -1, H, W, Cx)
        out[:, :Tc, ..., Cx:] = nhwc(skip.ctx).view(-1, Tc, H, W, Cs)
        out[:, Tc:, ..., Cx:] = nhwc(skip.fut).view(B, -1, H, W, Cs)
        return Frames(B, Tc, all=from_nhwc(out))


def cat_channels(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Channels-last (N, Ca, H, W) and (N, Cb, H, W) -> channels-last (N, Ca + Cb, H, W)."""
    return torch.cat([a, b], dim=1)  # torch keeps the inputs' channels-last layout


class FastUNet3D(nn.Module):
    """A trained ``UNet3D`` run channels-last with fused norms and the context computed once (module docstring).

    ``forward`` takes the eager network's inputs and returns what it returns (a view stored frame by
    frame, channels-last: (B, C, L, H, W) with strides of (B, L, H, W, C)); ``context`` may also have one
    row for the whole batch, which is how the runtime world model hands it the planner's candidates.
    A batch of one runs the eager network: there the fast path's extra small operations cost more than
    the memory traffic they save (11 frames of the shipped model: 1.13x eager's time, measured)."""

    kind: ClassVar[str] = UNet3D.kind

    def __init__(self, net: UNet3D) -> None:
        super().__init__()
        if not isinstance(net, UNet3D):
            raise TypeError(f"FastUNet3D runs a UNet3D, got {type(net).__name__}")
        self.net = net.eval()
        self.config = net.config
        layers = [*(b for level in net.down for b in level), *net.mid, *(b for level in net.up for b in level)]
        # Every block's name in the eager network (down.0.0, mid.1, downsamplers.1, ...): the profiler's labels.
        self.names = {id(m): name for name, m in net.named_modules() if name}
        attention = [b for b in layers if b.spatial is not None]
        self.first_attention = attention[0] if attention else None  # from here the frames are joined
        self.last_attention = attention[-1] if attention else None  # after it only the futures are kept

    def embed_input(self, x_t: torch.Tensor, context: torch.Tensor, prior: torch.Tensor | None) -> Frames:
        """conv_in of every frame as :meth:`UNet3D._embed_input` computes it, in the split form.

        x_t (B, C, L, H, W), context (Bc, C, Tc, H, W) with Bc = 1 or B, prior (B, Cp, L, H, W)."""
        net, cfg = self.net, self.config
        B, C, L, H, W = x_t.shape
        Bc, Tc = context.shape[0], context.shape[2]
        w, bias, pad = net.conv_in.weight, net.conv_in.bias, net.conv_in.padding
        w_frame, rest = w[:, :C], w[:, C:]  # the noisy / context frame's own channels first
        ctx_frames = frames_cl(context)  # (Bc*Tc, C, H, W)
        ctx = F.conv2d(ctx_frames, w_frame, bias, padding=pad)  # (Bc*Tc, C0, H, W)
        fut = F.conv2d(frames_cl(x_t), w_frame, bias, padding=pad)  # (B*L, C0, H, W)
        C0 = fut.shape[1]
        if cfg.concat_context:
            w_last, rest = rest[:, :C], rest[:, C:]
            last = nhwc(F.conv2d(frames_cl(context[:, :, -1:]), w_last, padding=pad))  # (Bc, H, W, C0)
            nhwc(ctx).view(Bc, Tc, H, W, C0).add_(last[:, None])  # once per sample, every frame
            nhwc(fut).view(B, L, H, W, C0).add_(last[:, None])
        if prior is not None:
            w_warp, w_mask = rest[:, :C], rest[:, C:]
            fut = fut.add_(F.conv2d(frames_cl(prior.to(x_t.dtype)), rest, padding=pad))
            ones = context.new_ones((1, cfg.prior_channels - C, H, W)).contiguous(memory_format=CHANNELS_LAST)
            ctx = ctx.add_(F.conv2d(ctx_frames, w_warp, padding=pad)).add_(F.conv2d(ones, w_mask, padding=pad))
        return Frames(B, Tc, ctx=ctx, fut=fut)

    def forward(self, x_t: torch.Tensor, t: torch.Tensor, d: torch.Tensor, context: torch.Tensor,
                actions: torch.Tensor, offsets: torch.Tensor | None = None,
                prior: torch.Tensor | None = None) -> torch.Tensor:
        """x_t (B, C, L, H, W), t d (B,), context (B or 1, C, Tc, H, W), actions (B, L, 4), offsets (B, L),
        prior (B, Cp, L, H, W) -> (B, C, L, H, W), as :meth:`UNet3D.forward`."""
        net = self.net
        B, L = x_t.shape[0], x_t.shape[2]
        if B == 1:  # one candidate: per-operation overhead, not memory traffic, sets the time; eager is faster
            return net(x_t, t, d, context, actions, offsets, prior)
        offsets = net.check_inputs(x_t, t, d, context.expand(B, *context.shape[1:]), actions, offsets, prior)
        shared = context.shape[0] == 1 and bool((t == t[0]).all()) and bool((d == d[0]).all())
        if context.shape[0] != B and not shared:  # one context, but rows of different flow times
            context = context.expand(B, *context.shape[1:])
        Tc = context.shape[2]
        emb, tokens, frame_emb, times = net.conditioning(t, d, actions, offsets, Tc)  # (B, T, 4*C0), ...
        embs = Frames(B, Tc, ctx=emb[:context.shape[0], :Tc].flatten(0, 1), fut=emb[:, Tc:].flatten(0, 1),
                      all=emb.flatten(0, 1))
        frame_emb = frame_emb.flatten(0, 1)  # (B*T, C0)
        by_form = {"split": Frames(B, Tc, ctx=embs.ctx, fut=embs.fut), "joined": Frames(B, Tc, all=embs.all),
                   "futures": Frames(B, Tc, fut=embs.fut)}

        def run(block: Layer, x: Frames) -> Frames:
            with record_function(self.names[id(block)]):
                return run_layer(block, x)

        def run_layer(block: Layer, x: Frames) -> Frames:
            if block is self.first_attention:
                x = Frames(B, Tc, all=x.joined())
            if block.spatial is None:
                x = x.map(lambda h, e: res_block(block.res, h, e), by_form[x.form])
            else:
                x = Frames(B, Tc, all=layer(block, x.joined(), embs.all, tokens, frame_emb, times))
            return Frames(B, Tc, fut=x.futures()) if block is self.last_attention else x

        with record_function("conv_in"):
            x = self.embed_input(x_t, context, prior)  # (.., C0, H, W) per frame
        skips = [x]
        for layers, downsample in zip(net.down, net.downsamplers, strict=True):
            for block in layers:
                x = run(block, x)
                skips.append(x)
            if not isinstance(downsample, nn.Identity):
                with record_function(self.names[id(downsample)]):
                    x = x.map(downsample)  # (.., Ci, H/2, W/2)
                skips.append(x)
        for block in net.mid:
            x = run(block, x)
        for layers, upsample in zip(net.up, net.upsamplers, strict=True):
            for block in layers:
                x = run(block, x.cat(skips.pop()))  # (.., Ci + Cskip, h, w) in
            if not isinstance(upsample, nn.Identity):
                size = tuple(skips[-1].futures().shape[-2:]) if skips[-1].fut is not None else \
                    tuple(skips[-1].joined().shape[-2:])
                with record_function(self.names[id(upsample)]):
                    x = x.map(lambda h, up=upsample, size=size: up(h, size=size))  # (.., Ci, 2h, 2w)
        with record_function("conv_out"):
            out = net.conv_out(norm_silu(x.futures(), net.norm_out))  # (B*L, C, H, W) channels-last
        C, H, W = out.shape[1:]
        return nhwc(out).view(B, L, H, W, C).permute(0, 4, 1, 2, 3)  # (B, C, L, H, W)
