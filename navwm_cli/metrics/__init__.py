"""Metrics: of generation (PSNR, SSIM, LPIPS, DreamSim per frame; FID of frame sets; FVD of clip sets) and navigation.

- ``image``: PSNR, SSIM (torchmetrics), LPIPS (the built-in pure-torch LPIPS-AlexNet);
- ``inception`` + ``fid``: pytorch-fid's Inception-v3 in pure torch, its 2048-d pool features
  and the Fréchet distance;
- ``i3d`` + ``fvd``: piergiaj/pytorch-i3d's InceptionI3d in pure torch and the FVD protocol;
- ``dreamsim``: an adapter for the ``dreamsim`` package, used only when it is installed;
- ``navigation``: success, SPL and the per-method summary of closed-loop episodes.

Generation weights load from local files only (see ``docs/metrics.md``); a missing file raises
``MetricError`` naming the file and every place it was looked for. Importing this package
imports neither torch nor any network.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from navwm_cli.errors import NavwmError


class MetricError(NavwmError):
    """A metric cannot run: its weights are missing or unreadable, or its inputs are wrong."""


GENERATION_METRICS = ("psnr", "ssim", "lpips", "dreamsim", "fid", "fvd")  # in table order
HIGHER_IS_BETTER = {"psnr": True, "ssim": True, "lpips": False, "dreamsim": False, "fid": False, "fvd": False}


def find_weight_file(what: str, filename: str, explicit: str | os.PathLike | None, option: str,
                     source: str, extra_dirs: tuple[Path, ...] = ()) -> Path:
    """``explicit`` if given, else ``<torch hub dir>/checkpoints/<filename>`` (then ``extra_dirs``).

    Raises MetricError naming the file, every place looked in, where to get it and how to pass it.
    """
    from navwm_cli.hub import hub_checkpoints_dir

    hub = hub_checkpoints_dir()
    places = [Path(explicit).expanduser()] if explicit is not None else [d / filename for d in (hub, *extra_dirs)]
    found = next((p for p in places if p.is_file()), None)
    if found is None:
        raise MetricError(
            f"{what} weights missing: looked for {', '.join(str(p) for p in places)}. Put {filename} ({source}) "
            f"in {hub} (set TORCH_HOME to move it) or pass {option} PATH. navwm never downloads weights."
        )
    return found


def load_state_dict_into(net: Any, path: Path, what: str, layout: str) -> None:
    """Load every parameter and buffer of ``net`` (except ``num_batches_tracked``) from the file at ``path``.

    Extra entries in the file (a classifier the metric does not use) are ignored; a missing entry
    or a wrong shape is a MetricError naming the file and the key.
    """
    from navwm_cli.hub import read_state_dict, take_entries

    want = {k: v for k, v in net.state_dict().items() if not k.endswith("num_batches_tracked")}
    net.load_state_dict(take_entries(read_state_dict(path, what, MetricError), want, path, layout, MetricError),
                        strict=False)


__all__ = ["GENERATION_METRICS", "HIGHER_IS_BETTER", "MetricError", "find_weight_file", "load_state_dict_into"]
