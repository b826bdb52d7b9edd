"""The world model as navwm uses it: codec + network + objective, for training and imagining.

``WorldModelTask`` is what :func:`navwm_cli.training.loop.train` trains; ``WorldModel`` loads a
checkpoint and imagines futures: ``imagine(context frames, actions) -> future frames``, the one
interface generation, planning and evaluation use.

Two model kinds share this code. ``one-step-video`` models (unet3d) denoise all L future frames
in one pass. ``autoregressive-frame`` models (cdit, NWM's baseline) learn one future frame at a
random offset from the real context; at inference each frame is predicted from the previous
(predicted) frame with the step action between them, L passes in all.

With ``model.predict_delta`` the model's data are the change of each future latent from the
current frame's latent (predicted changes are added back after sampling); issue 3 found this
closes the gap to copy-the-current-frame at early frames.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch

from navwm_cli.codecs import Codec, LatentCache, images_from_uint8, images_to_uint8
from navwm_cli.config import Config, ModelSection, ObjectiveSection
from navwm_cli.data import format as fmt
from navwm_cli.data.windows import WindowDataset
from navwm_cli.errors import ConfigError
from navwm_cli.models import build_model
from navwm_cli.models.cdit import relative_to_previous
from navwm_cli.objectives import OBJECTIVES, ShortcutConfig, ShortcutObjective, sample
from navwm_cli.training.checkpoint import CheckpointError, load_checkpoint


def build_codec(section: ModelSection) -> Codec:
    from navwm_cli.plugins import get_registry

    codecs = get_registry().codecs
    if section.codec not in codecs:
        raise ConfigError(f"model.codec: got {section.codec!r}, expected one of {sorted(codecs)}")
    return codecs[section.codec](**section.codec_options)


def model_config(cfg: Config, codec: Codec) -> dict[str, Any]:
    """The preset named by ``model.name`` fitted to the codec's latents and the data windows."""
    from navwm_cli.models import WORLD_MODELS

    if cfg.model.name not in WORLD_MODELS:
        raise ConfigError(f"model.name: got {cfg.model.name!r}, expected one of {sorted(WORLD_MODELS)}")
    c, h, _w = codec.latent_shape(cfg.robot.image_size)
    base = WORLD_MODELS[cfg.model.name].to_dict()
    fit: dict[str, Any] = {"in_channels": c, "context_frames": cfg.data.context}
    if "horizon" in base:
        fit["horizon"] = cfg.data.horizon
    if "input_size" in base:
        fit["input_size"] = h
    if "zero_out" in base and cfg.model.predict_delta and cfg.objective.parameterization == "data":
        fit["zero_out"] = True  # a zero output is then copy-the-current-frame: start from that baseline
    return {**base, **fit, **cfg.model.overrides}


def build_objective(section: ObjectiveSection) -> ShortcutObjective:
    sc = ShortcutConfig(bootstrap_fraction=section.bootstrap_fraction, d_min=section.d_min, teacher=section.teacher,
                        clip=section.clip, parameterization=section.parameterization, loss_space=section.loss_space)
    return OBJECTIVES[section.name](sc)


def _to_tensor(x: Any, device: torch.device) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x), dtype=torch.float32, device=device)


