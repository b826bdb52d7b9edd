"""``navwm language train`` and ``navwm language evaluate``: the text-image encoder for language goals."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from navwm_cli.cli.options import ConfigOpt, JsonOpt, SetOpt
from navwm_cli.cli.render import err, out, print_json
from navwm_cli.cli.train import BatchOpt, RunOpt, StepsOpt

app = typer.Typer(no_args_is_help=True, help="The text-image encoder for language goals, trained on navwm's renders.")

ScenesOpt = Annotated[str, typer.Option("--scenes", help="Apartments to train on: 10-29, or 3,5,apartment-9.")]


@app.command("train")
def train(
    run_dir: RunOpt,
    scenes: ScenesOpt = "10-29",
    probe_scenes: Annotated[str, typer.Option("--probe-scenes", help="Apartments never trained on, for the "
                                              "probe's retrieval top-1 ('' for none).")] = "5,6",
    per_scene: Annotated[int, typer.Option("--per-scene", help="Rendered frames per apartment.")] = 600,
    world_model: Annotated[Optional[str], typer.Option("--world-model", help="A world model whose imagined frames "
                                                       "join the rendered ones (none: rendered only).")] = "shipped",
    imagined: Annotated[int, typer.Option("--imagined", help="Imagined frames per apartment and kind "
                                          "(posterior mean, one-step sample).")] = 100,
    model: Annotated[str, typer.Option("--model", help="Preset: textimage-tiny (or textimage-micro, for tests).")] = "textimage-tiny",
    steps: StepsOpt = None,
    batch_size: BatchOpt = None,
    seed: Annotated[int, typer.Option("--seed", help="Seeds the views and the batches.")] = 0,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    json_: JsonOpt = False,
) -> None:
    """Train the text-image encoder: frames of the embedded apartments and true sentences about them.

    The views (rendered, and imagined by --world-model) are collected once into OUT/views.npz;
    the loop is pretrain's (checkpoints, metrics.jsonl, resume: run it again with the same --out;
    the train section of the config, e.g. --set train.lr=1e-3). The textimage scorer
    (`--scorer textimage:checkpoint=RUN`) uses it.
    """
    from functools import partial

    from navwm_cli.cli.train import _overrides, train_with_progress
    from navwm_cli.config import load_config
    from navwm_cli.data.collect import parse_scenes
    from navwm_cli.evaluation.language import goal_views, imagined_views, probe
    from navwm_cli.training.textimage import prepare

    cfg = load_config(config, _overrides(set_, steps, batch_size, None))
    names, probes = parse_scenes(scenes), parse_scenes(probe_scenes) if probe_scenes else []
    overlap = sorted(set(names) & set(probes))
    if overlap:
        raise typer.BadParameter(f"--probe-scenes must be apartments not trained on; {', '.join(overlap)} are in --scenes")
    imagine = None
    if world_model and imagined:
        from navwm_cli.planning.models import load_world_model

        imagine = partial(imagined_views, n=imagined, seed=seed, model=load_world_model(world_model))
    with err.status("navwm language: collecting views (once per run)..."):
        check = probe([goal_views(s, seed=seed) for s in probes]) if probes else None
        task = prepare(run_dir, names, probes, per_scene, seed, world_model or None, imagined if world_model else 0,
                       model, cfg.train.batch_size, imagine=imagine, probe=check)
    train_with_progress(task, run_dir, cfg, json_)


@app.command("evaluate")
def evaluate(
    checkpoint: Annotated[str, typer.Option("--checkpoint", help="A text-image encoder (checkpoint, run directory, "
                                            "or shipped:textimage-tiny-apartments).")] = "shipped:textimage-tiny-apartments",
    scenes: ScenesOpt = "5,6",
    world_model: Annotated[Optional[str], typer.Option("--world-model", help="Also score the frames this world "
                                                       "model imagines (mean and sample); none: rendered only.")] = "shipped",
    seed: Annotated[int, typer.Option("--seed")] = 0,
    out_file: Annotated[Optional[Path], typer.Option("--out", help="Write the table as JSON here too.")] = None,
    json_: JsonOpt = False,
) -> None:
    """Instruction -> the right object among an apartment's objects (top-1), on rendered and imagined views.

    Per view source: every object with the training instructions, the (colour, class) pairs no
    training sentence names, and paraphrases in words never trained on; chance is 1 / objects.
    """
    import json

    from navwm_cli.data.collect import parse_scenes
    from navwm_cli.evaluation.language import goal_views, retrieval_table
    from navwm_cli.world.textimage import TextImageEncoder

    encoder = TextImageEncoder.from_checkpoint(checkpoint)
    model = None
    if world_model:
        from navwm_cli.planning.models import load_world_model

        model = load_world_model(world_model)
    with err.status("navwm language: rendering goal views..."):
        views = [goal_views(s, model, seed=seed) for s in parse_scenes(scenes)]
    table = {"checkpoint": checkpoint, "world_model": world_model, **retrieval_table(encoder, views, seed)}
    if out_file is not None:
        out_file.parent.mkdir(parents=True, exist_ok=True)
        out_file.write_text(json.dumps(table, indent=1))
    if json_:
        print_json(table)
        return
    out.print(f"{table['objects']} objects in {', '.join(table['scenes'])}; chance top-1 {table['chance']:.2f}")
    out.print("| views | all | held-out pairs | paraphrases |\n|---|---|---|---|")
    for source, row in table["sources"].items():
        cells = [f"{row[k]['top1']:.2f} ({row[k]['right']}/{row[k]['asked']})" for k in ("all", "held_out_pairs", "paraphrase")]
        out.print(f"| {source} | " + " | ".join(cells) + " |")
