"""The FID Inception-v3 of pytorch-fid, as a small pure-torch module (no torchvision).

pytorch-fid's ``fid_inception_v3()`` is torchvision's ``Inception3(num_classes=1008,
aux_logits=False)`` with the 2015 TensorFlow graph's weights and four patched block types:
``FIDInceptionA`` and ``FIDInceptionC`` (their 3x3 average pool ignores the zero padding,
``count_include_pad=False``, as TensorFlow's does), ``FIDInceptionE_1`` (the same) and
``FIDInceptionE_2`` (a 3x3 *max* pool in the pool branch). This module is that network layer
for layer, with the same parameter names, so ``pt_inception-2015-12-05-6726825d.pth`` loads
directly. ``InceptionV3FID.features`` is pytorch-fid's ``InceptionV3([3])`` forward: bilinear
resize to 299x299 (``align_corners=False``), ``2x - 1`` from [0, 1], the network up to the
final average pool: (N, 2048).

``tests/test_metrics_fid.py`` checks the features and the FID against pytorch-fid's own on fixed
random weights (``benchmarks/fid_reference.py`` wrote the fixture).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from functools import partial
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from navwm_cli.metrics import MetricError, find_weight_file, load_state_dict_into
from navwm_cli.metrics.testdata import INCEPTION_FILE

SIZE = 299  # input side the network was trained at; pytorch-fid resizes every image to it
INCEPTION_SOURCE = ("pytorch-fid's FID weights: github.com/mseitzer/pytorch-fid/releases/download/fid_weights/"
                    + INCEPTION_FILE)

Pool = Callable[[torch.Tensor], torch.Tensor]
_tf_avg_pool: Pool = partial(F.avg_pool2d, kernel_size=3, stride=1, padding=1, count_include_pad=False)
_max_pool_same: Pool = partial(F.max_pool2d, kernel_size=3, stride=1, padding=1)


class BasicConv2d(nn.Module):
    """conv (no bias) -> batch norm (eps 1e-3) -> ReLU, as torchvision's."""

    def __init__(self, c_in: int, c_out: int, kernel: int | tuple[int, int], stride: int = 1,
                 padding: int | tuple[int, int] = 0) -> None:
        super().__init__()
        self.conv = nn.Conv2d(c_in, c_out, kernel, stride=stride, padding=padding, bias=False)
        self.bn = nn.BatchNorm2d(c_out, eps=0.001)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(self.bn(self.conv(x)))