class WorldModelTask:
    """Train a world model on window batches from one or more GNM datasets."""

    def __init__(self, cfg: Config, data_dirs: list[str | Path], device: torch.device | None = None,
                 progress: Any = None) -> None:
        self.cfg = cfg
        self.device = device or torch.device("cpu")
        self.codec = build_codec(cfg.model)
        self.model_cfg = model_config(cfg, self.codec)
        self.objective = build_objective(cfg.objective)
        self.windows = WindowDataset(list(data_dirs), "train", cfg.data, image_size=cfg.robot.image_size,
                                     seed=cfg.train.seed)
        self.caches: dict[Path, LatentCache] = {}
        if cfg.train.latent_cache:
            for root in map(Path, data_dirs):
                self.caches[root] = LatentCache.build_or_load(root, self.codec, cfg.robot.image_size, progress=progress)

    def build_model(self) -> torch.nn.Module:
        return build_model(dict(self.model_cfg))

    @property
    def autoregressive(self) -> bool:
        return self.model_cfg.get("arch") == "cdit"

    def _latents(self, root: Path, name: str, idx: np.ndarray) -> torch.Tensor:
        """Latents (n, C, h, w) of frames ``idx``: from the cache, or encoded now."""
        if root in self.caches:
            return _to_tensor(self.caches[root].frames(name, idx), self.device)
        traj = root / name
        imgs = np.stack([fmt.load_frame(traj, int(j), self.cfg.robot.image_size) for j in idx])  # (n, H, W, 3)
        depth = None
        if self.codec.with_depth:
            full = fmt.read_depth(traj)
            depth = torch.as_tensor(full[idx]) if full is not None else None
        with torch.no_grad():
            return self.codec.encode(images_from_uint8(imgs).to(self.device), depth)

    def batch(self, step: int, rank: int, world: int) -> dict[str, Any]:
        """Rank ``rank``'s share of step ``step``'s global batch (a pure function of seed and step)."""
        total = self.cfg.train.batch_size
        rng = np.random.default_rng([self.cfg.train.seed, step])
        picks = rng.integers(len(self.windows), size=total)
        share = np.array_split(picks, world)[rank]
        ctx, fut, acts, offs = [], [], [], []
        for i in share:
            w = self.windows.spec(int(i), salt=step)
            lat = self._latents(w.root, w.name, np.concatenate([w.context, w.future]))  # (Tc + L, C, h, w)
            ctx.append(lat[: len(w.context)])
            fut.append(lat[len(w.context):])
            acts.append(w.actions)
            offs.append(w.offsets)
        return {
            "context": torch.stack(ctx).transpose(1, 2).contiguous(),  # (B, C, Tc, h, w)
            "future": torch.stack(fut).transpose(1, 2).contiguous(),  # (B, C, L, h, w)
            "actions": _to_tensor(np.stack(acts), self.device),  # (B, L, 4)
            "offsets": torch.as_tensor(np.stack(offs), device=self.device),  # (B, L)
        }

    def loss(self, model: torch.nn.Module, teacher: torch.nn.Module, batch: dict[str, Any],
             generator: torch.Generator) -> tuple[torch.Tensor, dict[str, float]]:
        context, future, actions, offsets = batch["context"], batch["future"], batch["actions"], batch["offsets"]
        if self.autoregressive:  # one random future frame per sample, from the real context
            B, L = actions.shape[:2]
            j = torch.randint(0, L, (B,), generator=generator, device=future.device)
            ar = torch.arange(B, device=future.device)
            future = future[ar, :, j][:, :, None]  # (B, C, 1, h, w)
            actions, offsets = actions[ar, j][:, None], offsets[ar, j][:, None]  # (B, 1, 4), (B, 1)
        x1 = future - context[:, :, -1:] if self.cfg.model.predict_delta else future
        cond = {"context": context, "actions": actions, "offsets": offsets}
        use_ema = self.cfg.objective.teacher == "ema" and self.cfg.objective.name == "shortcut"
        loss, logs = self.objective.loss(model, x1, cond, teacher=teacher if use_ema else None, generator=generator)
        return loss, {k: float(v) for k, v in logs.items()}

    def checkpoint_config(self) -> dict[str, Any]:
        return {"navwm": asdict(self.cfg), "model": self.model_cfg, "codec": self.codec.to_dict()}


