"""``navwm policy train`` and ``navwm evaluate distance``: the goal network (GNM / ViNT shape)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from navwm_cli.cli.options import ConfigOpt, JsonOpt, SetOpt, SplitsOpt
from navwm_cli.cli.render import out, print_json
from navwm_cli.cli.train import BatchOpt, DataOpt, DryOpt, RunOpt, StepsOpt

app = typer.Typer(no_args_is_help=True, help="The goal network: a learned temporal distance and a waypoint policy.")


@app.command("train")
def train(
    data: DataOpt,
    run_dir: RunOpt,
    model: Annotated[Optional[str], typer.Option("--model", help="Goal-network preset: gnm-tiny or gnm-small (policy.name).", show_default=False)] = None,
    steps: StepsOpt = None,
    batch_size: BatchOpt = None,
    splits: SplitsOpt = None,
    dry_run: DryOpt = False,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    json_: JsonOpt = False,
) -> None:
    """Train the goal network on GNM datasets: distance to a goal image, and the next waypoints.

    Samples are drawn as ViNT draws them (the config's policy section); the loop is pretrain's
    (checkpoints, metrics.jsonl, resume: run it again with the same --out). The distance scorer
    (`--scorer distance:checkpoint=RUN`) and `evaluate navigation --method policy=RUN` use it.
    """
    import torch

    from navwm_cli.cli.train import _overrides, show_dry_run, train_with_progress
    from navwm_cli.config import load_config
    from navwm_cli.data.collect import expand_datasets
    from navwm_cli.models import count_parameters
    from navwm_cli.training.policy import PolicyTask

    overrides = _overrides(set_, steps, batch_size, None, splits)
    if model is not None:
        overrides.insert(0, f"policy.name={model}")
    cfg = load_config(config, overrides)
    task = PolicyTask(cfg, expand_datasets(data))
    if dry_run:
        net, batch = task.build_model(), task.batch(0, 0, 1)
        info = {"model": cfg.policy.name, "parameters": count_parameters(net), "frames": len(task.samples.index),
                "metres_per_step": task.samples.unit,
                "batch": {k: list(v.shape) for k, v in batch.items() if isinstance(v, torch.Tensor)}}
        show_dry_run(info, [f"{cfg.policy.name}: {info['parameters']:,} parameters; {info['frames']} current frames; "
                            f"one waypoint step = {info['metres_per_step']:.3f} m"], json_)
        return
    train_with_progress(task, run_dir, cfg, json_)


def distance(
    checkpoint: Annotated[list[str], typer.Option("--checkpoint", help="A goal network (checkpoint, run directory, or shipped:gnm-tiny-apartments), optionally NAME=PATH, or `pixels` (the weight-free control: 8x8-pooled pixel distance); repeatable.")],
    data: DataOpt,
    split: Annotated[str, typer.Option("--split", help="Which split of the datasets: test, train or all.")] = "test",
    splits: SplitsOpt = None,
    pairs: Annotated[int, typer.Option("--pairs", help="Triples drawn (a goal and two earlier frames of its trajectory).")] = 512,
    seed: Annotated[int, typer.Option("--seed", help="Seeds the draw: same seed, same triples.")] = 0,
    json_: JsonOpt = False,
) -> None:
    """How well goal networks rank distances on trajectories: rank correlation, pairwise accuracy.

    Every checkpoint is measured on the same triples of every dataset (docs/metrics.md). The
    control `pixels` ranks them by the weight-free image recipe's pooled-pixel distance.
    """
    from navwm_cli.config import load_config_dict
    from navwm_cli.data.collect import expand_datasets
    from navwm_cli.errors import ConfigError
    from navwm_cli.metrics.distance import distance_quality, pixel_distance
    from navwm_cli.training.policy import GoalSampler
    from navwm_cli.world.policy import GoalNetwork

    if split not in ("test", "train", "all"):
        raise ConfigError(f"--split {split!r}: expected test, train or all")
    roots = expand_datasets(data)
    specs = [spec.partition("=")[::2] if "=" in spec else (spec, spec) for spec in checkpoint]
    nets = {name: GoalNetwork.from_checkpoint(path) for name, path in specs if path != "pixels"}
    first = next(iter(nets.values()), None)  # `pixels` is drawn as the first network draws
    rows = []
    for name, path in specs:
        net = nets[name] if path != "pixels" else first
        cfg = load_config_dict(net.navwm_config if net is not None else {})  # the sampling it was trained with
        cfg.data.splits_dir = None if splits is None else str(splits)  # the datasets' splits, not its training's
        context, waypoints = (net.context, net.model.config.waypoints) if net is not None else (1, 1)
        for root in roots:
            sampler = GoalSampler([root], split, cfg, context, waypoints)
            if path == "pixels":
                q = {**distance_quality(lambda qs, s=sampler: pixel_distance(s, qs), sampler, pairs, seed),
                     "mae": None}  # pixel distances are not steps
            else:
                q = distance_quality(net.model, sampler, pairs, seed)
            rows.append({"checkpoint": name, "dataset": str(root), **q})
    if json_:
        print_json(rows)
        return
    out.print("| checkpoint | dataset | spearman | pair accuracy | MAE (steps) | same-trajectory mean | other-trajectory mean |")
    out.print("|---|---|---|---|---|---|---|")
    for r in rows:
        out.print(f"| {r['checkpoint']} | {Path(r['dataset']).name} | {r['spearman']:.3f} | {r['pair_accuracy']:.3f} | "
                  f"{'-' if r['mae'] is None else format(r['mae'], '.2f')} | {r['positive_mean']:.2f} | {r['negative_mean']:.2f} |")

