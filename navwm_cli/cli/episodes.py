"""``navwm episodes``: seeded goal-task episode lists."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from navwm_cli.cli.options import ConfigOpt, JsonOpt, SetOpt
from navwm_cli.cli.render import out, print_json


def episodes(
    out_dir: Annotated[Path, typer.Option("-o", "--out", help="Directory for episodes.jsonl and goal images.")],
    scene: Annotated[str, typer.Option("--scene", help="Scene name.")] = "apartment-7",
    task: Annotated[str, typer.Option("--task", help="image | point | language.")] = "image",
    n: Annotated[int, typer.Option("-n", "--episodes", help="Number of episodes.")] = 20,
    seed: Annotated[int, typer.Option("--seed", help="Episode-list seed.")] = 0,
    min_distance: Annotated[float, typer.Option("--min-distance", help="Shortest geodesic start-goal distance, m.")] = 1.0,
    max_distance: Annotated[float, typer.Option("--max-distance", help="Longest geodesic start-goal distance, m.")] = 8.0,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    json_: JsonOpt = False,
) -> None:
    """Write a reproducible episode list (start, goal pose, goal image, goal point, instruction) as JSON lines."""
    from dataclasses import asdict

    from navwm_cli.config import load_config
    from navwm_cli.errors import ConfigError
    from navwm_cli.plugins import make_env
    from navwm_cli.sim.tasks import make_episodes, render_goal_images, save_episodes

    if task not in ("image", "point", "language"):
        raise ConfigError(f"--task {task!r}: expected image, point or language")
    cfg = load_config(config, set_ or [])
    env = make_env(scene, **asdict(cfg.robot))
    try:
        eps = make_episodes(env.spec, task, n, seed, min_geodesic=min_distance, max_geodesic=max_distance)
        out_dir.mkdir(parents=True, exist_ok=True)
        save_episodes(out_dir / "episodes.jsonl", eps)
        if task == "image":
            render_goal_images(env, eps, out_dir / "goals")
    finally:
        env.close()
    if json_:
        print_json([asdict(e) for e in eps])
        return
    for e in eps:
        out.print(f"{e.episode_id}: {e.geodesic_distance:.2f} m  {e.instruction}")
    out.print(f"{len(eps)} {task} episodes in {out_dir / 'episodes.jsonl'}")
