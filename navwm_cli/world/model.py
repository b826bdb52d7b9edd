"""The trained world model at run time: load a checkpoint, imagine futures.

``WorldModel.imagine(context frames, actions) -> future frames`` is the one interface generation,
planning, evaluation and serving use; training (``training/world.py``) builds the same model and
saves the checkpoints this loads, and neither imports the other.

Two model kinds share this code, and this is the one place that tells them apart (by the
network's ``kind``, never by its name). ``one-step-video`` models (unet3d) denoise all L future
frames in one pass. ``autoregressive-frame`` models (cdit, NWM's baseline) learn one future frame
at a random offset from the real context; at inference each frame is predicted from the previous
(predicted) frame with the step action between them, L passes in all.

With ``model.predict_delta`` the model's data are the change of each future latent from a base:
the current frame's latent, or, for models with the geometric prior, the latents of the current
frame reprojected into each future pose (``models/prior.py``); predicted changes are added back
after sampling.

The network runs through a *runtime*: ``fast`` (the default on CPUs: the same weights channels-last
with fused norms, the current frame's features computed once for all candidates, ``world/fast.py``)
or ``eager`` (the network module as training built it). Both compute the same function to float32
rounding. ``NAVWM_RUNTIME=eager`` picks the eager one wherever a command loads a checkpoint; an
exported TorchScript or ONNX directory is its own runtime.
"""

from __future__ import annotations

import os
import threading
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.autograd.profiler import record_function

from navwm_cli.checkpoint import CheckpointError, load_checkpoint, load_weights_into
from navwm_cli.codecs import Codec, images_from_uint8, images_to_uint8
from navwm_cli.config import Config, check_config
from navwm_cli.errors import ConfigError, NavwmError
from navwm_cli.models import build_model
from navwm_cli.models.cdit import relative_to_previous
from navwm_cli.models.prior import GeometricPrior, floor_depth, geometric_prior
from navwm_cli.models.unet3d import UNet3D
from navwm_cli.objectives import sample

ONE_PASS, AUTOREGRESSIVE = "one-step-video", "autoregressive-frame"
#: How the network runs (module docstring): ``fast`` where it applies (a unet3d on the CPU), else ``eager``.
RUNTIMES = ("fast", "eager")
#: The stages of :meth:`WorldModel.imagine`, each a profiler label (``benchmarks/plan_step.py --profile``).
STAGES = ("encode", "prior", "network", "decode")
#: The environment variable that names the runtime of every checkpoint a command loads (default: fast).
RUNTIME_ENV = "NAVWM_RUNTIME"
#: The action of a frame that does not move: (x, y, cos phi, sin phi) of the identity pose.
IDENTITY_ACTION = (0.0, 0.0, 1.0, 0.0)


class WorldModelError(NavwmError):
    """A world model was asked for something its checkpoint cannot do (e.g. a prior without depth)."""


def default_runtime() -> str:
    """``$NAVWM_RUNTIME`` if set, else ``fast``; anything else is a :class:`~navwm_cli.errors.ConfigError`."""
    runtime = os.environ.get(RUNTIME_ENV, "").strip() or RUNTIMES[0]
    if runtime not in RUNTIMES:
        raise ConfigError(f"{RUNTIME_ENV}={runtime!r}: expected one of {', '.join(RUNTIMES)}")
    return runtime


def shared_rows(x: np.ndarray) -> bool:
    """Whether every row of ``x`` (N, ...) is the first (a broadcast of one frame, as the planner hands over)."""
    x = np.asarray(x)
    return len(x) > 1 and (x.strides[0] == 0 or bool(np.array_equal(x, np.broadcast_to(x[:1], x.shape))))


def _to_tensor(x: Any, device: torch.device) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x), dtype=torch.float32, device=device)


#: The noise of a batch: one generator for all of it, or ``[(generator, n), ...]``, each request's
#: own generator for its ``n`` rows (a micro-batch of several robots' candidates draws exactly the
#: noise each would have drawn alone).
Noise = torch.Generator | list[tuple[torch.Generator, int]] | None


#: Bytes of starting noise a :class:`WorldModel` keeps between calls (:meth:`WorldModel.imagine`): a plan
#: step's candidates at CEM 32 x 3 of the 64 px pixel codec need three tensors of about 24 MB.
NOISE_CACHE_BYTES = 128 * 2**20


