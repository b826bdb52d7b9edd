"""DreamSim (Fu et al. 2023) through the ``dreamsim`` package, when it is installed.

navwm does not depend on ``dreamsim`` (it pulls in torchvision, timm, open_clip and peft). When
the package is importable, ``DreamSim`` loads its default ensemble model from a local weights
folder (``cache_dir``, default ``<torch hub dir>/dreamsim``; the package's own default is
``./models``) and scores frames with the package's own preprocessing (bicubic resize to
224x224, [0, 1]). The package downloads missing weights on first use; navwm refuses that
download and reports the folder instead. Without the package the metric is skipped with a
one-line reason.
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import logging
import os
from pathlib import Path
from typing import Any
from unittest import mock

import numpy as np
import torch

from navwm_cli.metrics import MetricError

log = logging.getLogger(__name__)


def default_dreamsim_dir() -> Path:
    from navwm_cli.hub import hub_checkpoints_dir

    return hub_checkpoints_dir().parent / "dreamsim"


def dreamsim_installed() -> bool:
    try:
        return importlib.util.find_spec("dreamsim") is not None
    except (ImportError, ValueError):
        return False


class DreamSim:
    """``DreamSim(cache_dir)(pred, target)``: DreamSim distances of uint8 frames (..., H, W, 3) -> (...)."""

    def __init__(self, cache_dir: str | os.PathLike | None = None, device: str | torch.device = "cpu",
                 batch_size: int = 64) -> None:
        if not dreamsim_installed():
            raise MetricError("DreamSim needs the dreamsim package (pip install dreamsim; it brings torchvision), "
                              "which is not installed")
        folder = Path(cache_dir).expanduser() if cache_dir is not None else default_dreamsim_dir()
        if not folder.is_dir():
            raise MetricError(f"DreamSim weights missing: {folder} does not exist; put the unzipped DreamSim "
                              "checkpoint folder there or pass --dreamsim-dir DIR. navwm never downloads weights.")
        self.device, self.batch_size = torch.device(device), batch_size
        self.model, self.preprocess = _load(folder, self.device)

    def __call__(self, pred: np.ndarray, target: np.ndarray) -> np.ndarray:
        from PIL import Image

        pred, target = np.asarray(pred), np.asarray(target)
        if pred.shape != target.shape or pred.dtype != np.uint8 or pred.ndim < 3 or pred.shape[-1] != 3:
            raise MetricError(f"DreamSim wants two uint8 arrays (..., H, W, 3) of one shape, got {pred.shape} "
                              f"{pred.dtype} and {target.shape} {target.dtype}")
        a, b = pred.reshape(-1, *pred.shape[-3:]), target.reshape(-1, *target.shape[-3:])
        out = []
        with torch.inference_mode():
            for start in range(0, len(a), self.batch_size):
                xa, xb = ([self.preprocess(Image.fromarray(f)) for f in x[start:start + self.batch_size]] for x in (a, b))
                d = self.model(torch.cat(xa).to(self.device), torch.cat(xb).to(self.device))
                out.append(d.reshape(-1).double().cpu())
        return torch.cat(out).numpy().reshape(pred.shape[:-3])


def _load(folder: Path, device: torch.device) -> tuple[Any, Any]:
    """dreamsim.dreamsim(cache_dir=folder) with its downloads refused and its prints sent to the log."""
    import dreamsim

    def refuse(url: str, *args: Any, **kwargs: Any) -> None:
        raise MetricError(f"DreamSim weights missing in {folder}: the dreamsim package wanted to download {url}. "
                          "Put the unzipped DreamSim checkpoint folder there (or pass --dreamsim-dir DIR); "
                          "navwm never downloads weights.")

    printed = io.StringIO()
    with mock.patch.object(torch.hub, "download_url_to_file", refuse), \
            mock.patch.dict(os.environ, {"HF_HUB_OFFLINE": "1"}), contextlib.redirect_stdout(printed):
        model, preprocess = dreamsim.dreamsim(pretrained=True, device=str(device), cache_dir=str(folder))
    if printed.getvalue().strip():
        log.debug("dreamsim: %s", printed.getvalue().strip())
    return model, preprocess
