"""The ``sd-vae`` and ``taesd`` codecs: diffusers autoencoders from local weights only.

``pretrained`` is a local directory (with ``config.json`` and the weights, as ``save_pretrained``
writes them) or a Hugging Face id (``stabilityai/sd-vae-ft-ema``, ``madebyollin/taesd``) that is
already in the Hugging Face cache. Nothing is ever downloaded: every lookup is made with
``local_files_only=True``, and a miss raises a ``CodecError`` naming the directory, or the id and
the cache directory, that was searched.

Latents: ``sd-vae`` returns ``(z - shift_factor) * scaling_factor`` with z the posterior mean
(or a posterior sample with ``sample_posterior=True``) and ``scaling_factor`` 0.18215 unless set
otherwise; ``taesd`` returns its encoder output times the model's own scaling factor (1.0, since
TAESD is trained to output SD latents already scaled), so the two codecs share one latent scale.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from navwm_cli.codecs.base import Codec, CodecError, ImageSize, check_images, image_hw

WEIGHT_SUFFIXES = (".safetensors", ".bin")
REPO_ID = re.compile(r"^[A-Za-z0-9][\w.-]*/[\w.-]+$")
DTYPES = {"float32": torch.float32, "float16": torch.float16, "bfloat16": torch.bfloat16}


def hf_cache_dir(cache_dir: str | None) -> Path:
    """The Hugging Face hub cache that ``huggingface_hub`` itself would use (HF_HOME, HF_HUB_CACHE)."""
    if cache_dir is not None:
        return Path(cache_dir).expanduser()
    from huggingface_hub import constants

    return Path(constants.HF_HUB_CACHE)


def resolve_weights(pretrained: str, subfolder: str | None, cache_dir: str | None, what: str) -> Path:
    """The local directory holding ``config.json`` for ``pretrained``; never downloads."""
    path = Path(pretrained).expanduser()
    if path.exists():
        if not path.is_dir():
            raise CodecError(f"{what}: {path} is a file; expected a directory with config.json and the weights")
        base = path
    elif REPO_ID.match(pretrained) and not pretrained.startswith((".", "~")):
        cache = hf_cache_dir(cache_dir)
        entry = cache / f"models--{pretrained.replace('/', '--')}"
        try:
            from huggingface_hub import snapshot_download

            base = Path(snapshot_download(pretrained, cache_dir=cache, local_files_only=True))
        except Exception:  # LocalEntryNotFoundError and friends: the id is not cached
            raise CodecError(
                f"{what}: {pretrained!r} is not a local directory ({path.resolve()} does not exist) and not in the "
                f"Hugging Face cache {cache} (looked for {entry}); download it once (`hf download {pretrained}`) "
                f"or pass the directory it was saved to"
            ) from None
    else:
        raise CodecError(f"{what}: weights directory {path.resolve()} does not exist")
    folder = base / subfolder if subfolder else base
    if not (folder / "config.json").is_file():
        raise CodecError(f"{what}: {folder / 'config.json'} is missing; expected a diffusers model directory")
    if not any(p.suffix in WEIGHT_SUFFIXES for p in folder.iterdir()):
        raise CodecError(f"{what}: no weights (*.safetensors or *.bin) in {folder}")
    return folder


@dataclass
class VAECodecConfig:
    pretrained: str = "stabilityai/sd-vae-ft-ema"  # local directory or an already cached Hugging Face id
    subfolder: str | None = None  # e.g. "vae" inside a full Stable Diffusion checkpoint
    cache_dir: str | None = None  # Hugging Face cache to look in; None: huggingface_hub's default
    scaling_factor: float | None = 0.18215  # latents = (z - shift) * scaling_factor; None: the model's own
    sample_posterior: bool = False  # encode to a posterior sample instead of its mean (sd-vae only)
    dtype: str = "float32"  # "float32", "float16" or "bfloat16" for the autoencoder's weights

    def __post_init__(self) -> None:
        if self.dtype not in DTYPES:
            raise CodecError(f"codec dtype must be one of {sorted(DTYPES)}, got {self.dtype!r}")


@dataclass
class TAESDCodecConfig(VAECodecConfig):
    pretrained: str = "madebyollin/taesd"
    scaling_factor: float | None = None  # None: the model's own (1.0 for TAESD)


class _DiffusersCodec(Codec):
    """Shared loading and fingerprinting; subclasses say which class and how to encode."""

    config: VAECodecConfig
    label: str = "autoencoder"

    def __init__(self, config: Any = None, **options: Any) -> None:
        super().__init__(config, **options)
        self.directory = resolve_weights(
            self.config.pretrained, self.config.subfolder, self.config.cache_dir, f"{self.codec_id} codec"
        )
        self._model: Any = None
        self._device: torch.device = torch.device("cpu")

    # -- subclass hooks
    def _model_class(self) -> Any:
        raise NotImplementedError

    def _downsample(self, cfg: dict[str, Any]) -> int:
        raise NotImplementedError

    # -- loading
    @property
    def model(self) -> Any:
        if self._model is None:
            cls = self._model_class()
            try:
                model = cls.from_pretrained(
                    str(self.directory), local_files_only=True, torch_dtype=DTYPES[self.config.dtype]
                )
            except (OSError, ValueError, RuntimeError, KeyError) as exc:
                raise CodecError(
                    f"{self.codec_id} codec: cannot load {cls.__name__} from {self.directory} ({exc})"
                ) from None
            model.eval().requires_grad_(False)
            self._model = model.to(self._device)
        return self._model

    def to(self, device: torch.device | str) -> _DiffusersCodec:
        self._device = torch.device(device)
        if self._model is not None:
            self._model.to(self._device)
        return self

    def model_config(self) -> dict[str, Any]:
        return json.loads((self.directory / "config.json").read_text())

    @property
    def scale(self) -> float:
        if self.config.scaling_factor is not None:
            return float(self.config.scaling_factor)
        return float(self.model_config().get("scaling_factor", 1.0))

    @property
    def shift(self) -> float:
        return float(self.model_config().get("shift_factor") or 0.0)

    def fingerprint(self) -> dict[str, Any]:
        weights = sorted(p for p in self.directory.iterdir() if p.suffix in WEIGHT_SUFFIXES)
        files = {p.name: [p.stat().st_size, p.stat().st_mtime_ns] for p in weights}
        return {**self.to_dict(), "directory": str(self.directory.resolve()), "weights": files}

    def latent_shape(self, image_size: ImageSize) -> tuple[int, int, int]:
        h, w = image_hw(image_size)
        cfg = self.model_config()
        f = self._downsample(cfg)
        if h % f or w % f:
            raise CodecError(
                f"{self.codec_id} codec: image size {h}x{w} is not divisible by its downsampling factor {f}"
            )
        return (int(cfg.get("latent_channels", 4)), h // f, w // f)

    def _prepare(self, images: torch.Tensor) -> torch.Tensor:
        check_images(images)
        self.latent_shape(tuple(images.shape[-2:]))
        return images.to(self._device, DTYPES[self.config.dtype])

    def _check_latents(self, latents: torch.Tensor) -> torch.Tensor:
        c = int(self.model_config().get("latent_channels", 4))
        if latents.ndim != 4 or latents.shape[1] != c:
            raise CodecError(f"{self.codec_id} codec: latents must be (B, {c}, h, w), got {tuple(latents.shape)}")
        return latents.to(self._device, DTYPES[self.config.dtype])


class SDVAECodec(_DiffusersCodec):
    """Stable Diffusion's KL autoencoder (diffusers ``AutoencoderKL``): 8x down, 4 channels."""

    codec_id = "sd-vae"
    config_class = VAECodecConfig

    def _model_class(self) -> Any:
        from diffusers import AutoencoderKL

        return AutoencoderKL

    def _downsample(self, cfg: dict[str, Any]) -> int:
        return 2 ** (len(cfg.get("block_out_channels", [64])) - 1)

    @torch.no_grad()
    def encode(self, images: torch.Tensor, depth: torch.Tensor | None = None) -> torch.Tensor:
        self._check_depth_arg(images, depth)
        dist = self.model.encode(self._prepare(images)).latent_dist
        z = dist.sample() if self.config.sample_posterior else dist.mean  # (B, C, H/8, W/8)
        return ((z - self.shift) * self.scale).float()

    @torch.no_grad()
    def decode(self, latents: torch.Tensor) -> torch.Tensor:
        z = self._check_latents(latents) / self.scale + self.shift
        return self.model.decode(z).sample.float().clamp(-1, 1)  # (B, 3, H, W)