class InceptionA(nn.Module):
    """35x35 block (``FIDInceptionA``): 1x1 | 1x1-5x5 | 1x1-3x3-3x3 | TF avg pool-1x1."""

    def __init__(self, c_in: int, pool_features: int) -> None:
        super().__init__()
        self.branch1x1 = BasicConv2d(c_in, 64, 1)
        self.branch5x5_1 = BasicConv2d(c_in, 48, 1)
        self.branch5x5_2 = BasicConv2d(48, 64, 5, padding=2)
        self.branch3x3dbl_1 = BasicConv2d(c_in, 64, 1)
        self.branch3x3dbl_2 = BasicConv2d(64, 96, 3, padding=1)
        self.branch3x3dbl_3 = BasicConv2d(96, 96, 3, padding=1)
        self.branch_pool = BasicConv2d(c_in, pool_features, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b5 = self.branch5x5_2(self.branch5x5_1(x))
        b3 = self.branch3x3dbl_3(self.branch3x3dbl_2(self.branch3x3dbl_1(x)))
        bp = self.branch_pool(_tf_avg_pool(x))
        return torch.cat([self.branch1x1(x), b5, b3, bp], 1)  # (N, 224 + pool_features, H, W)


class InceptionB(nn.Module):
    """35x35 -> 17x17 reduction (torchvision's ``InceptionB``, unpatched)."""

    def __init__(self, c_in: int) -> None:
        super().__init__()
        self.branch3x3 = BasicConv2d(c_in, 384, 3, stride=2)
        self.branch3x3dbl_1 = BasicConv2d(c_in, 64, 1)
        self.branch3x3dbl_2 = BasicConv2d(64, 96, 3, padding=1)
        self.branch3x3dbl_3 = BasicConv2d(96, 96, 3, stride=2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b3 = self.branch3x3dbl_3(self.branch3x3dbl_2(self.branch3x3dbl_1(x)))
        return torch.cat([self.branch3x3(x), b3, F.max_pool2d(x, kernel_size=3, stride=2)], 1)  # (N, 768, H', W')


class InceptionC(nn.Module):
    """17x17 block (``FIDInceptionC``): factorised 7x7 convolutions, TF avg pool."""

    def __init__(self, c_in: int, c7: int) -> None:
        super().__init__()
        self.branch1x1 = BasicConv2d(c_in, 192, 1)
        self.branch7x7_1 = BasicConv2d(c_in, c7, 1)
        self.branch7x7_2 = BasicConv2d(c7, c7, (1, 7), padding=(0, 3))
        self.branch7x7_3 = BasicConv2d(c7, 192, (7, 1), padding=(3, 0))
        self.branch7x7dbl_1 = BasicConv2d(c_in, c7, 1)
        self.branch7x7dbl_2 = BasicConv2d(c7, c7, (7, 1), padding=(3, 0))
        self.branch7x7dbl_3 = BasicConv2d(c7, c7, (1, 7), padding=(0, 3))
        self.branch7x7dbl_4 = BasicConv2d(c7, c7, (7, 1), padding=(3, 0))
        self.branch7x7dbl_5 = BasicConv2d(c7, 192, (1, 7), padding=(0, 3))
        self.branch_pool = BasicConv2d(c_in, 192, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b7 = self.branch7x7_3(self.branch7x7_2(self.branch7x7_1(x)))
        bd = x
        for layer in (self.branch7x7dbl_1, self.branch7x7dbl_2, self.branch7x7dbl_3, self.branch7x7dbl_4,
                      self.branch7x7dbl_5):
            bd = layer(bd)
        bp = self.branch_pool(_tf_avg_pool(x))
        return torch.cat([self.branch1x1(x), b7, bd, bp], 1)  # (N, 768, H, W)


class InceptionD(nn.Module):
    """17x17 -> 8x8 reduction (torchvision's ``InceptionD``, unpatched)."""

    def __init__(self, c_in: int) -> None:
        super().__init__()
        self.branch3x3_1 = BasicConv2d(c_in, 192, 1)
        self.branch3x3_2 = BasicConv2d(192, 320, 3, stride=2)
        self.branch7x7x3_1 = BasicConv2d(c_in, 192, 1)
        self.branch7x7x3_2 = BasicConv2d(192, 192, (1, 7), padding=(0, 3))
        self.branch7x7x3_3 = BasicConv2d(192, 192, (7, 1), padding=(3, 0))
        self.branch7x7x3_4 = BasicConv2d(192, 192, 3, stride=2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b3 = self.branch3x3_2(self.branch3x3_1(x))
        b7 = self.branch7x7x3_4(self.branch7x7x3_3(self.branch7x7x3_2(self.branch7x7x3_1(x))))
        return torch.cat([b3, b7, F.max_pool2d(x, kernel_size=3, stride=2)], 1)  # (N, 1280, H', W')


class InceptionE(nn.Module):
    """8x8 block: ``FIDInceptionE_1`` with the TF average pool, ``FIDInceptionE_2`` with a max pool."""

    def __init__(self, c_in: int, pool: Pool) -> None:
        super().__init__()
        self.pool = pool
        self.branch1x1 = BasicConv2d(c_in, 320, 1)
        self.branch3x3_1 = BasicConv2d(c_in, 384, 1)
        self.branch3x3_2a = BasicConv2d(384, 384, (1, 3), padding=(0, 1))
        self.branch3x3_2b = BasicConv2d(384, 384, (3, 1), padding=(1, 0))
        self.branch3x3dbl_1 = BasicConv2d(c_in, 448, 1)
        self.branch3x3dbl_2 = BasicConv2d(448, 384, 3, padding=1)
        self.branch3x3dbl_3a = BasicConv2d(384, 384, (1, 3), padding=(0, 1))
        self.branch3x3dbl_3b = BasicConv2d(384, 384, (3, 1), padding=(1, 0))
        self.branch_pool = BasicConv2d(c_in, 192, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b3 = self.branch3x3_1(x)
        b3 = torch.cat([self.branch3x3_2a(b3), self.branch3x3_2b(b3)], 1)  # (N, 768, H, W)
        bd = self.branch3x3dbl_2(self.branch3x3dbl_1(x))
        bd = torch.cat([self.branch3x3dbl_3a(bd), self.branch3x3dbl_3b(bd)], 1)  # (N, 768, H, W)
        bp = self.branch_pool(self.pool(x))
        return torch.cat([self.branch1x1(x), b3, bd, bp], 1)  # (N, 2048, H, W)


class InceptionV3FID(nn.Module):
    """pytorch-fid's FID Inception-v3 up to the final average pool (parameter names as torchvision's)."""

    def __init__(self) -> None:
        super().__init__()
        self.Conv2d_1a_3x3 = BasicConv2d(3, 32, 3, stride=2)
        self.Conv2d_2a_3x3 = BasicConv2d(32, 32, 3)
        self.Conv2d_2b_3x3 = BasicConv2d(32, 64, 3, padding=1)
        self.Conv2d_3b_1x1 = BasicConv2d(64, 80, 1)
        self.Conv2d_4a_3x3 = BasicConv2d(80, 192, 3)
        self.Mixed_5b = InceptionA(192, pool_features=32)
        self.Mixed_5c = InceptionA(256, pool_features=64)
        self.Mixed_5d = InceptionA(288, pool_features=64)
        self.Mixed_6a = InceptionB(288)
        self.Mixed_6b = InceptionC(768, c7=128)
        self.Mixed_6c = InceptionC(768, c7=160)
        self.Mixed_6d = InceptionC(768, c7=160)
        self.Mixed_6e = InceptionC(768, c7=192)
        self.Mixed_7a = InceptionD(768)
        self.Mixed_7b = InceptionE(1280, pool=_tf_avg_pool)
        self.Mixed_7c = InceptionE(2048, pool=_max_pool_same)
        self.eval().requires_grad_(False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, 3, 299, 299) in [-1, 1] -> pool features (N, 2048)."""
        x = self.Conv2d_2b_3x3(self.Conv2d_2a_3x3(self.Conv2d_1a_3x3(x)))  # (N, 64, 147, 147)
        x = F.max_pool2d(x, kernel_size=3, stride=2)  # (N, 64, 73, 73)
        x = self.Conv2d_4a_3x3(self.Conv2d_3b_1x1(x))  # (N, 192, 71, 71)
        x = F.max_pool2d(x, kernel_size=3, stride=2)  # (N, 192, 35, 35)
        for block in (self.Mixed_5b, self.Mixed_5c, self.Mixed_5d, self.Mixed_6a, self.Mixed_6b, self.Mixed_6c,
                      self.Mixed_6d, self.Mixed_6e, self.Mixed_7a, self.Mixed_7b, self.Mixed_7c):
            x = block(x)  # ... (N, 768, 17, 17) ... (N, 2048, 8, 8)
        return F.adaptive_avg_pool2d(x, 1).flatten(1)  # (N, 2048)

    def features(self, images: torch.Tensor) -> torch.Tensor:
        """pytorch-fid's ``InceptionV3([3])``: images (N, 3, H, W) in [0, 1] -> (N, 2048)."""
        if images.ndim != 4 or images.shape[1] != 3:
            raise MetricError(f"FID Inception wants images (N, 3, H, W), got {tuple(images.shape)}")
        dtype = next(self.parameters()).dtype
        x = F.interpolate(images.to(dtype), size=(SIZE, SIZE), mode="bilinear", align_corners=False)
        return self(2 * x - 1)


def find_inception_weights(path: str | os.PathLike | None = None) -> Path:
    return find_weight_file("FID Inception-v3", INCEPTION_FILE, path, "--inception", INCEPTION_SOURCE)


def load_inception(path: str | os.PathLike | None = None, device: str | torch.device = "cpu") -> InceptionV3FID:
    """Build the FID Inception from ``pt_inception-2015-12-05-6726825d.pth`` (explicit path or the hub dir)."""
    net = InceptionV3FID()
    load_state_dict_into(net, find_inception_weights(path), "FID Inception-v3",
                         "pytorch-fid's FID Inception state dict (Conv2d_1a_3x3.conv.weight ...)")
    return net.to(device)
