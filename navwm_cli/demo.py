"""The demo pipeline of ``navwm demo``, stage by stage, without printing (the CLI renders it).

Stages: (1) :func:`collect_scene`: expert trajectories in the default scene, checked; (2)
:func:`finetune_shipped`: the shipped world model fine-tuned on them; (3) :func:`evaluation`:
image-, point- and language-goal episodes for the fine-tuned model, its blind control, the warp
model, the oracle, the shipped goal-network policy (image goals) and the no-model baseline, run by
``evaluation.navigation.run_navigation``; (4) the report (``evaluation.report.build_report``).
Each stage resumes where an interrupted demo left it. Like the CLI, this module sits on top of
training and evaluation and may use both.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

#: (full, --quick) sizes of each stage.
SIZES = {
    "trajectories": (40, 4), "collect_steps": (None, 40), "finetune_steps": (150, 2), "episodes": (4, 1),
    "samples": (None, 8), "iterations": (None, 2), "max_steps": (None, 8), "gifs": (1, 0),  # None: planning's
}
#: The goal network that proposes a path to every planner row (image goals) and drives the ``policy`` row.
GOAL_NETWORK = "shipped:gnm-tiny-apartments"
#: The rows of stage 3; ``wm-ft`` is the fine-tuned model. Every planner plans as the default image-goal planner
#: does, with the goal network's proposal among its candidates (its ``follow`` term), so the controls stay paired.
METHODS = ("wm-ft+policy={run}+policy={net}", "blind=blind:{run}+policy={net}", "warp+policy={net}",
           "oracle+policy={net}", "policy={net}", "baseline")


@dataclass
class Demo:
    """Where the demo writes, at which size, with which configuration."""

    out_dir: Path
    cfg: Any  # the collection / robot configuration (``config.load_config``)
    size: dict[str, Any]  # one column of SIZES

    @classmethod
    def make(cls, out_dir: Path, quick: bool, config: str | None, overrides: list[str]) -> Demo:
        from navwm_cli.config import load_config

        size = {k: v[1 if quick else 0] for k, v in SIZES.items()}
        sets = [f"collect.trajectories={size['trajectories']}"]
        if size["collect_steps"]:
            sets.append(f"collect.max_steps={size['collect_steps']}")
        return cls(Path(out_dir), load_config(config or "cpu-tiny", sets + list(overrides)), size)

    @property
    def scene(self) -> str:
        return self.cfg.collect.scene

    @property
    def data_dir(self) -> Path:
        return self.out_dir / "data" / self.scene

    @property
    def run_dir(self) -> Path:
        return self.out_dir / "finetune"

    @property
    def nav_dir(self) -> Path:
        return self.out_dir / "navigation"


def collect_scene(demo: Demo, progress: Callable[[str, int, int], None] | None = None) -> tuple[dict[str, Any], Any]:
    """Collect the scene's expert trajectories; returns the collection result and the data check."""
    from navwm_cli.data.check import check_dataset
    from navwm_cli.data.collect import collect

    [result] = collect([demo.scene], demo.data_dir, demo.cfg, progress=progress)
    return result, check_dataset(demo.data_dir)


def finetune_shipped(demo: Demo, progress: Callable[[int, int, dict[str, float]], None] | None = None) -> Path:
    """Fine-tune the shipped world model on the collected scene; returns its run directory."""
    from navwm_cli.training.loop import train
    from navwm_cli.training.world import WorldModelTask, finetune_setup

    steps = demo.size["finetune_steps"]
    ft_cfg, init = finetune_setup("shipped", None, None, [
        f"train.steps={steps}", "train.batch_size=8", "train.warmup=10",
        f"train.ckpt_every={max(1, steps // 3)}", "objective.loss_space=data"])
    train(WorldModelTask(ft_cfg, [demo.data_dir]), demo.run_dir, ft_cfg.train, init_weights=init, progress=progress)
    return demo.run_dir


def evaluation(demo: Demo) -> Any:
    """The closed-loop evaluation of stage 3 (a ``NavigationEval``): every method of ``METHODS`` and the
    configuration's planning section (by default CEM 16 x 2, 4 elites, posterior means, the weight-free
    image and text recipes, ``point``); ``--quick`` shrinks the search to its own size."""
    from navwm_cli.evaluation.navigation import NavigationEval, parse_method
    from navwm_cli.planning.defaults import cem_config
    from navwm_cli.planning.mpc import MPCConfig

    size, planning = demo.size, demo.cfg.planning
    return NavigationEval(
        methods=[parse_method(m.format(run=demo.run_dir, net=GOAL_NETWORK)) for m in METHODS], tasks=["image", "point", "language"],
        scenes=[demo.scene], episodes=size["episodes"], seed=1000, init=planning.init,
        scorers={"image": planning.image_scorer, "point": planning.point_scorer, "language": planning.text_scorer},
        wm_mean=planning.wm_mean, gifs=size["gifs"],
        cem=cem_config(planning, samples=size["samples"], iterations=size["iterations"]),
        mpc=MPCConfig(execute_steps=planning.execute_steps, max_steps=size["max_steps"] or planning.max_steps),
        max_distance=3.0,
        image_size=demo.cfg.robot.image_size)


def episode_count(nav: Any) -> int:
    """How many episodes ``nav`` runs (a method that cannot do a task skips it)."""
    return sum(m.can_do(task) for m in nav.methods for task in nav.tasks) * nav.episodes
