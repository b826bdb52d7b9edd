"""``navwm demo``: the README's main command, every stage on the embedded defaults."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from navwm_cli.cli.options import ConfigOpt, SetOpt
from navwm_cli.cli.render import out, progress_bar


def demo(
    out_dir: Annotated[Path, typer.Option("-o", "--out", help="Where the demo writes its results.")] = Path("out/demo"),
    quick: Annotated[bool, typer.Option("--quick", help="A smoke version of every stage (about a minute).")] = False,
    config: ConfigOpt = None,
    set_: SetOpt = None,
) -> None:
    """Collect a scene, fine-tune the shipped world model on it, and evaluate closed-loop navigation.

    Stages: (1) collect expert trajectories in the default scene (apartment-7) and check them;
    (2) fine-tune the shipped pre-trained world model on them; (3) image-, point- and language-goal
    episodes for the fine-tuned world model, its blind control (every candidate imagined
    standing still), the weight-free warp model, the oracle, the shipped goal network driving alone
    (image goals) and the no-model baseline; (4) the
    table and report. Each stage resumes if the demo is interrupted and run again.
    """
    from navwm_cli.cli.evaluate_navigation import report_table
    from navwm_cli.demo import Demo, collect_scene, episode_count, evaluation, finetune_shipped
    from navwm_cli.evaluation.navigation import run_navigation
    from navwm_cli.evaluation.report import build_report

    d = Demo.make(out_dir, quick, config, list(set_ or []))
    out.print(f"[bold]1/4[/bold] collect {d.cfg.collect.trajectories} expert trajectories in {d.scene}")
    with progress_bar() as bar:
        task = bar.add_task(f"collect {d.scene}", total=d.cfg.collect.trajectories)
        result, report = collect_scene(d, progress=lambda s, done, t: bar.update(task, completed=done))
    out.print(f"    {result['trajectories']} trajectories ({report.frames} frames) in {d.data_dir}; "
              f"data check: {'ok' if report.ok else 'FAILED: ' + str(report.bad)}")
    if not report.ok:
        raise typer.Exit(1)

    out.print(f"[bold]2/4[/bold] fine-tune the shipped world model on {d.scene} ({d.size['finetune_steps']} steps)")
    with progress_bar(info=True) as bar:
        tid = bar.add_task("fine-tune", total=d.size["finetune_steps"], info="")
        finetune_shipped(d, progress=lambda step, total, logs: bar.update(
            tid, completed=step, info=f"loss {logs['loss']:.4f}" if logs else ""))

    nav = evaluation(d)
    total = episode_count(nav)
    out.print(f"[bold]3/4[/bold] closed-loop navigation: {total} episodes (image, point and language goals; "
              "wm-ft: the fine-tuned world model, its blind control, warp, oracle, each with the goal network's "
              "proposal; the shipped goal-network policy on image goals, no-model baseline)")
    with progress_bar(info=True) as bar:
        tid = bar.add_task("episodes", total=total, info="")
        run_navigation(nav, d.nav_dir, progress=lambda record, done, total: bar.update(
            tid, completed=done, info=f"{record['method']} {record['task']} {'ok' if record['success'] else 'fail'}"))
    out.print("[bold]4/4[/bold] report")
    out.print(report_table(build_report(d.nav_dir)))
    out.print(f"{nav.episodes} episode(s) a cell tell these methods apart little; the README has 50 a cell.")
    out.print(f"report: {d.nav_dir / 'report.md'}   plots: {d.nav_dir / 'plots'}   gifs: {d.nav_dir / 'gifs'}")
    out.print(f"data: {d.data_dir} (preview.png, contact_sheet.png)   world model: {d.run_dir}")
