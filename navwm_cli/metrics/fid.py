"""FID (Heusel et al. 2017) as pytorch-fid computes it, without scipy.

Features: ``inception_features`` feeds uint8 frames to pytorch-fid's Inception exactly as its
``fid_score`` does (``ToTensor`` scaling to [0, 1], then the network's own bilinear resize to
299 and ``2x - 1``), giving the 2048-d pool features.

Distance: ``d^2 = |mu1 - mu2|^2 + Tr(S1 + S2 - 2 (S1 S2)^(1/2))`` with ``mu = mean`` and
``S = np.cov(features, rowvar=False)`` (unbiased). pytorch-fid takes the matrix square root
with ``scipy.linalg.sqrtm`` (adding 1e-6 to the diagonals when the product is singular). Only
its trace enters the distance, and that is computed here exactly by symmetric eigenproblems:
``Tr (S1 S2)^(1/2) = sum sqrt(eig(S1^(1/2) S2 S1^(1/2)))`` from statistics, or, from the
features themselves, the sum of the singular values of ``A B^T / sqrt((n - 1)(m - 1))`` (A, B
the centred feature matrices), which is the same number and stays exact when, as with a few
hundred frames against 2048 dimensions, both covariances are singular.
"""

from __future__ import annotations

import numpy as np
import torch

from navwm_cli.metrics import MetricError
from navwm_cli.metrics.inception import InceptionV3FID


def inception_features(images: np.ndarray, net: InceptionV3FID, batch_size: int = 50) -> np.ndarray:
    """uint8 frames (N, H, W, 3) -> pool features (N, 2048) float64."""
    images = np.asarray(images)
    if images.dtype != np.uint8 or images.ndim != 4 or images.shape[-1] != 3:
        raise MetricError(f"FID wants uint8 frames (N, H, W, 3), got {images.shape} {images.dtype}")
    device = next(net.parameters()).device
    out = []
    with torch.inference_mode():
        for start in range(0, len(images), batch_size):
            x = torch.from_numpy(images[start:start + batch_size]).to(device).permute(0, 3, 1, 2)  # (B, 3, H, W)
            out.append(net.features(x.float() / 255.0).double().cpu().numpy())  # (B, 2048)
    return np.concatenate(out) if out else np.zeros((0, 2048))


def statistics(features: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(mean (D,), unbiased covariance (D, D)) of features (N, D), as pytorch-fid's."""
    f = _check_features(features, "features")
    return f.mean(axis=0), np.cov(f, rowvar=False)


def _check_features(features: np.ndarray, name: str) -> np.ndarray:
    f = np.asarray(features, dtype=np.float64)
    if f.ndim != 2 or len(f) < 2:
        raise MetricError(f"a Fréchet distance needs at least 2 feature vectors (N, D) per set; {name} is {f.shape}")
    if not np.isfinite(f).all():
        raise MetricError(f"{name} holds non-finite values")
    return f


def _sqrt_psd(m: np.ndarray) -> np.ndarray:
    w, v = np.linalg.eigh((m + m.T) / 2)
    return (v * np.sqrt(np.clip(w, 0.0, None))) @ v.T


def frechet_distance(mu1: np.ndarray, sigma1: np.ndarray, mu2: np.ndarray, sigma2: np.ndarray) -> float:
    """The Fréchet distance between N(mu1, sigma1) and N(mu2, sigma2)."""
    mu1, mu2 = np.atleast_1d(mu1).astype(np.float64), np.atleast_1d(mu2).astype(np.float64)
    sigma1, sigma2 = np.atleast_2d(sigma1).astype(np.float64), np.atleast_2d(sigma2).astype(np.float64)
    if mu1.shape != mu2.shape or sigma1.shape != sigma2.shape or sigma1.shape != (len(mu1), len(mu1)):
        raise MetricError(f"Fréchet distance: means {mu1.shape} / {mu2.shape} and covariances "
                          f"{sigma1.shape} / {sigma2.shape} do not match")
    r = _sqrt_psd(sigma1)
    tr_covmean = np.sqrt(np.clip(np.linalg.eigvalsh(r @ sigma2 @ r), 0.0, None)).sum()
    diff = mu1 - mu2
    return float(diff @ diff + np.trace(sigma1) + np.trace(sigma2) - 2 * tr_covmean)


def frechet_distance_features(a: np.ndarray, b: np.ndarray) -> float:
    """The Fréchet distance between the Gaussians fitted to features a (N, D) and b (M, D)."""
    a, b = _check_features(a, "the first set"), _check_features(b, "the second set")
    if a.shape[1] != b.shape[1]:
        raise MetricError(f"Fréchet distance: features of {a.shape[1]} and {b.shape[1]} dimensions")
    ca, cb = a - a.mean(0), b - b.mean(0)  # (N, D), (M, D)
    tr_covmean = np.linalg.svd(ca @ cb.T, compute_uv=False).sum() / np.sqrt((len(a) - 1) * (len(b) - 1))
    diff = a.mean(0) - b.mean(0)
    tr1, tr2 = (ca**2).sum() / (len(a) - 1), (cb**2).sum() / (len(b) - 1)  # traces of the covariances
    return float(diff @ diff + tr1 + tr2 - 2 * tr_covmean)
