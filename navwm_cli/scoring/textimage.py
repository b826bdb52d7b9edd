"""The ``textimage`` scorer: language goals with navwm's own text-image encoder, no downloads.

The encoder of ``navwm language train`` (``models/textimage.py``; shipped as
``shipped:textimage-tiny-apartments``, trained on frames of the embedded training apartments,
rendered and imagined by the shipped world model) embeds the instruction once and each
candidate's imagined frames. Cost per candidate::

    (1 - cos(frame, instruction)) / 2      of the last imagined frame (or the best over all L)

in [0, 1], absolute (comparable across CEM iterations and with the episode terms' penalties, as
the ``clearance`` term's ``+ 0.4*clearance``). Where SigLIP / CLIP / BLIP weights exist, their
scorers (plugin ``navwm-vlm``) take the same goals through the same contract.

Options: ``checkpoint`` (default the shipped encoder), ``frames`` (``last`` or ``min``), ``batch_size``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from navwm_cli.errors import NavwmError
from navwm_cli.scoring.base import GoalScorer, Imagination, ScorerError
from navwm_cli.scoring.options import ScorerOptions, option

FRAMES = ("last", "min")


class TextImageScorer(GoalScorer):
    """Text goal: distance of the imagined future to the instruction in navwm's text-image space."""

    scorer_id: ClassVar[str] = "textimage"
    goal_kind: ClassVar[str] = "text"

    @dataclass(frozen=True)
    class Options(ScorerOptions):
        checkpoint: str | None = option(None, "text-image encoder: a checkpoint or run directory of navwm language "
                                              "train (none: the shipped shipped:textimage-tiny-apartments)")
        frames: str = option("last", "which imagined frames: the last, or the closest to the instruction of all",
                             choices=FRAMES)
        batch_size: int = option(256, "frames per network call", min=1)

    def __init__(self, options: ScorerOptions | None = None, *, encoder: Any = None, **values: Any) -> None:
        from navwm_cli.world.textimage import SHIPPED_TEXT_IMAGE, TextImageEncoder

        o = self.options = self.make_options(options, values)
        if encoder is None:
            try:
                encoder = TextImageEncoder.from_checkpoint(o.checkpoint or SHIPPED_TEXT_IMAGE)
            except NavwmError as exc:
                raise ScorerError(f"scorer 'textimage': {exc}") from None
        self.encoder = encoder

    @classmethod
    def for_tests(cls, tmp_path: str | Path, **options: Any) -> TextImageScorer:
        """A tiny random-weight encoder saved as a checkpoint and loaded through the real loader."""
        from navwm_cli.world.textimage import save_tiny_encoder

        return cls(checkpoint=str(save_tiny_encoder(Path(tmp_path) / "textimage")), **options)

    def encode_goal(self, goal: str) -> np.ndarray:
        self.check_goal(goal)
        if not self.encoder.model.token_ids([goal]).any():
            raise ScorerError(f"scorer 'textimage': no word of {goal!r} is known to the encoder (it knows "
                              "furniture, colours, rooms and words such as 'go to', 'find', 'near')")
        return self.encoder.texts([goal])[0]  # (D,)

    def score(self, imagination: Imagination, goal_state: np.ndarray) -> np.ndarray:
        rgb = np.asarray(imagination.rgb)
        if rgb.ndim != 5 or rgb.shape[-1] != 3:
            raise ScorerError(f"scorer 'textimage': imagination.rgb must be (N, L, H, W, 3) uint8, got {rgb.shape}")
        picked = rgb[:, -1:] if self.options.frames == "last" else rgb  # (N, L', H, W, 3)
        try:
            emb = self.encoder.images(picked.reshape(-1, *rgb.shape[2:]), self.options.batch_size)  # (N * L', D)
        except NavwmError as exc:
            raise ScorerError(f"scorer 'textimage': {exc}") from None
        cost = (1.0 - emb @ np.asarray(goal_state, dtype=np.float32)) / 2.0  # (N * L',)
        return cost.reshape(len(rgb), -1).min(axis=1).astype(np.float64)  # (N,)
