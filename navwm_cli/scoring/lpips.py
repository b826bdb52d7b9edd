"""LPIPS (Zhang et al. 2018, v0.1, AlexNet backbone) as a small pure-torch module, and the ``lpips`` scorer.

The network is the reference ``lpips`` package's ``LPIPS(net="alex")`` without torchvision:

1. scaling layer: ``x' = (x - shift) / scale`` on images in [-1, 1];
2. torchvision AlexNet ``features`` (same layer layout, so ``features.0.weight`` ... of the
   standard ``alexnet-owt-7be5be79.pth`` load directly), tapped after each of its five ReLUs;
3. each tap unit-normalised over channels, squared difference, a 1x1 linear head
   (``lin{k}.model.1.weight`` of the package's ``weights/v0.1/alex.pth``), spatial mean;
4. the sum over the five taps: one distance per image pair.

Weights come from local files only: explicit paths, else ``<torch hub dir>/checkpoints`` (torch's
rule: ``$TORCH_HOME/hub``, default ``~/.cache/torch/hub``); for the heads also the ``weights/v0.1``
folder of an installed ``lpips`` package (found without importing it). Nothing is downloaded.
``tests/test_scoring_lpips.py`` checks equality with the reference package on fixed random weights.
"""

from __future__ import annotations

import importlib.util
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from navwm_cli.codecs.base import CodecError, images_from_uint8
from navwm_cli.hub import hub_checkpoints_dir, read_state_dict, take_entries
from navwm_cli.scoring.base import GoalScorer, Imagination, ScorerError
from navwm_cli.scoring.lpips_testdata import ALEXNET_FILE, HEADS_FILE, TAP_CHANNELS
from navwm_cli.scoring.options import ScorerOptions, option

SHIFT = (-0.030, -0.088, -0.188)  # the lpips ScalingLayer constants (ImageNet statistics in [-1, 1] units)
SCALE = (0.458, 0.448, 0.450)
MIN_SIDE = 31  # smallest image side AlexNet's three poolings accept (conv1 7x7 -> pool 3x3 -> pool 1x1)
FRAMES = ("last", "mean")


# ---------------------------------------------------------------------------------------------
# the network


def _alexnet_features() -> nn.Sequential:
    """torchvision's ``AlexNet.features``, layer for layer (indices 0..12)."""
    return nn.Sequential(
        nn.Conv2d(3, 64, kernel_size=11, stride=4, padding=2),  # 0
        nn.ReLU(inplace=False),  # 1  tap 0
        nn.MaxPool2d(kernel_size=3, stride=2),  # 2
        nn.Conv2d(64, 192, kernel_size=5, padding=2),  # 3
        nn.ReLU(inplace=False),  # 4  tap 1
        nn.MaxPool2d(kernel_size=3, stride=2),  # 5
        nn.Conv2d(192, 384, kernel_size=3, padding=1),  # 6
        nn.ReLU(inplace=False),  # 7  tap 2
        nn.Conv2d(384, 256, kernel_size=3, padding=1),  # 8
        nn.ReLU(inplace=False),  # 9  tap 3
        nn.Conv2d(256, 256, kernel_size=3, padding=1),  # 10
        nn.ReLU(inplace=False),  # 11 tap 4
        nn.MaxPool2d(kernel_size=3, stride=2),  # 12 (unused by LPIPS; kept for the layout)
    )


TAPS = (1, 4, 7, 9, 11)  # indices in ``features`` after which LPIPS reads the activations


