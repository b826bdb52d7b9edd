"""Training the text-image encoder (``models/textimage.py``) on frames navwm renders and imagines.

The views are frames of the embedded apartments with what each shows: rendered ones
(``sim.captions.render_views``: 60 % looking at a piece of furniture from 0.4-2.5 m, 40 % from
random free poses) and, with a world model, *imagined* ones (``evaluation.language.imagined_views``:
the model's future at the end of a straight drive towards such a view, labelled with what the true
view at that pose shows). The planner scores imagined frames, so the encoder trains on them
(posterior means and one-step samples) beside rendered ones. The views are collected once and
saved in the run (``views.npz``), so a resumed run trains on the same data; the command line
(``cli/language.py``) hands this module the imagining and the probe, so training imports neither
the planner nor the evaluation.

``TextImageTask`` is what :func:`navwm_cli.training.loop.train` trains (the loop of ``pretrain``
and ``policy train``: AdamW, warm-up + cosine, EMA, safetensors checkpoints, resume,
``metrics.jsonl``). A batch is B frames and one true sentence about each (``sim.captions.describe``);
the target of frame i and sentence j is 1 when the simulator says sentence j holds for frame i (so
two frames of the same red sofa are both right for "the red sofa"), and the loss is CLIP's
symmetric cross-entropy against those targets, normalised per row. The probe is retrieval on
apartments the encoder never saw (``evaluation/language.py``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from navwm_cli.codecs import images_from_uint8
from navwm_cli.errors import NavwmError
from navwm_cli.models.textimage import build_textimage
from navwm_cli.sim.captions import MIN_SHARE, VOCABULARY, ViewObject, Views, describe, render_views


class TextImageError(NavwmError):
    """Bad settings or views for the text-image encoder."""


def collect_views(scenes: list[str], per_scene: int, seed: int, imagine: Callable[[str], Views] | None = None,
                  progress: Any = None) -> Views:
    """Rendered views of every scene, and ``imagine(scene)``'s (``evaluation.language.imagined_views``
    with a world model: what the planner's frames look like)."""
    parts = []
    for k, scene in enumerate(scenes):
        parts.append(render_views(scene, per_scene, seed))
        if imagine is not None:
            parts.append(imagine(scene))
        if progress is not None:
            progress(k + 1, len(scenes), scene)
    return Views.concat(parts)


def match_matrix(objects: list[list[ViewObject]], queries: list[Any]) -> np.ndarray:
    """(B, B) 1 where query j holds for frame i."""
    return np.array([[float(q.holds(view)) for q in queries] for view in objects], dtype=np.float32)


class TextImageTask:
    """Train a text-image encoder on :class:`Views` (see the module docstring)."""

    resume_sections = ("textimage",)

    def __init__(self, views: Views, settings: dict[str, Any], batch_size: int, seed: int,
                 probe: Any = None, device: torch.device | None = None) -> None:
        self.settings = dict(settings)
        self.device = device or torch.device("cpu")
        keep = [i for i, o in enumerate(views.objects) if any(v.share >= MIN_SHARE for v in o)]  # they carry a sentence
        if len(keep) < 2:
            raise TextImageError(f"only {len(keep)} of {len(views)} views show furniture; need at least 2")
        self.views, self.keep = views, np.array(keep)
        self.batch_size, self.seed = int(batch_size), int(seed)
        self._probe = probe
        self._model_config = self.build_model().config.to_dict()

    def build_model(self) -> torch.nn.Module:
        return build_textimage(self.settings["model"], list(VOCABULARY))

    def batch(self, step: int, rank: int, world: int) -> dict[str, Any]:
        rng = np.random.default_rng([self.seed, step, rank])
        idx = rng.choice(self.keep, size=min(len(self.keep), max(2, self.batch_size // world)), replace=False)
        described = [describe(self.views.objects[i], rng) for i in idx]
        sentences, queries = [d[0] for d in described], [d[1] for d in described]  # type: ignore[index]
        rgb = self.views.rgb[idx]
        if self.settings.get("flip", True):  # left-right mirror: the words do not change
            flip = rng.random(len(idx)) < 0.5
            rgb = np.where(flip[:, None, None, None], rgb[:, :, ::-1], rgb)
        targets = match_matrix([self.views.objects[i] for i in idx], queries)
        return {"images": images_from_uint8(np.ascontiguousarray(rgb)).to(self.device), "sentences": sentences,
                "targets": torch.as_tensor(targets, device=self.device)}

    def loss(self, model: torch.nn.Module, teacher: torch.nn.Module, batch: dict[str, Any],
             generator: torch.Generator) -> tuple[torch.Tensor, dict[str, float]]:
        inner = getattr(model, "module", model)
        img = inner.encode_image(batch["images"])  # (B, D)
        txt = inner.encode_text(batch["sentences"])  # (B, D)
        logits = inner.logit_scale.clamp(max=math.log(100)).exp() * img @ txt.T  # (B, B) image i, sentence j
        t = batch["targets"]  # (B, B), diagonal 1
        loss_i = -(F.log_softmax(logits, dim=1) * t / t.sum(1, keepdim=True)).sum(1).mean()
        loss_t = -(F.log_softmax(logits, dim=0) * t / t.sum(0, keepdim=True)).sum(0).mean()
        right = (t.gather(1, logits.argmax(1, keepdim=True)) > 0).float().mean()
        return (loss_i + loss_t) / 2, {"batch_top1": float(right), "logit_scale": float(inner.logit_scale.detach().exp())}

    def checkpoint_config(self) -> dict[str, Any]:
        return {"model": self._model_config, "textimage": self.settings}

    def probe(self, ema: torch.nn.Module) -> dict[str, float]:
        return {} if self._probe is None else self._probe(ema)


def prepare(run_dir: str | Path, scenes: list[str], probe_scenes: list[str], per_scene: int, seed: int,
            world_model: str | None, imagined_per_scene: int, model: str, batch_size: int,
            imagine: Callable[[str], Views] | None = None,
            probe: Callable[[torch.nn.Module], dict[str, float]] | None = None, progress: Any = None) -> TextImageTask:
    """The task of ``navwm language train``: the run's views (collected once, then read back) and its
    probe. ``world_model`` and ``imagined_per_scene`` are recorded; ``imagine`` makes those views."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    settings = {"model": model, "scenes": list(scenes), "probe_scenes": list(probe_scenes), "per_scene": per_scene,
                "world_model": world_model, "imagined_per_scene": imagined_per_scene, "seed": seed, "flip": True}
    meta = run_dir / "views.json"
    path = run_dir / "views.npz"
    if meta.exists() and json.loads(meta.read_text()) != settings:
        raise TextImageError(f"{run_dir}: its views were collected with other settings ({meta}); "
                             "give another --out or the same settings")
    if path.exists() and meta.exists():
        views = Views.load(path)
    else:
        meta.write_text(json.dumps(settings, indent=1))
        views = collect_views(scenes, per_scene, seed, imagine, progress)
        views.save(path)
    return TextImageTask(views, settings, batch_size=batch_size, seed=seed, probe=probe)
