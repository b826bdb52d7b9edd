"""Where local weights live, shared by every part that loads them (scorers, metrics, plugins).

Nothing here downloads. Two kinds of weights:

- Hugging Face models: a local ``save_pretrained`` directory or a model id that is already in
  the Hugging Face cache; ``from_pretrained`` always runs with ``local_files_only=True``. Errors
  name the directory, or the model id and the cache looked in.
- single checkpoint files (LPIPS' AlexNet, Inception, I3D): ``hub_checkpoints_dir()`` (torch's
  own rule), read by ``read_state_dict`` and checked key by key against the network that wants
  them by ``take_entries``; errors are of the caller's class and name the file.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from navwm_cli.errors import NavwmError


def hub_checkpoints_dir() -> Path:
    """``$TORCH_HOME/hub/checkpoints`` (torch's own rule, default ``~/.cache/torch/hub/checkpoints``)."""
    import torch

    return Path(torch.hub.get_dir()) / "checkpoints"


def read_state_dict(path: Path, what: str, error: type[Exception] = NavwmError) -> dict[str, Any]:
    """The tensors in a ``.safetensors`` or torch checkpoint file (a ``{"state_dict": ...}`` unwrapped);
    ``error`` (naming ``what`` and the file) when it cannot be read or holds no state dict."""
    import torch

    try:
        if path.suffix == ".safetensors":
            from safetensors.torch import load_file

            sd = load_file(str(path))
        else:
            sd = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # a corrupt or foreign file can fail in many ways
        raise error(f"cannot read {what} from {path}: {exc.__class__.__name__}: {exc}") from exc
    if isinstance(sd, dict) and "state_dict" in sd and isinstance(sd["state_dict"], dict):
        sd = sd["state_dict"]
    if not isinstance(sd, dict):
        raise error(f"{path} does not hold a state dict ({what}); got {type(sd).__name__}")
    return sd


def take_entries(sd: dict[str, Any], want: dict[str, Any], path: Path, what: str,
                 error: type[Exception] = NavwmError) -> dict[str, Any]:
    """The entries of ``sd`` that ``want`` names, checked for presence and shape (``error`` otherwise)."""
    missing = sorted(k for k in want if k not in sd)
    if missing:
        raise error(f"{path} is not {what}: it lacks {missing[:4]}{' ...' if len(missing) > 4 else ''}")
    for k, ref in want.items():
        if tuple(sd[k].shape) != tuple(ref.shape):
            raise error(f"{path}: {k} has shape {tuple(sd[k].shape)}, expected {tuple(ref.shape)} ({what})")
    return {k: sd[k] for k in want}


class ModelNotFoundError(NavwmError):
    """The model directory does not exist, or the model id is not in the local Hugging Face cache."""


@dataclass(frozen=True)
class ModelSource:
    """Where a model is loaded from: a local directory, or a cached model id."""

    location: str  # a directory path, or a model id ("google/siglip-base-patch16-224")
    cache_dir: str | None  # the cache to look in for a model id; None: the default cache

    def from_pretrained_kwargs(self) -> dict[str, Any]:
        kwargs: dict[str, Any] = {"local_files_only": True}
        if self.cache_dir is not None:
            kwargs["cache_dir"] = self.cache_dir
        return kwargs


def default_cache_dir() -> str:
    """The Hugging Face hub cache that a model id is looked up in when no ``cache_dir`` is given."""
    from huggingface_hub import constants

    return str(constants.HF_HUB_CACHE)


def resolve_source(owner: str, model_path: str | os.PathLike[str] | None, model_id: str,
                   cache_dir: str | os.PathLike[str] | None,
                   error: type[Exception] = ModelNotFoundError) -> ModelSource:
    """Check that the model is on disk; raise ``ModelNotFoundError`` naming what was looked for."""
    if model_path is not None:
        path = Path(model_path).expanduser()
        if not path.is_dir():
            raise error(f"{owner}: model directory {path} does not exist")
        if not (path / "config.json").is_file():
            raise error(f"{owner}: model directory {path} has no config.json "
                                     "(expected a folder written by save_pretrained)")
        return ModelSource(str(path), None)
    from huggingface_hub import try_to_load_from_cache

    cache = str(Path(cache_dir).expanduser()) if cache_dir is not None else None
    found = try_to_load_from_cache(model_id, "config.json", cache_dir=cache)
    if not isinstance(found, str):
        raise error(
            f"{owner}: model {model_id!r} is not in the Hugging Face cache at {cache or default_cache_dir()} "
            f"(navwm never downloads: fetch it once with `hf download {model_id}`, or pass model_path=DIR)")
    return ModelSource(model_id, cache)


@contextlib.contextmanager
def quiet_loading() -> Iterator[None]:
    """Silence transformers' progress bars while loading (library code never prints)."""
    from transformers.utils import logging as hf_logging

    was_enabled = hf_logging.is_progress_bar_enabled()
    hf_logging.disable_progress_bar()
    try:
        yield
    finally:
        if was_enabled:
            hf_logging.enable_progress_bar()


def load_pretrained(owner: str, loader: Any, source: ModelSource, error: type[Exception] = ModelNotFoundError,
                    **kwargs: Any) -> Any:
    """``loader.from_pretrained(source)`` offline; an ``OSError`` becomes a ``ModelNotFoundError``."""
    try:
        with quiet_loading():
            return loader.from_pretrained(source.location, **source.from_pretrained_kwargs(), **kwargs)
    except OSError as exc:
        where = source.location if source.cache_dir is None else f"{source.location} in {source.cache_dir}"
        raise error(f"{owner}: cannot load {getattr(loader, '__name__', loader)} from {where}: {exc}") from exc


def image_processor_dict(owner: str, source: ModelSource, error: type[Exception] = ModelNotFoundError) -> dict[str, Any]:
    """The model's ``preprocessor_config.json`` as a dict (no image-processor class is built)."""
    from transformers.image_processing_utils import ImageProcessingMixin

    try:
        config, _ = ImageProcessingMixin.get_image_processor_dict(source.location, **source.from_pretrained_kwargs())
    except OSError as exc:
        raise error(f"{owner}: no preprocessor_config.json for {source.location}: {exc}") from exc
    return config
