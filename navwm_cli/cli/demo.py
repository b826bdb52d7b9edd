"""``navwm demo``: the README's main command on embedded defaults."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from navwm_cli.cli.options import ConfigOpt, SetOpt
from navwm_cli.cli.render import out, progress_bar


def demo(
    out_dir: Annotated[Path, typer.Option("-o", "--out", help="Where the demo writes its results.")] = Path("out/demo"),
    quick: Annotated[bool, typer.Option("--quick", help="A smoke version that runs in well under a minute.")] = False,
    config: ConfigOpt = None,
    set_: SetOpt = None,
) -> None:
    """Collect a small dataset in the default scene, check it, and write its previews.

    (Later stages, training and closed-loop evaluation, join the demo as they land.)
    """
    from navwm_cli.config import load_config
    from navwm_cli.data.check import check_dataset
    from navwm_cli.data.collect import collect as run_collect

    overrides = (["collect.trajectories=4", "collect.max_steps=40"] if quick else []) + list(set_ or [])
    cfg = load_config(config or "cpu-tiny", overrides)
    scene = cfg.collect.scene
    data_dir = out_dir / "data" / scene
    with progress_bar() as bar:
        task = bar.add_task(f"collect {scene}", total=cfg.collect.trajectories)
        [result] = run_collect([scene], data_dir, cfg, progress=lambda s, d, t: bar.update(task, completed=d))
    report = check_dataset(data_dir)
    out.print(f"collected {result['trajectories']} trajectories ({report.frames} frames) of {scene} in {data_dir}")
    out.print(f"data check: {'ok' if report.ok else 'FAILED: ' + str(report.bad)}")
    out.print(f"preview: {data_dir / 'preview.png'}   contact sheet: {data_dir / 'contact_sheet.png'}")
    if not report.ok:
        raise typer.Exit(1)
