"""Image-text goal scorers: ``siglip``, ``clip`` and ``blip``.

Each scorer embeds the goal sentence once (``encode_goal``), then for every candidate compares
the imagined frames with it (``score``). A *similarity* per candidate comes from the model
(cosine of the image and text embeddings; for BLIP's image-text matching head, the match
log-odds), averaged over the scored frames; the cost is then

- ``cost="softmax"`` (the paper's, the default): ``1 - softmax(scale * similarity)`` over the N
  candidates of the batch, with the model's own logit scale (``temperature`` overrides it). The
  costs sum to N - 1 and depend on the whole batch, so ``batch_relative`` is True;
- ``cost="cosine"``: ``-similarity``, one candidate at a time (not batch-relative);
- ``cost="match"`` (BLIP's ITM head only): ``1 - P(match)``, not batch-relative.

The options are typed: each scorer's ``Options`` is a subclass of :class:`VLMOptions` (BLIP's
adds ``head`` and the ``match`` cost), so ``navwm plugins`` prints them and a bad
``siglip:key=value`` is one error naming the scorer, the option and the value.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from navwm_cli.scoring.base import GoalScorer, Imagination, ScorerError
from navwm_cli.scoring.options import ScorerOptions, option

FRAMES = ("last", "mean")


def softmax_cost(similarity: np.ndarray, scale: float) -> np.ndarray:
    """The paper's cost: ``1 - softmax(scale * similarity)`` over the candidates. (N,) -> (N,)."""
    z = scale * similarity.astype(np.float64)
    p = np.exp(z - z.max())
    return 1.0 - p / p.sum()


class Backend:
    """What a scorer needs from a model: text goal state, per-image similarities, a logit scale."""

    scale: float  # the model's own multiplier of similarity before a softmax

    def encode_text(self, text: str) -> Any:
        raise NotImplementedError

    def similarity(self, images: np.ndarray, text_state: Any) -> np.ndarray:
        """(M, H, W, 3) uint8 images -> (M,) float64 similarities to the encoded text."""
        raise NotImplementedError


BACKENDS = ("transformers", "open_clip")
DTYPES = ("float32", "float16", "bfloat16")


@dataclass(frozen=True)
class VLMOptions(ScorerOptions):
    """The options every image-text scorer has (each scorer's ``Options`` is a subclass naming it)."""

    model_path: str | None = option(None, "a local save_pretrained folder (or open_clip checkpoint folder)")
    model_id: str | None = option(None, "a model id already in the Hugging Face cache (default: the scorer's own)")
    cache_dir: str | None = option(None, "the Hugging Face cache to look in (default: the standard one)")
    backend: str = option("transformers", "which library runs the model", choices=BACKENDS)
    frames: str = option("last", "which imagined frames: the last, or the mean over all", choices=FRAMES)
    cost: str = option("softmax", "1 - softmax over the candidates (the paper's; batch-relative), or -cosine",
                       choices=("softmax", "cosine"))
    temperature: float | None = option(None, "softmax temperature (default: the model's own logit scale)", above=0)
    device: str | None = option(None, "torch device (default: cuda when available, else cpu)")
    dtype: str = option("float32", "the model's weights' dtype", choices=DTYPES)
    batch_size: int = option(64, "frames per model call", min=1)
    model_name: str | None = option(None, "backend=open_clip: the open_clip architecture, e.g. ViT-B-32")
    pretrained: str | None = option(None, "backend=open_clip: a local checkpoint file")


class VLMScorer(GoalScorer):
    """Shared option handling and cost for the image-text scorers; subclasses pick the model."""

    goal_kind: ClassVar[str] = "text"
    batch_relative: ClassVar[bool] = True  # the default cost is the batch-relative softmax
    default_model_id: ClassVar[str]
    Options: ClassVar[type[ScorerOptions] | None] = VLMOptions  # each scorer gets a subclass naming it

    def __init__(self, options: ScorerOptions | None = None, **values: Any) -> None:
        o = self.options = self.make_options(options, values)
        owner = f"scorer {self.scorer_id!r}"
        self.frames, self.cost, self.temperature = o.frames, o.cost, o.temperature
        self.batch_relative = o.cost == "softmax"  # type: ignore[misc]  # per instance: depends on the cost
        common = {"model_path": o.model_path, "model_id": o.model_id or self.default_model_id,
                  "cache_dir": o.cache_dir, "device": o.device, "dtype": o.dtype, "batch_size": o.batch_size}
        if o.backend == "transformers":
            given = [name for name in ("model_name", "pretrained") if getattr(o, name) is not None]
            if given:
                raise ScorerError(f"{owner}: option {given[0]} is for backend=open_clip, but backend=transformers")
            self.backend = self._transformers_backend(owner, **common)
        else:
            from navwm_vlm.open_clip_backend import OpenClipBackend

            self.backend = OpenClipBackend(owner, **common, model_name=o.model_name, pretrained=o.pretrained)

    # Subclass hooks -----------------------------------------------------------------------------
    def _transformers_backend(self, owner: str, **kwargs: Any) -> Backend:
        raise NotImplementedError

    # Tests ----------------------------------------------------------------------------------------
    @classmethod
    def for_tests(cls, tmp_path: str | os.PathLike[str], **options: Any) -> VLMScorer:
        """A scorer on a tiny random checkpoint written under ``tmp_path`` and loaded the real way."""
        from navwm_vlm.testing import build

        kind = cls.scorer_id
        folder = build(kind, os.path.join(tmp_path, f"tiny-{kind}"))
        return cls(model_path=folder, device="cpu", **options)

    @classmethod
    def contract_example(cls, rng: np.random.Generator, height: int, width: int) -> tuple[str, np.ndarray]:
        """(goal text, frame) that the ``for_tests`` scorer prefers to random frames (navwm's contract test).

        The frame does not depend on ``rng``, so it is computed once per class and size.
        """
        return _contract_example(cls, height, width)

    # The contract -------------------------------------------------------------------------------
    def encode_goal(self, goal: str) -> Any:
        self.check_goal(goal)
        return self.backend.encode_text(goal)

    def similarities(self, imagination: Imagination, goal_state: Any) -> np.ndarray:
        """(N,) similarity of each candidate to the goal (mean over the scored frames)."""
        rgb = np.asarray(imagination.rgb)  # (N, L, H, W, 3)
        if rgb.ndim != 5 or rgb.shape[-1] != 3:
            raise ScorerError(f"scorer {self.scorer_id!r}: imagination.rgb must be (N, L, H, W, 3), got {rgb.shape}")
        picked = rgb[:, -1:] if self.frames == "last" else rgb  # (N, F, H, W, 3)
        n, f = picked.shape[:2]
        if n == 0:
            return np.zeros(0)
        sims = self.backend.similarity(picked.reshape(n * f, *picked.shape[2:]), goal_state)  # (N * F,)
        return sims.reshape(n, f).mean(axis=1)  # (N,)

    def score(self, imagination: Imagination, goal_state: Any) -> np.ndarray:
        sims = self.similarities(imagination, goal_state)  # (N,)
        if self.cost == "softmax":
            scale = 1.0 / self.temperature if self.temperature is not None else self.backend.scale
            return softmax_cost(sims, scale)
        if self.cost == "match":
            return 1.0 / (1.0 + np.exp(sims))  # 1 - sigmoid(log-odds) = 1 - P(match)
        return -sims


