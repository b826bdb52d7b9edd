"""navwm-depth: Depth-Anything (through transformers) as the depth source of navwm's point goals.

``DepthAnything`` is usable on its own; the ``point-da`` scorer is navwm's ``point`` scorer with
it as ``depth_provider``. Importing this package is cheap: transformers loads when a model does.
"""

from __future__ import annotations

from collections.abc import Callable

from navwm_cli import hookimpl
from navwm_depth.depth_anything import DEFAULT_MODEL_ID, DepthAnything
from navwm_depth.loading import DepthError, ModelNotFoundError
from navwm_depth.point_scorer import DEPTH_OPTIONS, PointDepthAnythingScorer

__version__ = "0.1.0"

__all__ = ["DEFAULT_MODEL_ID", "DEPTH_OPTIONS", "DepthAnything", "DepthError", "ModelNotFoundError",
           "PointDepthAnythingScorer", "__version__"]


@hookimpl
def register_scorers(register: Callable[[type], None]) -> None:
    register(PointDepthAnythingScorer)