class WorldModel:
    """A trained world model: ``imagine(context frames, actions) -> future frames``."""

    def __init__(self, model: torch.nn.Module, codec: Codec, cfg: Config, device: torch.device | str = "cpu") -> None:
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.codec = codec.to(self.device)
        self.cfg = cfg
        self.autoregressive = getattr(model, "kind", "") == "autoregressive-frame"

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: torch.device | str = "cpu", ema: bool = True) -> WorldModel:
        from navwm_cli.config import load_config_dict

        ck = load_checkpoint(path)
        for key in ("navwm", "model", "codec"):
            if key not in ck.config:
                raise CheckpointError(f"{ck.path}: config.json has no {key!r} section; not a world-model checkpoint")
        cfg = load_config_dict(ck.config["navwm"])
        codec_cfg = dict(ck.config["codec"])
        codec_id = codec_cfg.pop("codec")
        codec = build_codec(ModelSection(codec=codec_id, codec_options=codec_cfg))
        model = build_model(ck.config["model"])
        model.load_state_dict(ck.weights(ema=ema))
        return cls(model, codec, cfg, device)

    @property
    def image_size(self) -> int:
        return self.cfg.robot.image_size

    @torch.no_grad()
    def encode(self, images: np.ndarray, depth: np.ndarray | None = None) -> torch.Tensor:
        """(N, H, W, 3) uint8 (+ depth (N, H, W) metres) -> latents (N, C, h, w)."""
        d = torch.as_tensor(depth, dtype=torch.float32, device=self.device) if depth is not None else None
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

    def _sample(self, shape: tuple[int, ...], cond: dict[str, Any], steps: int, mean: bool,
                 generator: torch.Generator | None, temperature: float = 1.0, flow: bool = False) -> torch.Tensor:
        param = self.cfg.objective.parameterization
        if not 0.0 <= temperature <= 1.0:
            raise ConfigError(f"temperature must be in [0, 1] (the scale of the starting noise), got {temperature}")
        if mean:
            if param != "data":
                raise ConfigError("the 'mean' sampler needs a model trained with objective.parameterization=data")
            x0 = torch.randn(shape, generator=generator, device=self.device)
            t = torch.zeros(shape[0], device=self.device)
            d = torch.full((shape[0],), self.cfg.objective.d_min, device=self.device)
            return self.model(x0, t, d, **cond)
        x0 = torch.randn(shape, generator=generator, device=self.device) * temperature
        model = self.model
        # Steps finer than d_min were never trained; they get the flow-matching conditioning d_min.
        if flow or 1.0 / steps < self.cfg.objective.d_min - 1e-12:  # plain flow-matching integration: told d = d_min
            d_min = self.cfg.objective.d_min

            def model(x: torch.Tensor, t: torch.Tensor, d: torch.Tensor, **c: Any) -> torch.Tensor:
                return self.model(x, t, torch.full_like(d, d_min), **c)

        return sample(model, shape, cond, steps=steps, x0=x0, parameterization=param, device=self.device)

    @torch.no_grad()
    def imagine_latents(self, context: torch.Tensor, actions: torch.Tensor, offsets: torch.Tensor | None = None,
                        steps: int = 1, generator: torch.Generator | None = None, mean: bool = False,
                        temperature: float = 1.0, flow: bool = False) -> torch.Tensor:
        """context (N, C, Tc, h, w), actions (N, L, 4) -> future latents (N, C, L, h, w).

        ``steps`` shortcut steps of d = 1/steps from noise (1 = the one-step sample), or, with
        ``mean``, one pass at t = 0 with the flow-matching conditioning d = d_min: for the data
        parameterisation that output is the model's posterior mean E[x1 | context, actions]
        (the noise carries no information about the data at t = 0), deterministic and blurrier.
        ``temperature`` scales the starting noise of the sampler (1 = the trained distribution).
        ``flow`` integrates the flow-matching field instead (every step told d = d_min): with the
        data parameterisation its 1-step result equals ``mean``; more steps trade PSNR for sharpness.
        Asking for more steps than ``1 / d_min`` integrates the flow too (those step sizes were
        never trained).
        """
        N, L = actions.shape[:2]
        if offsets is None:
            offsets = torch.arange(1, L + 1, device=self.device).expand(N, L)
        delta = self.cfg.model.predict_delta
        if not self.autoregressive:
            cond = {"context": context, "actions": actions, "offsets": offsets}
            shape = (N, context.shape[1], L, *context.shape[-2:])
            x = self._sample(shape, cond, steps, mean, generator, temperature, flow)
            return x + context[:, :, -1:] if delta else x
        step_actions, step_offsets = relative_to_previous(actions, offsets)
        frames, ctx = [], context
        for k in range(L):
            cond = {"context": ctx, "actions": step_actions[:, k:k + 1], "offsets": step_offsets[:, k:k + 1]}
            shape = (N, context.shape[1], 1, *context.shape[-2:])
            x = self._sample(shape, cond, steps, mean, generator, temperature, flow)
            x = x + ctx[:, :, -1:] if delta else x
            frames.append(x)
            ctx = torch.cat([ctx[:, :, 1:], x], dim=2)  # slide the context window
        return torch.cat(frames, dim=2)

    def imagine(self, context_images: np.ndarray, actions: np.ndarray, offsets: np.ndarray | None = None,
                steps: int = 1, context_depth: np.ndarray | None = None, seed: int = 0,
                mean: bool = False, temperature: float = 1.0, flow: bool = False) -> dict[str, Any]:
        """context_images (N, Tc, H, W, 3) uint8, actions (N, L, 4) -> rgb (N, L, H, W, 3) [+ depth]."""
        N, Tc = context_images.shape[:2]
        flat_depth = context_depth.reshape(N * Tc, *context_depth.shape[2:]) if context_depth is not None else None
        lat = self.encode(context_images.reshape(N * Tc, *context_images.shape[2:]), flat_depth)  # (N Tc, C, h, w)
        context = lat.reshape(N, Tc, *lat.shape[1:]).transpose(1, 2)  # (N, C, Tc, h, w)
        acts = _to_tensor(actions, self.device)
        offs = torch.as_tensor(offsets, device=self.device) if offsets is not None else None
        gen = torch.Generator(device=self.device).manual_seed(seed)
        fut = self.imagine_latents(context, acts, offs, steps, gen, mean, temperature, flow)  # (N, C, L, h, w)
        L = fut.shape[2]
        rgb, depth = self.decode(fut.transpose(1, 2).reshape(N * L, *fut.shape[1:2], *fut.shape[-2:]))
        out = {"rgb": rgb.reshape(N, L, *rgb.shape[1:]), "latents": fut}
        out["depth"] = depth.reshape(N, L, *depth.shape[1:]) if depth is not None else None
        return out


