"""``navwm export``: a slim checkpoint for inference and shipping."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from navwm_cli.cli.options import JsonOpt
from navwm_cli.cli.render import out, print_json


def export(
    checkpoint: Annotated[Path, typer.Option("--checkpoint", help="A checkpoint or run directory.")],
    out_dir: Annotated[Path, typer.Option("-o", "--out", help="Directory to write.")],
    full_precision: Annotated[bool, typer.Option("--fp32", help="Keep float32 weights (default: float16).")] = False,
    force: Annotated[bool, typer.Option("--force", help="Write into a non-empty --out: replaces only model.safetensors and config.json, keeps the rest.")] = False,
    json_: JsonOpt = False,
) -> None:
    """Write the EMA weights and the config that built them, without optimiser state."""
    from navwm_cli.checkpoint import EXPORT_FILES, export_checkpoint, load_checkpoint

    path = export_checkpoint(checkpoint, out_dir, half=not full_precision, force=force)
    size = sum((path / name).stat().st_size for name in EXPORT_FILES)
    info = {"out": str(path), "bytes": size, "step": load_checkpoint(path).step}
    if json_:
        print_json(info)
    else:
        out.print(f"exported step {info['step']} to {path} ({size / 1e6:.1f} MB)")
