"""``navwm export``: a slim checkpoint, or a TorchScript / ONNX graph, for inference and shipping."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from navwm_cli.cli.options import ConfigOpt, JsonOpt, SetOpt, load_planning
from navwm_cli.cli.render import out, print_json


def export(
    checkpoint: Annotated[str, typer.Option("--checkpoint", help="shipped[:NAME], a run or checkpoint directory, a "
                                            "file in one, or policy=SPEC (a goal network).")],
    out_dir: Annotated[Path, typer.Option("-o", "--out", help="Directory to write.")],
    fmt: Annotated[str, typer.Option("--format", help="safetensors (weights, the default), torchscript or onnx "
                                     "(a float32 graph of the network, dynamic batch, checked against eager).")] = "safetensors",
    full_precision: Annotated[bool, typer.Option("--fp32", help="safetensors: keep float32 weights (default: "
                                                 "float16). Graphs are always float32.")] = False,
    force: Annotated[bool, typer.Option("--force", help="Write into a non-empty --out: replaces only navwm's own "
                                        "files there (the weights or graph, config.json, MODEL_CARD.md), keeps the rest.")] = False,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    json_: JsonOpt = False,
) -> None:
    """Write the EMA weights (or a graph of the network) and the config that built them, without optimiser state.

    config.json records the checkpoint it came from (exported_from) as given here, never this machine's absolute path."""
    from navwm_cli.checkpoint import EXPORT_FILES, export_checkpoint, load_checkpoint
    from navwm_cli.planning.registry import ModelSpecError, checkpoint_dir, parse_model
    from navwm_cli.world.graph import FORMATS, GraphError, export_graph

    load_planning(config, set_)  # checked like every command's; an export reads only its flags
    spec = parse_model(checkpoint)
    if spec.kind not in ("world-model", "policy"):
        raise ModelSpecError(f"--checkpoint {spec}: export writes a checkpoint's weights; give shipped[:NAME], a run "
                             "or checkpoint directory, or policy=SPEC")
    checkpoint_dir(spec)  # an unknown spec: one error naming the forms
    checkpoint = spec.checkpoint or checkpoint

    if fmt not in FORMATS:
        raise GraphError(f"--format {fmt!r}: expected one of {', '.join(FORMATS)}")
    if fmt != "safetensors":
        info = export_graph(checkpoint, out_dir, fmt, force=force)
        if json_:
            print_json(info)
        else:
            out.print(f"exported step {info['step']} as {fmt} to {info['out']}/{info['file']} "
                      f"({info['bytes'] / 1e6:.1f} MB); parity with eager PyTorch: max |difference| "
                      f"{info['parity_max_abs_diff']:.2g} (tolerance {info['parity_tolerance']:g})")
        return
    path = export_checkpoint(checkpoint, out_dir, half=not full_precision, force=force)
    size = sum((path / name).stat().st_size for name in EXPORT_FILES)
    info = {"out": str(path), "format": fmt, "bytes": size, "step": load_checkpoint(path).step}
    if json_:
        print_json(info)
    else:
        out.print(f"exported step {info['step']} to {path} ({size / 1e6:.1f} MB)")
