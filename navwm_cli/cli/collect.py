"""``navwm collect``: expert trajectories in simulated scenes."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from navwm_cli.cli.options import ConfigOpt, JsonOpt, SeedOpt, SetOpt, WorkersOpt
from navwm_cli.cli.render import out, print_json, progress_bar


def collect(
    out_dir: Annotated[Path, typer.Option("-o", "--out", help="Dataset directory (one per scene under it with --scenes).")],
    scene: Annotated[Optional[str], typer.Option("--scene", help="Scene name, e.g. apartment-7.", show_default=False)] = None,
    scenes: Annotated[Optional[str], typer.Option("--scenes", help="Several scenes: 0-99, or 3,5,apartment-9.", show_default=False)] = None,
    trajectories: Annotated[Optional[int], typer.Option("-n", "--trajectories", help="Trajectories per scene.", show_default=False)] = None,
    workers: WorkersOpt = None,
    seed: SeedOpt = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    json_: JsonOpt = False,
) -> None:
    """Drive the noisy expert through scenes and write GNM-format datasets, a contact sheet and a preview.

    Killed and run again, it keeps finished trajectories and collects the rest.
    """
    from navwm_cli.config import load_config
    from navwm_cli.data.collect import collect as run_collect
    from navwm_cli.data.collect import parse_scenes
    from navwm_cli.plugins import env_factory

    overrides = list(set_ or [])
    if trajectories is not None:
        overrides.append(f"collect.trajectories={trajectories}")
    if workers is not None:
        overrides.append(f"collect.workers={workers}")
    if seed is not None:
        overrides.append(f"collect.seed={seed}")
    cfg = load_config(config, overrides)
    if scene and scenes:
        raise typer.BadParameter("give --scene or --scenes, not both")
    names = parse_scenes(scenes) if scenes else [scene or cfg.collect.scene]
    for name in names:
        env_factory(name)  # unknown scenes fail before the progress bar starts
    with progress_bar() as bar:
        tasks = {s: bar.add_task(s, total=cfg.collect.trajectories) for s in names}
        results = run_collect(names, out_dir, cfg, progress=lambda s, done, total: bar.update(tasks[s], completed=done))
    if json_:
        print_json(results)
        return
    for r in results:
        out.print(f"{r['scene']}: {r['trajectories']} trajectories in {r['out']} "
                  f"(preview.png, contact_sheet.png; {r['metric_waypoint_spacing']:.3f} m between frames)")
