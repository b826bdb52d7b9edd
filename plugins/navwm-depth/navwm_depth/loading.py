"""Offline model resolution for the depth models.

Nothing here downloads: a model is a local ``save_pretrained`` directory or a model id that is
already in the Hugging Face cache, and ``from_pretrained`` always runs with
``local_files_only=True``.
"""

from __future__ import annotations

import functools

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
image_processor_dict = functools.partial(hub.image_processor_dict, error=ModelNotFoundError)