class _LinHead(nn.Module):
    """lpips' ``NetLinLayer``: (Dropout, 1x1 conv to one channel); dropout is inert in eval."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.model = nn.Sequential(nn.Dropout(), nn.Conv2d(channels, 1, kernel_size=1, bias=False))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.model(x)


def _unit_normalise(x: torch.Tensor, eps: float = 1e-10) -> torch.Tensor:
    return x / (torch.sqrt(torch.sum(x**2, dim=1, keepdim=True)) + eps)  # lpips.normalize_tensor


class LPIPSAlex(nn.Module):
    """LPIPS v0.1 with AlexNet; ``forward(a, b)`` takes (N, 3, H, W) in [-1, 1], returns (N,)."""

    def __init__(self) -> None:
        super().__init__()
        self.register_buffer("shift", torch.tensor(SHIFT).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("scale", torch.tensor(SCALE).view(1, 3, 1, 1), persistent=False)
        self.features = _alexnet_features()
        self.lin0, self.lin1, self.lin2, self.lin3, self.lin4 = (_LinHead(c) for c in TAP_CHANNELS)
        self.eval().requires_grad_(False)

    @property
    def heads(self) -> list[_LinHead]:
        return [self.lin0, self.lin1, self.lin2, self.lin3, self.lin4]

    def embed(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Images (N, 3, H, W) in [-1, 1] -> the five unit-normalised taps [(N, C_k, h_k, w_k)]."""
        check_lpips_images(x)
        h = (x.to(self.shift.dtype) - self.shift) / self.scale  # (N, 3, H, W)
        taps = []
        for i, layer in enumerate(self.features[: TAPS[-1] + 1]):
            h = layer(h)
            if i in TAPS:
                taps.append(_unit_normalise(h))
        return taps

    def distance_embedded(self, fa: list[torch.Tensor], fb: list[torch.Tensor]) -> torch.Tensor:
        """LPIPS from two ``embed`` results (batch sizes broadcast, e.g. N against 1) -> (N,)."""
        total = None
        for head, a, b in zip(self.heads, fa, fb, strict=True):
            d = head((a - b) ** 2).mean(dim=(2, 3), keepdim=True)  # (N, 1, 1, 1) spatial average
            total = d if total is None else total + d
        return total.flatten()  # (N,)

    def forward(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        return self.distance_embedded(self.embed(a), self.embed(b))


def check_lpips_images(x: Any) -> torch.Tensor:
    if not isinstance(x, torch.Tensor) or x.ndim != 4 or x.shape[1] != 3 or not x.is_floating_point():
        got = f"{tuple(x.shape)} {x.dtype}" if isinstance(x, torch.Tensor) else type(x).__name__
        raise ScorerError(f"LPIPS wants float images (N, 3, H, W) in [-1, 1], got {got}")
    if min(x.shape[-2:]) < MIN_SIDE:
        raise ScorerError(
            f"LPIPS (AlexNet) needs images at least {MIN_SIDE}x{MIN_SIDE}, got {x.shape[-2]}x{x.shape[-1]}; "
            "resize them first (the lpips scorer's `size` option does)"
        )
    return x


def lpips_input(images: np.ndarray) -> torch.Tensor:
    """uint8 (H, W, 3) or (N, H, W, 3) -> float32 (N, 3, H, W) in [-1, 1] (as ``lpips.im2tensor``)."""
    try:
        return images_from_uint8(images)
    except CodecError as exc:
        raise ScorerError(f"LPIPS {exc}") from None


# ---------------------------------------------------------------------------------------------
# weights


def _lpips_package_weights() -> Path | None:
    """``<site-packages>/lpips/weights/v0.1`` of an installed lpips package, found without importing it."""
    try:
        spec = importlib.util.find_spec("lpips")
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(next(iter(spec.submodule_search_locations))) / "weights" / "v0.1"


def find_lpips_weights(alexnet: str | os.PathLike | None = None,
                       heads: str | os.PathLike | None = None) -> tuple[Path, Path]:
    """Resolve the two weight files, or raise ScorerError naming each file and where it was looked for."""
    hub = hub_checkpoints_dir()
    wanted = []
    for label, explicit, name, extra in [
        ("AlexNet features (torchvision checkpoint)", alexnet, ALEXNET_FILE, []),
        ("LPIPS v0.1 linear heads", heads, HEADS_FILE, [_lpips_package_weights()]),
    ]:
        places = [Path(explicit).expanduser()] if explicit is not None else [
            d / name for d in [hub, *extra] if d is not None
        ]
        found = next((p for p in places if p.is_file()), None)
        wanted.append((label, name, places, found))
    missing = [(label, name, places) for label, name, places, found in wanted if found is None]
    if missing:
        lines = "; ".join(f"{label} {name}: looked for {', '.join(str(p) for p in places)}"
                          for label, name, places in missing)
        raise ScorerError(
            f"LPIPS weights missing: {lines}. Put {ALEXNET_FILE} (torchvision AlexNet) and {HEADS_FILE} "
            f"(from the lpips package, lpips/weights/v0.1/alex.pth) in {hub} (set TORCH_HOME to move it), "
            "or pass their paths (alexnet=..., heads=...). navwm never downloads weights."
        )
    return wanted[0][3], wanted[1][3]  # type: ignore[return-value]


def load_lpips(alexnet: str | os.PathLike | None = None, heads: str | os.PathLike | None = None,
               device: str | torch.device = "cpu") -> LPIPSAlex:
    """Build LPIPSAlex from the torchvision AlexNet checkpoint (``features.*``) and the LPIPS heads."""
    alex_path, heads_path = find_lpips_weights(alexnet, heads)
    net = LPIPSAlex()
    own = net.state_dict()
    feats = take_entries(read_state_dict(alex_path, "AlexNet features", ScorerError),
                         {k: v for k, v in own.items() if k.startswith("features.")}, alex_path,
                         "a torchvision AlexNet checkpoint (features.*)", ScorerError)
    lins = take_entries(read_state_dict(heads_path, "LPIPS heads", ScorerError),
                        {k: v for k, v in own.items() if k.startswith("lin")}, heads_path,
                        "an LPIPS v0.1 AlexNet heads file (lin0.model.1.weight ...)", ScorerError)
    net.load_state_dict({**feats, **lins}, strict=True)
    return net.to(device)


_DEFAULT_NETS: dict[tuple[Path, Path], LPIPSAlex] = {}


def lpips_distance(a: torch.Tensor, b: torch.Tensor, net: LPIPSAlex | None = None) -> torch.Tensor:
    """LPIPS between image batches (N, 3, H, W) in [-1, 1] (or 1 against N) -> (N,), no gradients.

    Without ``net``, the default weights (see ``find_lpips_weights``) load once per process.
    """
    if net is None:
        key = find_lpips_weights()
        if key not in _DEFAULT_NETS:
            _DEFAULT_NETS[key] = load_lpips(*key)
        net = _DEFAULT_NETS[key]
    device = next(net.parameters()).device
    with torch.inference_mode():
        return net(a.to(device), b.to(device))


# ---------------------------------------------------------------------------------------------
# the scorer


class LPIPSScorer(GoalScorer):
    """Image goal: LPIPS between imagined frame(s) and the goal image (options: ``LPIPSScorer.Options``)."""

    scorer_id: ClassVar[str] = "lpips"
    goal_kind: ClassVar[str] = "image"

    @dataclass(frozen=True)
    class Options(ScorerOptions):
        alexnet: str | None = option(None, "torchvision AlexNet checkpoint (none: the torch hub checkpoints dir)")
        heads: str | None = option(None, "LPIPS v0.1 heads alex.pth (none: the hub dir or an installed lpips)")
        frames: str = option("last", "the final imagined frame, or LPIPS averaged over all frames", choices=FRAMES)
        size: int | None = option(None, "resize frames and goal to size x size first (needed below 31 px)",
                                  min=MIN_SIDE)
        batch_size: int = option(256, "frames per network pass", min=1)
        device: str = option("cpu", "torch device")

    def __init__(self, options: ScorerOptions | None = None, **values: Any) -> None:
        o = self.options = self.make_options(options, values)
        self.frames, self.size, self.batch_size = o.frames, o.size, o.batch_size
        self.device = torch.device(o.device)
        self.net = load_lpips(o.alexnet, o.heads, self.device)

    @classmethod
    def for_tests(cls, tmp_path: str | os.PathLike, **options: Any) -> LPIPSScorer:
        """Random stand-in weights written to ``tmp_path`` and loaded through the real loader."""
        from navwm_cli.scoring.lpips_testdata import save_lpips_weights

        alex, lin = save_lpips_weights(Path(tmp_path) / "lpips-weights", seed=0)
        return cls(alexnet=alex, heads=lin, **options)

    def _prepare(self, images: np.ndarray) -> torch.Tensor:
        x = lpips_input(images).to(self.device)  # (B, 3, H, W)
        if self.size is not None and tuple(x.shape[-2:]) != (self.size, self.size):
            x = F.interpolate(x, size=(self.size, self.size), mode="bilinear", align_corners=False, antialias=True)
        return x

    def encode_goal(self, goal: np.ndarray) -> dict[str, Any]:
        self.check_goal(goal)
        x = self._prepare(goal)  # (1, 3, H, W)
        with torch.inference_mode():
            return {"image": x, "features": self.net.embed(x), "hw": tuple(goal.shape[:2])}

    def score(self, imagination: Imagination, goal_state: dict[str, Any]) -> np.ndarray:
        rgb = np.asarray(imagination.rgb)
        if rgb.ndim != 5 or rgb.shape[-1] != 3:
            raise ScorerError(f"scorer 'lpips': imagination.rgb must be (N, L, H, W, 3) uint8, got {rgb.shape}")
        n, length = rgb.shape[:2]
        if self.size is None and tuple(rgb.shape[2:4]) != goal_state["hw"]:
            raise ScorerError(f"scorer 'lpips': imagined frames are {rgb.shape[2]}x{rgb.shape[3]} but the goal is "
                              f"{goal_state['hw'][0]}x{goal_state['hw'][1]}; set `size` to compare them")
        frames = rgb[:, -1] if self.frames == "last" else rgb.reshape(n * length, *rgb.shape[2:])  # (B, H, W, 3)
        costs = []
        with torch.inference_mode():
            for start in range(0, len(frames), self.batch_size):
                fa = self.net.embed(self._prepare(frames[start:start + self.batch_size]))
                costs.append(self.net.distance_embedded(fa, goal_state["features"]))
        c = torch.cat(costs).double().cpu().numpy()  # (B,)
        return c if self.frames == "last" else c.reshape(n, length).mean(axis=1)
