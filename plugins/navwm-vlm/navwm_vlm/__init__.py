"""navwm-vlm: image-text goal scorers (SigLIP, CLIP, BLIP) for navwm's planner.

Importing this package is cheap: transformers (and open_clip, for ``backend="open_clip"``) are
imported only when a scorer is constructed.
"""

from __future__ import annotations

from collections.abc import Callable

from navwm_cli import hookimpl
from navwm_vlm.scorers import BLIPScorer, CLIPScorer, SigLIPScorer, VLMScorer, softmax_cost

__version__ = "0.1.0"

__all__ = ["BLIPScorer", "CLIPScorer", "SigLIPScorer", "VLMScorer", "__version__", "softmax_cost"]


@hookimpl
def register_scorers(register: Callable[[type], None]) -> None:
    register(SigLIPScorer)
    register(CLIPScorer)
    register(BLIPScorer)