def _noise(shape: tuple[int, ...], generator: Noise, device: torch.device) -> torch.Tensor:
    if isinstance(generator, list):
        if sum(n for _, n in generator) != shape[0]:
            raise WorldModelError(f"noise segments cover {sum(n for _, n in generator)} rows, the batch has {shape[0]}")
        return torch.cat([torch.randn((n, *shape[1:]), generator=g, device=device) for g, n in generator])
    return torch.randn(shape, generator=generator, device=device)


class WorldModel:
    """A trained world model: ``imagine(context frames, actions) -> future frames``."""

    def __init__(self, model: torch.nn.Module, codec: Codec, cfg: Config, device: torch.device | str = "cpu",
                 action_scale: float | None = None, runtime: str | None = None) -> None:
        self.device = torch.device(device)
        runtime = default_runtime() if runtime is None else runtime
        if runtime not in RUNTIMES:
            raise ConfigError(f"runtime {runtime!r}: expected one of {', '.join(RUNTIMES)}")
        # The fast runtime runs a unet3d on the CPU (world/fast.py); anything else runs as it is.
        self.runtime = "fast" if runtime == "fast" and isinstance(model, UNet3D) and self.device.type == "cpu" \
            else "eager"
        if self.runtime == "fast":
            from navwm_cli.world.fast import FastUNet3D

            model = FastUNet3D(model)
        # Metres per action unit when trained with data.normalize (the data's metric_waypoint_spacing;
        # checkpoint config "action_scale"); None: actions in metres, or not recorded.
        self.action_scale = action_scale
        self.model = model.to(self.device).eval()
        self.codec = codec.to(self.device)
        self.cfg = cfg
        kind = getattr(model, "kind", ONE_PASS)
        if kind not in (ONE_PASS, AUTOREGRESSIVE):
            raise WorldModelError(f"unknown world-model kind {kind!r}; expected {ONE_PASS} or {AUTOREGRESSIVE}")
        self.autoregressive = kind == AUTOREGRESSIVE
        self.geometric_prior = int(getattr(getattr(model, "config", None), "prior_channels", 0) or 0) > 0
        # The prior reprojects through the current frame's depth ("data") or a level floor ("floor": no depth needed).
        self.needs_depth = self.geometric_prior and cfg.model.prior_depth == "data"
        # The output is the warp wherever the warp is valid (model.prior_composite; models/prior.py).
        self.composite = bool(cfg.model.prior_composite)
        self.prior_fill = cfg.model.prior_fill  # what the warp's holes hold in the prior (models/prior.py)
        # (seed, shape) -> the starting noise that seed draws: the planner asks for the same few seeds at every
        # plan step, and drawing them cost 5% of a posterior-mean plan step on 2 CPU cores (imagine_parts.py)
        self._noise_cache: dict[tuple[int, tuple[int, ...]], torch.Tensor] = {}
        self._noise_lock = threading.Lock()  # `navwm serve --workers N` plans on one model from N threads

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: torch.device | str = "cpu", ema: bool = True,
                        composite: bool | None = None, runtime: str | None = None) -> WorldModel:
        """A checkpoint, run directory or exported directory (weights, TorchScript or ONNX graph).

        ``composite`` overrides the checkpoint's ``model.prior_composite``: True keeps the warp wherever
        it is valid, so a model trained without it can be measured with it. ``runtime``: one of
        :data:`RUNTIMES` (default ``$NAVWM_RUNTIME``, else ``fast``); a graph runs in its own."""
        from navwm_cli.config import load_config_dict
        from navwm_cli.plugins import make_codec

        ck = load_checkpoint(path)
        for key in ("navwm", "model", "codec"):
            if key not in ck.config:
                raise CheckpointError(f"{ck.path}: config.json has no {key!r} section; not a world-model checkpoint")
        cfg = load_config_dict(ck.config["navwm"])
        codec_cfg = dict(ck.config["codec"])
        codec = make_codec(codec_cfg.pop("codec"), **codec_cfg)
        if ck.config.get("graph"):  # an exported TorchScript / ONNX graph of the network (world/graph.py)
            from navwm_cli.world.graph import load_graph

            model = load_graph(ck.path, ck.config)
        else:
            model = build_model(ck.config["model"])
            load_weights_into(model, ck.weights(ema=ema), ck.path)
        if composite is not None:
            cfg.model.prior_composite = bool(composite)
            check_config(cfg)
        return cls(model, codec, cfg, device, ck.config.get("action_scale"), runtime)

    def with_runtime(self, runtime: str) -> WorldModel:
        """The same model (weights, codec, configuration) through another of :data:`RUNTIMES`."""
        net = self.model.net if self.runtime == "fast" else self.model
        return WorldModel(net, self.codec, self.cfg, self.device, self.action_scale, runtime)

    @property
    def image_size(self) -> int | str:
        """The frames it imagines: an int (square) or "HEIGHTxWIDTH" (its ``robot.image_size``)."""
        return self.cfg.robot.image_size

    @property
    def horizon(self) -> int:
        return int(self.cfg.data.horizon)

    @torch.no_grad()
    def encode(self, images: np.ndarray, depth: np.ndarray | None = None) -> torch.Tensor:
        """(N, H, W, 3) uint8 (+ depth (N, H, W) metres) -> latents (N, C, h, w)."""
        d = None
        if depth is not None and self.codec.with_depth:  # an RGB codec ignores the depth it is offered
            d = torch.tensor(np.asarray(depth, dtype=np.float32), device=self.device)  # a copy: views may be read-only
        if self.codec.with_depth and d is None:
            d = torch.full(images.shape[:3], 2.0, device=self.device)  # unknown depth: a neutral 2 m
        return self.codec.encode(images_from_uint8(images).to(self.device), d)

    @torch.no_grad()
    def decode(self, latents: torch.Tensor) -> tuple[np.ndarray, np.ndarray | None]:
        """Latents (N, C, h, w) -> rgb (N, H, W, 3) uint8 and depth (N, H, W) metres (or None)."""
        if self.codec.with_depth and hasattr(self.codec, "decode_rgbd"):
            rgb, depth = self.codec.decode_rgbd(latents.float())
            return images_to_uint8(rgb), depth.cpu().numpy()
        return images_to_uint8(self.codec.decode(latents.float())), None

    @torch.no_grad()
    def prior(self, current: np.ndarray, depth: np.ndarray | None, actions: torch.Tensor) -> GeometricPrior:
        """The geometric prior of current frames (N, H, W, 3) uint8 with depth (N, H, W) metres (ignored by a
        model whose prior reprojects through a level floor, ``model.prior_depth="floor"``) for actions (N, L, 4);
        one current frame (1, H, W, 3) serves all N rows of actions."""
        if self.cfg.model.prior_depth == "floor":
            h, w = current.shape[1:3]
            depth = floor_depth(h, w, self.cfg.robot.fov_deg, self.cfg.robot.camera_height).expand(len(current), h, w)
        if depth is None:
            raise WorldModelError("this world model reprojects the current frame through its depth (geometric "
                                  "prior): give the current frame's depth (--depth FILE with --image; `navwm data "
                                  "depth DATASET` estimates it for RGB-only data), or use an RGB-only model "
                                  "(shipped:unet3d-cpu-rgb-apartments)")
        rgb = images_from_uint8(current).to(self.device)  # (N, 3, H, W)
        d = torch.tensor(np.asarray(depth, dtype=np.float32), device=self.device)
        N, L = actions.shape[:2]
        if len(rgb) == 1 < N:  # one current frame for every candidate: its back-projection once, N L poses
            p = geometric_prior(self.codec, rgb, d, actions.reshape(1, N * L, -1), self.cfg.robot.fov_deg,
                                fill=self.prior_fill)
            return GeometricPrior(warp=p.warp.unflatten(2, (N, L)).movedim(2, 0)[:, 0],
                                  valid=p.valid.unflatten(2, (N, L)).movedim(2, 0)[:, 0])  # (N, ., L, h, w)
        return geometric_prior(self.codec, rgb, d, actions, self.cfg.robot.fov_deg, fill=self.prior_fill)

    def seeded_noise(self, seed: int, shape: tuple[int, ...]) -> torch.Tensor:
        """The starting noise ``torch.Generator().manual_seed(seed)`` draws for ``shape``, kept between calls
        (at most :data:`NOISE_CACHE_BYTES`, oldest out first). The same tensor comes back each time: read only."""
        key = (int(seed), tuple(int(n) for n in shape))
        with self._noise_lock:
            x = self._noise_cache.pop(key, None)
            if x is None:
                x = _noise(key[1], torch.Generator(device=self.device).manual_seed(key[0]), self.device)
                if self.runtime == "fast" and x.ndim == 5:  # the same values, stored frame by frame (world/fast.py)
                    x = x.contiguous(memory_format=torch.channels_last_3d)
            self._noise_cache[key] = x  # newest last
            while sum(v.numel() * v.element_size() for v in self._noise_cache.values()) > NOISE_CACHE_BYTES:
                if len(self._noise_cache) == 1:
                    self._noise_cache.clear()  # one tensor over the budget is not kept
                    break
                del self._noise_cache[next(iter(self._noise_cache))]
        return x

    def _sample(self, shape: tuple[int, ...], cond: dict[str, Any], steps: int, mean: bool,
                generator: Noise, temperature: float = 1.0, flow: bool = False,
                noise: torch.Tensor | None = None, mean_samples: int = 1) -> torch.Tensor:
        param = self.cfg.objective.parameterization
        if self.runtime != "fast":  # only the fast runtime takes one context row for the whole batch
            cond = {**cond, "context": cond["context"].expand(shape[0], *cond["context"].shape[1:])}
        if not 0.0 <= temperature <= 1.0:
            raise ConfigError(f"temperature must be in [0, 1] (the scale of the starting noise), got {temperature}")
        if mean:
            if param != "data":
                raise ConfigError("the 'mean' sampler needs a model trained with objective.parameterization=data")
            K, N = int(mean_samples), shape[0]
            if K < 1:
                raise ConfigError(f"mean_samples must be >= 1 (starting noises averaged), got {mean_samples}")
            x0 = noise if noise is not None else _noise((K * N, *shape[1:]), generator, self.device)
            if K > 1:  # every row K times, each with its own noise, in one batched pass (one shared context stays one)
                cond = {k: v if len(v) == 1 < N else v.repeat(K, *([1] * (v.ndim - 1))) for k, v in cond.items()}
            t = torch.zeros(K * N, device=self.device)
            d = torch.full((K * N,), self.cfg.objective.d_min, device=self.device)
            out = self.model(x0, t, d, **cond)
            return out if K == 1 else out.view(K, N, *out.shape[1:]).mean(0)
        x0 = _noise(shape, generator, self.device) * temperature
        model = self.model
        # Steps finer than d_min were never trained; they get the flow-matching conditioning d_min.
        if flow or 1.0 / steps < self.cfg.objective.d_min - 1e-12:  # plain flow-matching integration: told d = d_min
            d_min = self.cfg.objective.d_min

            def model(x: torch.Tensor, t: torch.Tensor, d: torch.Tensor, **c: Any) -> torch.Tensor:
                return self.model(x, t, torch.full_like(d, d_min), **c)

        return sample(model, shape, cond, steps=steps, x0=x0, parameterization=param, device=self.device)

    @torch.no_grad()
    def imagine_latents(self, context: torch.Tensor, actions: torch.Tensor, offsets: torch.Tensor | None = None,
                        steps: int = 1, generator: Noise = None, mean: bool = False,
                        temperature: float = 1.0, flow: bool = False,
                        prior: GeometricPrior | None = None, noise: torch.Tensor | None = None,
                        mean_samples: int = 1) -> torch.Tensor:
        """context (N or 1, C, Tc, h, w), actions (N, L, 4) -> future latents (N, C, L, h, w).

        ``steps`` shortcut steps of d = 1/steps from noise (1 = the one-step sample), or, with
        ``mean``, one pass at t = 0 with the flow-matching conditioning d = d_min: for the data
        parameterisation that output is the model's posterior mean E[x1 | context, actions]
        (the noise carries no information about the data at t = 0), deterministic and blurrier.
        ``temperature`` scales the starting noise of the sampler (1 = the trained distribution).
        ``flow`` integrates the flow-matching field instead (every step told d = d_min): with the
        data parameterisation its 1-step result equals ``mean``; more steps trade PSNR for sharpness.
        Asking for more steps than ``1 / d_min`` integrates the flow too (those step sizes were
        never trained). ``prior`` is required by models with the geometric prior (:meth:`prior`).
        ``noise``: the posterior mean's starting noise of a one-pass model, drawn by the caller
        (:meth:`seeded_noise`) instead of from ``generator``. ``mean_samples`` K: the posterior mean
        averaged over K starting noises (one pass of K x N rows; ``noise`` then has K x N rows, the
        first N those of K = 1). The network does not ignore its noise at t = 0, so one pass is an
        estimate of the mean, and the average of K is a closer one (docs/results.md).
        """
        N, L = actions.shape[:2]
        if offsets is None:
            offsets = torch.arange(1, L + 1, device=self.device).expand(N, L)
        if self.geometric_prior and prior is None:
            raise WorldModelError("this world model needs its geometric prior (WorldModel.prior) for every call")
        delta = self.cfg.model.predict_delta
        if not self.autoregressive:
            cond: dict[str, Any] = {"context": context, "actions": actions, "offsets": offsets}
            if prior is not None:  # the fast runtime reads it frame by frame
                layout = torch.channels_last_3d if self.runtime == "fast" else torch.contiguous_format
                cond["prior"] = prior.channels(layout)
            shape = (N, context.shape[1], L, *context.shape[-2:])
            x = self._sample(shape, cond, steps, mean, generator, temperature, flow, noise, mean_samples)
            if self.composite and prior is not None and delta:
                return prior.composite(x)
            base = prior.warp if prior is not None else context[:, :, -1:]
            return x + base if delta else x
        step_actions, step_offsets = relative_to_previous(actions, offsets)
        frames, ctx = [], context.expand(N, *context.shape[1:])
        for k in range(L):
            cond = {"context": ctx, "actions": step_actions[:, k:k + 1], "offsets": step_offsets[:, k:k + 1]}
            shape = (N, context.shape[1], 1, *context.shape[-2:])
            x = self._sample(shape, cond, steps, mean, generator, temperature, flow)
            x = x + ctx[:, :, -1:] if delta else x
            frames.append(x)
            ctx = torch.cat([ctx[:, :, 1:], x], dim=2)  # slide the context window
        return torch.cat(frames, dim=2)

    def imagine(self, context_images: np.ndarray, actions: np.ndarray, offsets: np.ndarray | None = None,
                steps: int = 1, context_depth: np.ndarray | None = None, seed: int | list[tuple[int, int]] = 0,
                mean: bool = False, temperature: float = 1.0, flow: bool = False,
                mean_samples: int = 1) -> dict[str, Any]:
        """context_images (N, Tc, H, W, 3) uint8, actions (N, L, 4), context_depth (N, Tc, H, W) metres
        -> rgb (N, L, H, W, 3) uint8 [+ depth (N, L, H, W)] and latents (N, C, L, h, w).

        Without ``context_depth`` an RGB-D codec without the prior gets a neutral 2 m; a model with the
        geometric prior refuses (it cannot reproject without depth).
        """
        N, Tc = context_images.shape[:2]
        # The planner's candidates share one context: it is encoded (and reprojected from) once.
        rows = 1 if shared_rows(context_images) and (context_depth is None or shared_rows(context_depth)) else N
        context_images = context_images[:rows]
        context_depth = context_depth[:rows] if context_depth is not None else None
        flat_depth = context_depth.reshape(rows * Tc, *context_depth.shape[2:]) if context_depth is not None else None
        with record_function(STAGES[0]):
            lat = self.encode(context_images.reshape(rows * Tc, *context_images.shape[2:]), flat_depth)  # (rows Tc, C, h, w)
        context = lat.reshape(rows, Tc, *lat.shape[1:]).transpose(1, 2)  # (rows, C, Tc, h, w)
        acts = _to_tensor(actions, self.device)
        offs = torch.as_tensor(offsets, device=self.device) if offsets is not None else None
        prior = None
        if self.geometric_prior:
            with record_function(STAGES[1]):
                prior = self.prior(context_images[:, -1], None if context_depth is None else context_depth[:, -1], acts)
        noise = None
        if isinstance(seed, int | np.integer):
            gen: Noise = torch.Generator(device=self.device).manual_seed(int(seed))
            if mean and not self.autoregressive:  # one draw of one shape: the same tensor as drawn from gen
                noise = self.seeded_noise(int(seed), (mean_samples * N, context.shape[1], acts.shape[1],
                                                      *context.shape[-2:]))
        else:  # [(seed, rows), ...]: each segment of the batch its own noise (navwm_cli/serve/batching.py)
            gen = [(torch.Generator(device=self.device).manual_seed(int(s)), int(n)) for s, n in seed]
        with record_function(STAGES[2]):
            fut = self.imagine_latents(context, acts, offs, steps, gen, mean, temperature, flow, prior,
                                       noise, mean_samples)  # (N, C, L, h, w)
        L = fut.shape[2]
        with record_function(STAGES[3]):
            rgb, depth = self.decode(fut.transpose(1, 2).reshape(N * L, *fut.shape[1:2], *fut.shape[-2:]))
        out = {"rgb": rgb.reshape(N, L, *rgb.shape[1:]), "latents": fut}
        out["depth"] = depth.reshape(N, L, *depth.shape[1:]) if depth is not None else None
        return out