@functools.lru_cache(maxsize=16)
def _contract_example(cls: type[VLMScorer], height: int, width: int) -> tuple[str, np.ndarray]:
    import tempfile

    from navwm_vlm.testing import preferred_frame

    text = "go to the red sofa"
    with tempfile.TemporaryDirectory() as tmp:
        frame = preferred_frame(cls.for_tests(tmp), text, height, width)
    frame.setflags(write=False)
    return text, frame


# The scorers -------------------------------------------------------------------------------------


class SigLIPScorer(VLMScorer):
    """SigLIP image-text similarity (``google/siglip-base-patch16-224`` by default)."""

    scorer_id: ClassVar[str] = "siglip"
    default_model_id: ClassVar[str] = "google/siglip-base-patch16-224"

    def _transformers_backend(self, owner: str, **kwargs: Any) -> Backend:
        from transformers import AutoModel

        from navwm_vlm.transformers_backend import DualEncoderBackend

        return DualEncoderBackend(owner, AutoModel, text_padding="max_length", **kwargs)


class CLIPScorer(VLMScorer):
    """CLIP image-text similarity (``openai/clip-vit-base-patch32`` by default)."""

    scorer_id: ClassVar[str] = "clip"
    default_model_id: ClassVar[str] = "openai/clip-vit-base-patch32"

    def _transformers_backend(self, owner: str, **kwargs: Any) -> Backend:
        from transformers import CLIPModel

        from navwm_vlm.transformers_backend import DualEncoderBackend

        return DualEncoderBackend(owner, CLIPModel, text_padding="longest", **kwargs)


class BLIPScorer(VLMScorer):
    """BLIP image-text retrieval (``Salesforce/blip-itm-base-coco``): ITM head or contrastive cosine.

    Extra option ``head``: ``"itm"`` (default; the image-text matching head, whose similarity is
    the match log-odds) or ``"contrastive"`` (cosine of the projected embeddings, as
    ``use_itm_head=False``). Costs: ``softmax`` for both heads, ``cosine`` for the contrastive head,
    ``match`` (``1 - P(match)``) for the ITM head.
    """

    scorer_id: ClassVar[str] = "blip"
    default_model_id: ClassVar[str] = "Salesforce/blip-itm-base-coco"

    @dataclass(frozen=True)
    class Options(VLMOptions):
        cost: str = option("softmax", "1 - softmax over the candidates (batch-relative), -cosine (head=contrastive) "
                                      "or 1 - P(match) (head=itm)", choices=("softmax", "cosine", "match"))
        head: str = option("itm", "the image-text matching head, or the contrastive embeddings' cosine",
                           choices=("itm", "contrastive"))

    def __init__(self, options: ScorerOptions | None = None, **values: Any) -> None:
        o = self.make_options(options, values)
        owner = f"scorer {self.scorer_id!r}"
        if o.head == "itm" and o.cost == "cosine":
            raise ScorerError(f"{owner}: cost=cosine needs head=contrastive; the ITM head gives cost=softmax or "
                              "cost=match")
        if o.head == "contrastive" and o.cost == "match":
            raise ScorerError(f"{owner}: cost=match needs head=itm")
        if o.backend != "transformers":
            raise ScorerError(f"{owner}: BLIP has only the transformers backend, got backend={o.backend}")
        self.head = o.head
        super().__init__(o)

    def _transformers_backend(self, owner: str, **kwargs: Any) -> Backend:
        from navwm_vlm.transformers_backend import BlipBackend

        return BlipBackend(owner, head=self.head, **kwargs)