class TAESDCodec(_DiffusersCodec):
    """The tiny autoencoder TAESD (diffusers ``AutoencoderTiny``): SD-compatible latents, fast."""

    codec_id = "taesd"
    config_class = TAESDCodecConfig

    def __init__(self, config: Any = None, **options: Any) -> None:
        super().__init__(config, **options)
        if self.config.sample_posterior:
            raise CodecError("taesd codec: sample_posterior does not apply (TAESD has a deterministic encoder)")

    def _model_class(self) -> Any:
        from diffusers import AutoencoderTiny

        return AutoencoderTiny

    def _downsample(self, cfg: dict[str, Any]) -> int:
        return int(cfg.get("upsampling_scaling_factor", 2)) ** (
            len(cfg.get("encoder_block_out_channels", [64] * 4)) - 1
        )

    @torch.no_grad()
    def encode(self, images: torch.Tensor, depth: torch.Tensor | None = None) -> torch.Tensor:
        self._check_depth_arg(images, depth)
        z = self.model.encode(self._prepare(images)).latents  # (B, C, H/8, W/8)
        return ((z - self.shift) * self.scale).float()

    @torch.no_grad()
    def decode(self, latents: torch.Tensor) -> torch.Tensor:
        z = self._check_latents(latents) / self.scale + self.shift
        return self.model.decode(z).sample.float().clamp(-1, 1)  # (B, 3, H, W)
