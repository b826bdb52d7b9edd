"""Per-frame image metrics of predicted against true uint8 frames: PSNR, SSIM, LPIPS.

Every function takes two uint8 arrays of the same shape (..., H, W, 3) and returns one value
per image (...). PSNR uses the 255 peak; SSIM is torchmetrics' ``structural_similarity_index_measure``
with its defaults (Gaussian window 11, sigma 1.5, K1 0.01, K2 0.03) on [0, 1] images, averaged
over the three channels; LPIPS is the built-in LPIPS-AlexNet v0.1
(``navwm_cli/scoring/lpips.py``, equal to the reference ``lpips`` package) at the frames' own
resolution (at least 31 px).
"""

from __future__ import annotations

import numpy as np
import torch

from navwm_cli.metrics import MetricError


def _pair(pred: np.ndarray, target: np.ndarray, metric: str) -> tuple[np.ndarray, np.ndarray]:
    pred, target = np.asarray(pred), np.asarray(target)
    if pred.shape != target.shape or pred.dtype != np.uint8 or target.dtype != np.uint8 or pred.ndim < 3 \
            or pred.shape[-1] != 3:
        raise MetricError(f"{metric} wants two uint8 arrays (..., H, W, 3) of one shape, got {pred.shape} "
                          f"{pred.dtype} and {target.shape} {target.dtype}")
    return pred, target


def _flat_tensor(images: np.ndarray) -> torch.Tensor:
    """uint8 (..., H, W, 3) -> float32 (N, 3, H, W) in [0, 1]."""
    flat = np.ascontiguousarray(images.reshape(-1, *images.shape[-3:]))
    return torch.from_numpy(flat).permute(0, 3, 1, 2).float() / 255.0


def psnr(pred: np.ndarray, target: np.ndarray) -> np.ndarray:
    """PSNR in dB of uint8 images (..., H, W, 3), one value per image."""
    pred, target = _pair(pred, target, "PSNR")
    err = (pred.astype(np.float64) - target.astype(np.float64)) ** 2
    mse = err.reshape(*err.shape[:-3], -1).mean(-1)
    return 10 * np.log10(255.0**2 / np.maximum(mse, 1e-10))


def pooled_psnr(pred: np.ndarray, target: np.ndarray) -> np.ndarray:
    """PSNR in dB of the mean squared error over the first axis: (N, ..., H, W, 3) uint8 -> (...).

    Unlike the mean of per-image PSNRs, a few exactly predicted images (a robot standing still,
    copied to the last pixel: 148 dB each) cannot dominate it.
    """
    pred, target = _pair(pred, target, "PSNR")
    err = (pred.astype(np.float64) - target.astype(np.float64)) ** 2  # (N, ..., H, W, 3)
    mse = err.reshape(*err.shape[:-3], -1).mean(-1).mean(0)  # (...)
    return 10 * np.log10(255.0**2 / np.maximum(mse, 1e-10))


class RegionError:
    """Squared error pooled separately over the pixels a warp reaches (``valid``) and its holes.

    ``add(pred, target, valid)`` with frames (..., H, W, 3) uint8 and ``valid`` (..., H, W) bool;
    :meth:`psnr` gives PSNR in dB of each region's pooled MSE (all channels), so the holes' figure is
    not diluted by the pixels geometry gets right, nor the other way round."""

    def __init__(self) -> None:
        self.sse = {"valid": 0.0, "holes": 0.0}
        self.count = {"valid": 0, "holes": 0}

    def add(self, pred: np.ndarray, target: np.ndarray, valid: np.ndarray) -> None:
        pred, target = _pair(pred, target, "PSNR")
        valid = np.asarray(valid, dtype=bool)
        if valid.shape != pred.shape[:-1]:
            raise MetricError(f"valid mask {valid.shape} does not match frames {pred.shape}")
        err = ((pred.astype(np.float64) - target.astype(np.float64)) ** 2).sum(-1)  # (..., H, W)
        for region, where in (("valid", valid), ("holes", ~valid)):
            self.sse[region] += float(err[where].sum())
            self.count[region] += int(where.sum()) * pred.shape[-1]

    def psnr(self) -> dict[str, float | None]:
        """{"valid": dB, "holes": dB, "hole_fraction": share of pixels in the holes}; None for an empty region."""
        out: dict[str, float | None] = {}
        for region in ("valid", "holes"):
            n = self.count[region]
            out[region] = None if n == 0 else float(10 * np.log10(255.0**2 / max(self.sse[region] / n, 1e-10)))
        total = self.count["valid"] + self.count["holes"]
        out["hole_fraction"] = None if total == 0 else self.count["holes"] / total
        return out


def ssim(pred: np.ndarray, target: np.ndarray, batch_size: int = 256) -> np.ndarray:
    """SSIM (torchmetrics, Gaussian 11x11, sigma 1.5) of uint8 images (..., H, W, 3), one value per image."""
    from torchmetrics.functional.image import structural_similarity_index_measure

    pred, target = _pair(pred, target, "SSIM")
    if min(pred.shape[-3:-1]) < 11:
        raise MetricError(f"SSIM needs images of at least 11x11 (its Gaussian window), got {pred.shape[-3]}x"
                          f"{pred.shape[-2]}")
    a, b = _flat_tensor(pred), _flat_tensor(target)  # (N, 3, H, W)
    out = [structural_similarity_index_measure(a[i:i + batch_size], b[i:i + batch_size], data_range=1.0,
                                               reduction="none")
           for i in range(0, len(a), batch_size)]
    return torch.cat(out).double().numpy().reshape(pred.shape[:-3])


def lpips(pred: np.ndarray, target: np.ndarray, net: torch.nn.Module, batch_size: int = 256) -> np.ndarray:
    """LPIPS (AlexNet, v0.1) of uint8 images (..., H, W, 3) with ``net`` from ``scoring.lpips.load_lpips``."""
    from navwm_cli.scoring.lpips import MIN_SIDE, lpips_distance, lpips_input

    pred, target = _pair(pred, target, "LPIPS")
    if min(pred.shape[-3:-1]) < MIN_SIDE:
        raise MetricError(f"LPIPS (AlexNet) needs images of at least {MIN_SIDE}x{MIN_SIDE}, got "
                          f"{pred.shape[-3]}x{pred.shape[-2]}")
    a = lpips_input(pred.reshape(-1, *pred.shape[-3:]))  # (N, 3, H, W) in [-1, 1]
    b = lpips_input(target.reshape(-1, *target.shape[-3:]))
    out = [lpips_distance(a[i:i + batch_size], b[i:i + batch_size], net) for i in range(0, len(a), batch_size)]
    return torch.cat(out).double().cpu().numpy().reshape(pred.shape[:-3])
