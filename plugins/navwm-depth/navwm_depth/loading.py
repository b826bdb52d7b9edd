"""Offline model resolution for the depth models.

Nothing here downloads: a model is a local ``save_pretrained`` directory or a model id that is
already in the Hugging Face cache, and ``from_pretrained`` always runs with
``local_files_only=True``.
"""

from __future__ import annotations

import functools
from typing import Any

from navwm_cli import hub
from navwm_cli.hub import ModelSource, default_cache_dir, quiet_loading  # noqa: F401  (re-exported)
from navwm_cli.scoring.base import ScorerError


class DepthError(ScorerError):
    """The depth provider was misconfigured or given frames of the wrong shape."""


class ModelNotFoundError(DepthError, hub.ModelNotFoundError):
    """The model directory does not exist, or the model id is not in the local Hugging Face cache."""


# navwm's offline resolver, raising this plugin's own ModelNotFoundError.
resolve_source = functools.partial(hub.resolve_source, error=ModelNotFoundError)
load_pretrained = functools.partial(hub.load_pretrained, error=ModelNotFoundError)


def image_processor_dict(owner: str, source: ModelSource) -> dict[str, Any]:
    """The model's ``preprocessor_config.json`` as a dict (no image-processor class is built)."""
    from transformers.image_processing_utils import ImageProcessingMixin

    try:
        config, _ = ImageProcessingMixin.get_image_processor_dict(source.location, **source.from_pretrained_kwargs())
    except OSError as exc:
        raise ModelNotFoundError(f"{owner}: no preprocessor_config.json for {source.location}: {exc}") from exc
    return config
