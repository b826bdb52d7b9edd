"""Generation quality on held-out windows: PSNR per future-frame index, against copy-the-current-frame.

The windows are the dataset's test split with uniform sampling (stride 1), taken at a fixed
stride along each trajectory so that every method sees exactly the same windows. The
copy baseline predicts every future frame to equal the current one; a world model that does
not beat it has learned nothing about motion.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from navwm_cli.config import DataSection
from navwm_cli.data.windows import WindowDataset


def psnr(pred: np.ndarray, target: np.ndarray) -> np.ndarray:
    """PSNR in dB of uint8 images (..., H, W, 3), one value per image."""
    err = (pred.astype(np.float64) - target.astype(np.float64)) ** 2
    mse = err.reshape(*err.shape[:-3], -1).mean(-1)
    return 10 * np.log10(255.0**2 / np.maximum(mse, 1e-10))


@dataclass
class GenerationResult:
    method: str
    psnr_per_index: list[float]  # mean PSNR of future frame k (k = 1..L)
    windows: int
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def mean_psnr(self) -> float:
        return float(np.mean(self.psnr_per_index))


def test_windows(roots: list[str | Path], data: DataSection, image_size: int, every: int = 8,
                 limit: int | None = None) -> tuple[WindowDataset, list[int]]:
    """The fixed evaluation windows: test split, uniform stride 1, one window every ``every`` frames."""
    ds = WindowDataset(list(roots), "test", replace(data, sampling="uniform", stride=1), image_size=image_size)
    idx = [i for i, (_k, t) in enumerate(ds.index) if (t - ds.index[0][1]) % every == 0]
    return ds, idx[:limit] if limit else idx


def evaluate(predict: Callable[[np.ndarray, np.ndarray], np.ndarray], ds: WindowDataset, idx: list[int],
             method: str, batch: int = 16) -> GenerationResult:
    """``predict(context (N, Tc, H, W, 3) uint8, actions (N, L, 4)) -> (N, L, H, W, 3) uint8``."""
    scores = []
    Tc = ds.cfg.context
    for start in range(0, len(idx), batch):
        items = [ds[i] for i in idx[start:start + batch]]
        frames = np.stack([it["frames"] for it in items])  # (N, Tc + L, H, W, 3)
        actions = np.stack([it["actions"] for it in items])  # (N, L, 4)
        pred = predict(frames[:, :Tc], actions)  # (N, L, H, W, 3)
        scores.append(psnr(pred, frames[:, Tc:]))  # (N, L)
    s = np.concatenate(scores)  # (windows, L)
    return GenerationResult(method, s.mean(0).round(3).tolist(), len(s))


def copy_baseline(context: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """Every future frame equals the current frame."""
    return np.repeat(context[:, -1:], actions.shape[1], axis=1)
