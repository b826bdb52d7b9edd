"""Deterministic stand-in weights and image pairs for LPIPS tests and the parity check.

Needs only numpy and torch (no navwm import), so the parity script
``benchmarks/lpips_reference.py`` loads this file by path inside a separate environment that has
the reference ``lpips`` package. Everything is drawn from numpy's PCG64 ``Generator.random``
(uniform doubles), whose stream is stable across numpy versions, and rounded to float32.

The files written have the layouts of the real ones:

- ``alexnet-owt-7be5be79.pth``: a torchvision AlexNet state dict; only ``features.*`` is written
  (the real file's 57M-parameter ``classifier.*`` is never used by LPIPS), plus one small
  ``classifier.6.bias`` so loaders are seen to ignore the rest;
- ``alex.pth``: the LPIPS v0.1 linear heads, ``lin{k}.model.1.weight`` of shape (1, C_k, 1, 1).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

ALEXNET_FILE = "alexnet-owt-7be5be79.pth"
HEADS_FILE = "alex.pth"

# torchvision AlexNet ``features``: index -> (out, in, kernel) of each conv
ALEXNET_CONVS = {0: (64, 3, 11), 3: (192, 64, 5), 6: (384, 192, 3), 8: (256, 384, 3), 10: (256, 256, 3)}
TAP_CHANNELS = (64, 192, 384, 256, 256)  # channels at the five ReLU taps


def _uniform(rng: np.random.Generator, shape: tuple[int, ...], low: float, high: float) -> torch.Tensor:
    return torch.from_numpy((low + (high - low) * rng.random(shape)).astype(np.float32))


def random_lpips_state_dicts(seed: int = 0) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    """(AlexNet features state dict, LPIPS heads state dict) drawn from ``seed``."""
    rng = np.random.default_rng(seed)
    features: dict[str, torch.Tensor] = {}
    for idx, (c_out, c_in, k) in ALEXNET_CONVS.items():
        bound = float(np.sqrt(6.0 / (c_in * k * k)))  # He-uniform: activations stay O(1) through the stack
        features[f"features.{idx}.weight"] = _uniform(rng, (c_out, c_in, k, k), -bound, bound)
        features[f"features.{idx}.bias"] = _uniform(rng, (c_out,), -0.05, 0.1)
    heads = {
        f"lin{k}.model.1.weight": _uniform(rng, (1, c, 1, 1), 0.0, 0.2)  # non-negative, scaled like the trained heads
        for k, c in enumerate(TAP_CHANNELS)
    }
    return features, heads


def save_lpips_weights(directory: str | Path, seed: int = 0) -> tuple[Path, Path]:
    """Write ``alexnet-owt-7be5be79.pth`` and ``alex.pth`` drawn from ``seed`` into ``directory``."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    features, heads = random_lpips_state_dicts(seed)
    features["classifier.6.bias"] = torch.zeros(10)  # not a feature: loaders must ignore it
    alex, lin = directory / ALEXNET_FILE, directory / HEADS_FILE
    torch.save(features, alex)
    torch.save(heads, lin)
    return alex, lin


def _bilinear(grid: np.ndarray, h: int, w: int) -> np.ndarray:
    """(gh, gw, C) -> (h, w, C) by separable linear interpolation (align-corners)."""
    gh, gw, _ = grid.shape
    ys, xs = np.linspace(0, gh - 1, h), np.linspace(0, gw - 1, w)
    y0 = np.clip(np.floor(ys).astype(int), 0, gh - 2)
    x0 = np.clip(np.floor(xs).astype(int), 0, gw - 2)
    fy, fx = (ys - y0)[:, None, None], (xs - x0)[None, :, None]
    g00, g01 = grid[y0][:, x0], grid[y0][:, x0 + 1]
    g10, g11 = grid[y0 + 1][:, x0], grid[y0 + 1][:, x0 + 1]
    return (1 - fy) * ((1 - fx) * g00 + fx * g01) + fy * ((1 - fx) * g10 + fx * g11)


def smooth_image(rng: np.random.Generator, h: int, w: int, cells: int = 5) -> np.ndarray:
    """A smooth (h, w, 3) float64 image in [-1, 1]: a random coarse grid, interpolated."""
    return _bilinear(2.0 * rng.random((cells, cells, 3)) - 1.0, h, w)


def image_pairs(seed: int = 0) -> list[dict[str, object]]:
    """Deterministic test pairs: float32 (3, H, W) images in [-1, 1], and one uint8 (H, W, 3) pair.

    Each entry: ``{"name", "a", "b", "uint8"}``; ``uint8`` pairs hold (H, W, 3) uint8 arrays.
    """
    rng = np.random.default_rng(seed)
    pairs: list[dict[str, object]] = []
    for name, (h, w), strength in [
        ("64-near", (64, 64), 0.1), ("64-mid", (64, 64), 0.5), ("64-far", (64, 64), 2.0),
        ("48x80-mid", (48, 80), 0.5), ("128-mid", (128, 128), 0.5), ("32-mid", (32, 32), 0.5),
    ]:
        a = smooth_image(rng, h, w)
        b = np.clip(a + strength * smooth_image(rng, h, w, cells=9), -1.0, 1.0)
        pairs.append({"name": name, "a": a.transpose(2, 0, 1).astype(np.float32),
                      "b": b.transpose(2, 0, 1).astype(np.float32), "uint8": False})
    a = ((smooth_image(rng, 64, 64) + 1.0) * 127.5).round().astype(np.uint8)
    b = ((smooth_image(rng, 64, 64) + 1.0) * 127.5).round().astype(np.uint8)
    pairs.append({"name": "uint8-64", "a": a, "b": b, "uint8": True})
    return pairs
