"""``navwm evaluate navigation`` and ``navwm evaluate report``: the closed-loop table."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer
from rich import box
from rich.table import Table

from navwm_cli.cli.options import (
    ConfigOpt,
    ElitesOpt,
    ExecuteStepsOpt,
    IterationsOpt,
    JsonOpt,
    OldExecuteOpt,
    OutOpt,
    SamplesOpt,
    SetOpt,
    WmMeanOpt,
    load_planning,
)
from navwm_cli.cli.render import out, print_json, progress_bar
from navwm_cli.planning.defaults import PLANNER, cem_config

# Settings a protocol fixes: with --protocol, giving any of them is an error, not silently ignored.
PROTOCOL_FIXED = ("init", "seed", "image_scorer", "point_scorer", "text_scorer", "samples", "elites",
                  "iterations", "execute_steps", "max_steps", "min_distance", "max_distance", "topomap_distance",
                  "wm_steps", "wm_mean", "old_planner", "old_language_scorer", "old_execute")


def navigation(
    ctx: typer.Context,
    method: Annotated[list[str], typer.Option("--method", help="oracle, baseline, warp (RGB-D reprojection, no weights), copy, a model spec (shipped[:NAME], a run or exported directory, a checkpoint file) as SPEC or NAME=SPEC, its blind control as blind=PATH or NAME=blind:PATH, or a goal network of `navwm policy train` driving alone as policy=PATH or NAME=policy:PATH (image goals); any CEM row may end in ,init=anchor or ,init=random, its own initialisation, and in ,cem=SAMPLESxITERATIONS[:ELITES], its own search, e.g. wm-32x3=shipped,cem=32x3:5 (ablation rows beside the protocol's); a world model ending in +policy=PATH plans with that goal network's proposal among its candidates (image goals), e.g. wm+policy=shipped+policy=shipped:gnm-tiny-apartments (repeatable).")],
    out_dir: OutOpt = Path("out/navigation"),
    task: Annotated[list[str], typer.Option("--task", help="image, point or language (repeatable).")] = ["image", "point"],  # noqa: B006
    scenes: Annotated[list[str], typer.Option("--scenes", help="Evaluation scenes, e.g. apartment-7 (repeatable).")] = ["apartment-7"],  # noqa: B006
    episodes: Annotated[int, typer.Option("--episodes", help="Episodes per scene and task.")] = 10,
    init: Annotated[Optional[str], typer.Option("--init", help=f"CEM initialisation: anchor or random (default: planning.init, {PLANNER.init}).", show_default=False)] = None,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the episode lists.")] = 0,
    image_scorer: Annotated[Optional[str], typer.Option("--image-scorer", help="Image-goal scorer spec: ID, ID:key=value,..., or a weighted sum such as 'latent-l2:pool=8 + 0.4*clearance' (navwm plugins lists the options; default: planning.image_scorer, the weight-free recipe).", show_default=False)] = None,
    point_scorer: Annotated[Optional[str], typer.Option("--point-scorer", help="Point-goal scorer spec (as --image-scorer; default: planning.point_scorer, point:felt=true).", show_default=False)] = None,
    text_scorer: Annotated[Optional[str], typer.Option("--text-scorer", help="Language-goal scorer spec (as --image-scorer; default: planning.text_scorer, the weight-free textimage recipe).", show_default=False)] = None,
    samples: SamplesOpt = None,
    elites: ElitesOpt = None,
    iterations: IterationsOpt = None,
    execute_steps: ExecuteStepsOpt = None,
    max_steps: Annotated[Optional[int], typer.Option("--max-steps", help=f"Step budget per episode, 4 steps = 1 s (default: planning.max_steps, {PLANNER.max_steps}).", show_default=False)] = None,
    min_distance: Annotated[float, typer.Option("--min-distance", help="Shortest geodesic start-goal distance, m.")] = 1.0,
    max_distance: Annotated[float, typer.Option("--max-distance", help="Longest geodesic start-goal distance, m.")] = 4.0,
    topomap_distance: Annotated[float, typer.Option("--topomap-distance", help="Image routes longer than this (m) use a topological memory.")] = 2.5,
    wm_steps: Annotated[int, typer.Option("--wm-steps", help="Shortcut sampling steps of world-model methods.")] = 1,
    wm_mean: WmMeanOpt = None,
    gifs: Annotated[int, typer.Option("--gifs", help="Episodes per method and task recorded as GIFs.")] = 2,
    protocol: Annotated[Optional[str], typer.Option("--protocol", help="Run a named benchmark protocol (apartments-v1): its scenes, tasks, tiers, episodes, seed and planner; --task, --tier, --scenes and --episodes then pick a slice of it (on validation --episodes may also go past the protocol's count: more of the same lists).", show_default=False)] = None,
    split: Annotated[str, typer.Option("--split", help="The protocol's split: validation (tune here) or test (report here).")] = "validation",
    tier: Annotated[Optional[list[str]], typer.Option("--tier", help="With --protocol: easy or hard (repeatable; default all).", show_default=False)] = None,
    shard: Annotated[Optional[str], typer.Option("--shard", help="Run only shard i/n of the episodes (default: torchrun's RANK/WORLD_SIZE, else all).", show_default=False)] = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    json_: JsonOpt = False,
    old_planner: Annotated[Optional[str], typer.Option("--planner", hidden=True)] = None,  # deprecated: --init
    old_language_scorer: Annotated[Optional[str], typer.Option("--language-scorer", hidden=True)] = None,  # --text-scorer
    old_execute: OldExecuteOpt = None,  # deprecated: --execute-steps
) -> None:
    """Closed-loop episodes for every method on the same seeded episodes; one JSON line each, resumable.

    A rerun skips finished episodes. Unsharded, the report (report.md, report.json, plots/) is
    written at the end; sharded, run [bold]navwm evaluate report OUT[/bold] once all shards finish.
    """
    from navwm_cli.errors import ConfigError
    from navwm_cli.evaluation.navigation import NavigationEval, parse_method, run_navigation
    from navwm_cli.evaluation.records import parse_shard
    from navwm_cli.evaluation.report import build_report
    from navwm_cli.planning.mpc import MPCConfig

    planning = load_planning(config, set_)
    if protocol is not None:
        if planning != PLANNER:
            raise ConfigError(f"the configuration's planning section differs from the defaults; --protocol {protocol} "
                              "fixes the planner: drop those settings, or run without --protocol")
        cfg = _protocol_eval(ctx, protocol, split, [parse_method(m) for m in method], tier)
    else:
        if tier or getattr(ctx.get_parameter_source("split"), "name", "") == "COMMANDLINE":
            raise ConfigError(f"--{'tier' if tier else 'split'} needs --protocol (tiers and splits are a protocol's)")
        init = init or old_planner or planning.init
        execute_steps = execute_steps or old_execute
        cfg = NavigationEval(
            methods=[parse_method(m) for m in method], tasks=list(task), scenes=list(scenes), episodes=episodes,
            seed=seed, init=init, scorers={"image": image_scorer or planning.image_scorer,
                                           "point": point_scorer or planning.point_scorer,
                                           "language": text_scorer or old_language_scorer or planning.text_scorer},
            cem=cem_config(planning, samples, iterations, elites, init=init),
            mpc=MPCConfig(execute_steps=planning.execute_steps if execute_steps is None else execute_steps,
                          max_steps=planning.max_steps if max_steps is None else max_steps),
            min_distance=min_distance, max_distance=max_distance, topomap_distance=topomap_distance,
            wm_steps=wm_steps, wm_mean=planning.wm_mean if wm_mean is None else wm_mean, gifs=gifs)
    part = parse_shard(shard)
    with progress_bar(info=True) as bar:
        tid = bar.add_task("episodes", total=None, info="")

        def progress(record: dict, done: int, total: int) -> None:
            mark = "ok" if record["success"] else "fail"
            bar.update(tid, completed=done, total=total,
                       info=f"{record['method']} {record['episode_id']} {mark} SPL {record['spl']:.2f}")

        run_navigation(cfg, out_dir, part, progress=progress)
    if part[1] > 1:
        if json_:
            print_json({"records": str(out_dir), "shard": list(part)})
        else:
            out.print(f"shard {part[0]}/{part[1]} done; when every shard is, run: navwm evaluate report {out_dir}")
        return
    show_report(build_report(out_dir), out_dir, json_)


def _protocol_eval(ctx: typer.Context, name: str, split: str, methods: list, tiers: list[str] | None):
    """The evaluation of protocol ``name`` on ``split``, sliced by whichever of --task, --scenes and
    --episodes were given; any setting the protocol fixes that was given is an error naming it."""
    from navwm_cli.errors import ConfigError
    from navwm_cli.evaluation.protocol import get_protocol

    given = {k for k in ctx.params if getattr(ctx.get_parameter_source(k), "name", "") == "COMMANDLINE"}
    spelled = {"old_planner": "planner", "old_language_scorer": "language-scorer", "old_execute": "execute"}
    fixed = [f"--{spelled.get(k, k.replace('_', '-'))}" for k in PROTOCOL_FIXED if k in given]
    if fixed:
        raise ConfigError(f"{', '.join(fixed)}: fixed by --protocol {name}; drop it, or run without --protocol")
    p = ctx.params
    return get_protocol(name).evaluation(
        split, methods, tasks=p["task"] if "task" in given else None, tiers=tiers,
        scenes=p["scenes"] if "scenes" in given else None, episodes=p["episodes"] if "episodes" in given else None,
        gifs=p["gifs"] if "gifs" in given else 0)


def report_table(result: dict) -> Table:
    """The report's Table 2 for the terminal: a row per method and cell (task, or task-tier), with
    SR and SPL and their 95% intervals and seconds per plan step; narrow enough that a six-method,
    three-task table fits 80 columns whole (no name or interval cut)."""
    from navwm_cli.sim.tasks import TASKS

    summary = result["summary"]
    cells = list(dict.fromkeys(k for by in summary.values() for k in by if "/" not in k))
    cells.sort(key=lambda c: TASKS.index(c.split("-")[0]) if c.split("-")[0] in TASKS else len(TASKS))  # the headline's
    title = "closed-loop navigation" + (f" ({', '.join(result['protocol'])})" if result.get("protocol") else "")
    table = Table(title=title, box=box.SIMPLE_HEAD, pad_edge=False, caption="n = episodes")
    for col in ("cell", "method", "n", "SR [95%]", "SPL [95%]", "s/step"):
        table.add_column(col, justify="left" if col in ("cell", "method") else "right", no_wrap=True)
    for c in cells:
        for m in result["methods"]:
            s = summary[m].get(c)
            if s is not None:
                table.add_row(c, m, str(int(s["episodes"])),
                              f"{s['success_rate']:.2f} [{s['sr_interval'][0]:.2f}, {s['sr_interval'][1]:.2f}]",
                              f"{s['spl']:.2f} [{s['spl_interval'][0]:.2f}, {s['spl_interval'][1]:.2f}]",
                              f"{s['seconds_per_plan']:.2f}")
    return table


def paired_rich_table(result: dict) -> Table:
    """Every method against the reference, per cell: wins / losses, SR difference [95%], McNemar p."""
    table = Table(title=f"paired against {result['reference']}")
    for col in ("cell", "method", "episodes", "wins / losses", "SR diff [95%]", "McNemar p"):
        table.add_column(col, justify="left" if col in ("cell", "method") else "right")
    for m, by in result["paired"].items():
        for c, p in by.items():
            lo, hi = p["sr_difference_interval"]
            table.add_row(c, m, str(p["episodes"]), f"{p['wins']} / {p['losses']}",
                          f"{p['sr_difference']:+.2f} [{lo:+.2f}, {hi:+.2f}]", f"{p['p_value']:.2g}")
    return table


def show_report(result: dict, out_dir: Path, json_: bool) -> None:
    """The report as JSON, or its table on the terminal."""
    if json_:
        print_json(result)
    else:
        out.print(report_table(result))
        if result.get("paired"):
            out.print(paired_rich_table(result))
        out.print(f"report: {out_dir / 'report.md'}  plots: {out_dir / 'plots'}")


def report(dirs: Annotated[list[Path], typer.Argument(help="Evaluation output directories (all shards' records in each) or records files (.jsonl, .jsonl.gz, e.g. benchmarks/results/*).")],
           out_dir: Annotated[Optional[Path], typer.Option("-o", "--out", help="Where the merged report goes (default: the only directory given).", show_default=False)] = None,
           plots: Annotated[bool, typer.Option("--plots/--no-plots", help="Write a top-down plot per episode.")] = True,
           reference: Annotated[Optional[str], typer.Option("--reference", help="The method every other is paired against (default: the first world-model row).", show_default=False)] = None,
           save_records: Annotated[Optional[Path], typer.Option("--save-records", help="Also write the merged records, gzip-compressed and sorted, to this .jsonl.gz (to ship under benchmarks/results/).", show_default=False)] = None,
           json_: JsonOpt = False) -> None:
    """Merge every records*.jsonl in DIRS (all shards; several evaluations, e.g. one per scene; or
    records files named directly) and write report.md, report.json and plots/: SR and SPL with 95%
    intervals, and every method paired against --reference (wins, losses, exact McNemar p)."""
    from navwm_cli.errors import ConfigError
    from navwm_cli.evaluation.report import build_report

    if out_dir is None:
        if len(dirs) > 1 or dirs[0].is_file():
            what = f"{len(dirs)} sources given" if len(dirs) > 1 else f"{dirs[0]} is a records file"
            raise ConfigError(f"{what}: say where the report goes with --out")
        out_dir = dirs[0]
    result = build_report(out_dir, plots=plots, sources=list(dirs), reference=reference)
    if save_records is not None:
        from navwm_cli.evaluation.records import load_records, write_compressed
        from navwm_cli.evaluation.report import shippable

        if not save_records.name.endswith(".jsonl.gz"):
            raise ConfigError(f"--save-records {save_records}: name it FILE.jsonl.gz")
        write_compressed(shippable([r for d in dirs for r in load_records(d)]), save_records)
    show_report(result, out_dir, json_)


def tables(docs: Annotated[list[Path], typer.Argument(help="Markdown files with generated tables (<!-- navwm-table: RECORDS KIND --> ... <!-- /navwm-table -->).")],
           check: Annotated[bool, typer.Option("--check", help="Change nothing; exit 1 naming every table that differs from its records.")] = False) -> None:
    """Rewrite every generated table in DOCS from the records file it names (benchmarks/results/)."""
    from navwm_cli.errors import DataError
    from navwm_cli.evaluation.tables import regenerate

    stale = []
    for doc in docs:
        if not doc.is_file():
            raise DataError(f"{doc}: no such document")
        text, changed = regenerate(doc)
        stale += [f"{doc}: {label}" for label in changed]
        if changed and not check:
            doc.write_text(text, encoding="utf-8")
    if check and stale:
        raise DataError("tables differ from their records: " + "; ".join(stale)
                        + " (run navwm evaluate tables without --check)")
    out.print(f"{'stale' if check and stale else 'rewritten' if stale else 'up to date'}: "
              + (", ".join(stale) if stale else ", ".join(str(d) for d in docs)))