def finetune_setup(checkpoint: str | Path, model_name: str | None, config_path: str | Path | None,
                   overrides: list[str]) -> tuple[Config, dict[str, torch.Tensor]]:
    """The config and initial weights for fine-tuning ``checkpoint``.

    The checkpoint's own config is the base (so codec, image size and architecture match);
    ``config_path`` and ``overrides`` change training settings on top of it. Asking for another
    architecture, codec or image size than the checkpoint's is refused.
    """
    from navwm_cli.config import load_config, load_config_dict

    ck = load_checkpoint(checkpoint)
    if "navwm" not in ck.config or "model" not in ck.config:
        raise CheckpointError(f"{ck.path}: not a world-model checkpoint (config.json lacks navwm/model)")
    base = load_config_dict(ck.config["navwm"])
    if model_name is not None and model_name != base.model.name:
        raise CheckpointError(f"--model {model_name!r} does not match the checkpoint {ck.path}, a {base.model.name!r} model")
    cfg = load_config(config_path, overrides) if config_path else None
    merged = load_config_dict({**asdict(base), **({k: asdict(cfg)[k] for k in ("train", "data", "collect")} if cfg else {})})
    if not config_path:
        from navwm_cli.config import apply_overrides

        apply_overrides(merged, overrides)
    for key in ("robot.image_size", "model.name", "model.codec", "model.codec_options", "model.overrides",
                "data.context", "data.horizon"):
        sect, field_ = key.split(".")
        new, old = getattr(getattr(merged, sect), field_), getattr(getattr(base, sect), field_)
        if new != old:
            raise CheckpointError(f"{key}={new!r} does not match the checkpoint {ck.path} ({old!r}); "
                                  "the architecture must stay the same to fine-tune")
    merged.model = base.model
    return merged, ck.weights(ema=True)
