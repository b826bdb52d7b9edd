"""``navwm demo``: the README's main command, every stage on the embedded defaults."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from navwm_cli.cli.options import ConfigOpt, SetOpt
from navwm_cli.cli.render import out, progress_bar

#: (full, --quick) sizes of each stage.
SIZES = {
    "trajectories": (40, 4), "collect_steps": (None, 40), "finetune_steps": (150, 2), "episodes": (4, 1),
    "samples": (32, 8), "iterations": (3, 2), "max_steps": (48, 8), "gifs": (1, 0),
}


def demo(
    out_dir: Annotated[Path, typer.Option("-o", "--out", help="Where the demo writes its results.")] = Path("out/demo"),
    quick: Annotated[bool, typer.Option("--quick", help="A smoke version of every stage (about a minute).")] = False,
    config: ConfigOpt = None,
    set_: SetOpt = None,
) -> None:
    """Collect a scene, fine-tune the shipped world model on it, and evaluate closed-loop navigation.

    Stages: (1) collect expert trajectories in the default scene (apartment-7) and check them;
    (2) fine-tune the shipped pre-trained world model on them; (3) image-goal and point-goal
    episodes for the fine-tuned world model, its blind control (every candidate imagined
    standing still), the weight-free warp model, the oracle, the shipped goal network driving alone
    (image goals) and the no-model baseline; (4) the
    table and report. Each stage resumes if the demo is interrupted and run again.
    """
    from navwm_cli.cli.evaluate_navigation import report_table
    from navwm_cli.config import load_config
    from navwm_cli.data.check import check_dataset
    from navwm_cli.data.collect import collect as run_collect
    from navwm_cli.evaluation.navigation import NavigationEval, build_report, parse_method, run_navigation
    from navwm_cli.planning.cem import CEMConfig
    from navwm_cli.planning.command import WEIGHT_FREE_IMAGE_SCORER
    from navwm_cli.planning.mpc import MPCConfig
    from navwm_cli.training.loop import train
    from navwm_cli.training.world import WorldModelTask, finetune_setup

    size = {k: v[1 if quick else 0] for k, v in SIZES.items()}
    overrides = [f"collect.trajectories={size['trajectories']}"]
    if size["collect_steps"]:
        overrides.append(f"collect.max_steps={size['collect_steps']}")
    cfg = load_config(config or "cpu-tiny", overrides + list(set_ or []))
    scene = cfg.collect.scene
    data_dir = out_dir / "data" / scene

    out.print(f"[bold]1/4[/bold] collect {cfg.collect.trajectories} expert trajectories in {scene}")
    with progress_bar() as bar:
        task = bar.add_task(f"collect {scene}", total=cfg.collect.trajectories)
        [result] = run_collect([scene], data_dir, cfg, progress=lambda s, d, t: bar.update(task, completed=d))
    report = check_dataset(data_dir)
    out.print(f"    {result['trajectories']} trajectories ({report.frames} frames) in {data_dir}; "
              f"data check: {'ok' if report.ok else 'FAILED: ' + str(report.bad)}")
    if not report.ok:
        raise typer.Exit(1)

    run_dir = out_dir / "finetune"
    out.print(f"[bold]2/4[/bold] fine-tune the shipped world model on {scene} ({size['finetune_steps']} steps)")
    ft_cfg, init = finetune_setup("shipped", None, None, [
        f"train.steps={size['finetune_steps']}", "train.batch_size=8", "train.warmup=10",
        f"train.ckpt_every={max(1, size['finetune_steps'] // 3)}", "objective.loss_space=data"])
    with progress_bar(info=True) as bar:
        tid = bar.add_task("fine-tune", total=ft_cfg.train.steps, info="")

        def on_step(step: int, total: int, logs: dict[str, float]) -> None:
            bar.update(tid, completed=step, info=f"loss {logs['loss']:.4f}" if logs else "")

        train(WorldModelTask(ft_cfg, [data_dir]), run_dir, ft_cfg.train, init_weights=init, progress=on_step)

    nav_dir = out_dir / "navigation"
    methods = [parse_method(f"finetuned={run_dir}"), parse_method(f"blind={run_dir}"), parse_method("warp"),
               parse_method("oracle"), parse_method("policy=shipped:gnm-tiny-apartments"), parse_method("baseline")]
    nav = NavigationEval(
        methods=methods, tasks=["image", "point"], scenes=[scene], episodes=size["episodes"], seed=1000,
        scorers={"image": str(WEIGHT_FREE_IMAGE_SCORER), "point": "point"}, wm_mean=True, gifs=size["gifs"],
        cem=CEMConfig(samples=size["samples"], elites=min(5, size["samples"]), iterations=size["iterations"]),
        mpc=MPCConfig(execute_steps=4, max_steps=size["max_steps"]), max_distance=3.0,
        image_size=cfg.robot.image_size)
    total = sum(m.can_do(task) for m in methods for task in nav.tasks) * size["episodes"]
    out.print(f"[bold]3/4[/bold] closed-loop navigation: {total} episodes (image and point goals; "
              "world model, its blind control, warp, oracle, the shipped goal-network policy on image goals, "
              "no-model baseline)")
    with progress_bar(info=True) as bar:
        tid = bar.add_task("episodes", total=total, info="")

        def on_episode(record: dict, done: int, total: int) -> None:
            mark = "ok" if record["success"] else "fail"
            bar.update(tid, completed=done, info=f"{record['method']} {record['task']} {mark}")

        run_navigation(nav, nav_dir, progress=on_episode)
    out.print("[bold]4/4[/bold] report")
    out.print(report_table(build_report(nav_dir)))
    out.print(f"report: {nav_dir / 'report.md'}   plots: {nav_dir / 'plots'}   gifs: {nav_dir / 'gifs'}")
    out.print(f"data: {data_dir} (preview.png, contact_sheet.png)   world model: {run_dir}")
