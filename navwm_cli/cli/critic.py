"""``navwm critic collect | check | train | evaluate``: the goal-progress critic, the planner's learned judge."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from navwm_cli.cli.options import ConfigOpt, JsonOpt, SetOpt
from navwm_cli.cli.render import out, print_json, progress_bar

app = typer.Typer(no_args_is_help=True, help="The goal-progress critic: a learned judge of imagined futures.")

ShardOpt = Annotated[Optional[str], typer.Option("--shard", help="Write only shard i/n of the state files.", show_default=False)]
ScenesOpt = Annotated[Optional[str], typer.Option("--scenes", help="Apartments to collect in: 10-29, or 3,5,apartment-9 (critic.scenes).", show_default=False)]


@app.command("collect")
def collect(
    out_dir: Annotated[Path, typer.Option("-o", "--out", help="Critic data directory (one folder per scene); resumed if it exists.")],
    scenes: ScenesOpt = None,
    states: Annotated[Optional[int], typer.Option("--states", help="Start states per scene (critic.states).", show_default=False)] = None,
    shard: ShardOpt = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    json_: JsonOpt = False,
) -> None:
    """Sample candidates as the CEM does, imagine them with every judged model, drive them in the
    simulator and label goals of every kind with the geodesic distance from each true end.

    Killed and run again, it keeps every finished file and writes the rest.
    """
    from navwm_cli.config import load_config
    from navwm_cli.evaluation.records import parse_shard
    from navwm_cli.planning.critic_data import check_critic_data, collect_critic_data

    overrides = list(set_ or [])
    if scenes is not None:
        overrides.append(f"critic.scenes=\"{scenes}\"")  # a string, even when it reads as a number
    if states is not None:
        overrides.append(f"critic.states={states}")
    cfg = load_config(config, overrides)
    part = parse_shard(shard)
    with progress_bar() as bar:
        task = bar.add_task("critic data", total=None)
        result = collect_critic_data(cfg, out_dir, part, progress=lambda done, total: bar.update(task, completed=done,
                                                                                                  total=total))
    if part == (0, 1):
        result["check"] = check_critic_data(out_dir)
    if json_:
        print_json(result)
        return
    out.print(f"{result['files']} state files for {result['scenes']} scenes in {out_dir} ({result['written']} written now)")


@app.command("check")
def check(data: Annotated[Path, typer.Argument(help="A directory of navwm critic collect.")], json_: JsonOpt = False) -> None:
    """Read every state file back and check its shapes and labels (exit 1 naming the first bad file)."""
    from navwm_cli.data.critic import check_critic_data

    result = check_critic_data(data)
    if json_:
        print_json(result)
        return
    out.print(f"{data}: {result['states']} start states in {result['files']} files, "
              f"{result['candidates']} candidates each, imagined by {', '.join(result['imaginers'] or [])}: OK")


@app.command("train")
def train(
    data: Annotated[list[Path], typer.Option("--data", help="A directory of navwm critic collect (repeatable).")],
    run_dir: Annotated[Path, typer.Option("-o", "--out", help="Run directory (checkpoints, metrics.jsonl); resumed if it has checkpoints.")],
    probe: Annotated[Optional[list[Path]], typer.Option("--probe", help="Critic data of other apartments, ranked every train.probe_every steps (repeatable).", show_default=False)] = None,
    steps: Annotated[Optional[int], typer.Option("--steps", help="Total optimiser steps (train.steps).", show_default=False)] = None,
    batch_size: Annotated[Optional[int], typer.Option("--batch-size", help="Start states per step (train.batch_size).", show_default=False)] = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    json_: JsonOpt = False,
) -> None:
    """Train the critic: the geodesic distance from each candidate's true end to the goal, and contacts.

    The loop is pretrain's (checkpoints, metrics.jsonl, resume: run it again with the same --out).
    The critic scorer (`--scorer critic:checkpoint=RUN`) plans with it.
    """
    from navwm_cli.cli.train import _overrides, train_with_progress
    from navwm_cli.config import load_config
    from navwm_cli.training.critic import CriticTask

    cfg = load_config(config, _overrides(set_, steps, batch_size, None, None))
    task = CriticTask(cfg, list(data), probe_dirs=list(probe or []))
    train_with_progress(task, run_dir, cfg, json_)


@app.command("evaluate")
def evaluate(
    data: Annotated[list[Path], typer.Option("--data", help="Critic data of apartments the critic never trained on (repeatable).")],
    critic: Annotated[Optional[list[str]], typer.Option("--critic", help="A critic checkpoint, NAME=PATH or PATH (repeatable; default the shipped shipped:critic-apartments).", show_default=False)] = None,
    out_dir: Annotated[Optional[Path], typer.Option("-o", "--out", help="Write critic-eval.json here.", show_default=False)] = None,
    json_: JsonOpt = False,
) -> None:
    """How well each judge orders the imagined candidates of a state for a goal: the critic beside the
    weight-free recipes, the goal network's distance head and two controls (straight line, random).

    Per goal kind and per imagining model: the within-state rank correlation with the true geodesic
    distance from each candidate's end, the metres lost by taking the judge's cheapest candidate, and
    the share within 0.25 m of the best (docs/metrics.md); the critic's contact AUC.
    """
    import json

    from navwm_cli.config import RobotSection
    from navwm_cli.evaluation.critic import evaluate_judges, recipe_judges
    from navwm_cli.world.critic import SHIPPED_CRITIC

    specs = dict(s.partition("=")[::2] if "=" in s else (Path(s).name or s, s) for s in (critic or [SHIPPED_CRITIC]))
    specs = {("critic" if name == SHIPPED_CRITIC else name): path for name, path in specs.items()}
    with progress_bar() as bar:
        task = bar.add_task("judging", total=None)
        result = evaluate_judges(list(data), recipe_judges(specs), RobotSection(),
                                 progress=lambda done, total: bar.update(task, completed=done, total=total))
    from navwm_cli.checkpoint import dataset_label

    result["data"] = [dataset_label(d) for d in data]  # no absolute path of this machine in a file that may ship
    result["critics"] = specs
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "critic-eval.json").write_text(json.dumps(result, indent=2) + "\n")
    if json_:
        print_json(result)
        return
    out.print(f"{result['states']} start states of {len(data)} data directories; every figure within one state and "
              "goal; [95 % interval] resampling whole start states")
    out.print("| judge | goal | imagined by | spearman | regret (m) | top-1 | agrees with the true frames | groups |")
    out.print("|---|---|---|---|---|---|---|---|")
    for r in [*result["pooled"], *result["rows"]]:
        agree = f"{r['true_agreement']:.3f}" if "true_agreement" in r else "-"
        out.print(f"| {r['judge']} | {r['kind']} | {r['imaginer']} | {r['spearman']:.3f} "
                  f"[{r.get('spearman_lo', float('nan')):.2f}, {r.get('spearman_hi', float('nan')):.2f}] | "
                  f"{r['regret']:.3f} [{r.get('regret_lo', float('nan')):.2f}, {r.get('regret_hi', float('nan')):.2f}] | "
                  f"{r['top1']:.2f} | {agree} | {r['groups']} |")
    for r in result["contact_auc"]:
        out.print(f"contact AUC of {r['judge']} on {r['imaginer']}: {r['auc']:.3f}")


@app.command("views")
def views(
    out_dir: Annotated[Path, typer.Option("-o", "--out", help="The critic data directory the views go into (OUT/views/SCENE.npz).")],
    scenes: ScenesOpt = None,
    count: Annotated[int, typer.Option("-n", "--views", help="Located views per scene.")] = 3000,
    shard: ShardOpt = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    json_: JsonOpt = False,
) -> None:
    """Render (observation, goal view, the goal's true pose) triples: what the critic learns to locate
    image goals from, beside its states. Rendering only; resumable per scene."""
    from navwm_cli.config import load_config
    from navwm_cli.evaluation.records import parse_shard
    from navwm_cli.planning.critic_data import collect_views

    overrides = list(set_ or [])
    if scenes is not None:
        overrides.append(f"critic.scenes=\"{scenes}\"")
    cfg = load_config(config, overrides)
    with progress_bar() as bar:
        task = bar.add_task("views", total=None)
        result = collect_views(cfg, out_dir, count, parse_shard(shard),
                               progress=lambda done, total: bar.update(task, completed=done, total=total))
    if json_:
        print_json(result)
        return
    out.print(f"{result['views']} located views for each of {result['scenes']} scenes in {out_dir}/views "
              f"({result['written']} written now)")
