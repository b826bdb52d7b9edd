"""Options shared by every command, as ``Annotated`` aliases."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Optional

import typer

from navwm_cli.planning.defaults import PLANNER

ConfigOpt = Annotated[
    Optional[Path],
    typer.Option("-c", "--config", help="YAML config file, or a name from configs/ (cpu-tiny, paper).", show_default=False),
]
SetOpt = Annotated[
    Optional[list[str]],
    typer.Option("--set", help="Override a config value, e.g. --set collect.trajectories=500 (repeatable).", show_default=False),
]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print the result as JSON on stdout.")]
OutOpt = Annotated[Path, typer.Option("-o", "--out", help="Output directory.")]
SeedOpt = Annotated[Optional[int], typer.Option("--seed", help="Random seed (overrides the config's).", show_default=False)]
WorkersOpt = Annotated[Optional[int], typer.Option("-j", "--workers", help="Worker processes (overrides the config's).", show_default=False)]
SplitsOpt = Annotated[
    Optional[Path],
    typer.Option("--splits", help="visualnav-transformer's data_splits folder (DIR/<dataset>/{train,test}/traj_names.txt), "
                 "or one dataset's folder in it, instead of DATASET/splits.", show_default=False),
]

# The planner's options: each None unless given, so the configuration's planning section decides.
SamplesOpt = Annotated[Optional[int], typer.Option("--samples", help=f"CEM candidates per iteration (default: "
                                                   f"planning.samples, {PLANNER.samples}).", show_default=False)]
IterationsOpt = Annotated[Optional[int], typer.Option("--iterations", help=f"CEM iterations per plan step (default: "
                                                      f"planning.iterations, {PLANNER.iterations}).", show_default=False)]
ElitesOpt = Annotated[Optional[int], typer.Option("--elites", help=f"CEM elites (default: min(planning.elites, samples), "
                                                  f"min({PLANNER.elites}, samples)).", show_default=False)]
ExecuteStepsOpt = Annotated[Optional[int], typer.Option("--execute-steps", help="Commands driven per plan step before "
                                                        f"re-planning (default: planning.execute_steps, "
                                                        f"{PLANNER.execute_steps}).", show_default=False)]
OldExecuteOpt = Annotated[Optional[int], typer.Option("--execute", hidden=True)]  # deprecated: --execute-steps
WmMeanOpt = Annotated[Optional[bool], typer.Option("--wm-mean/--wm-sample", help="World models imagine their posterior "
                                                   "mean (one pass) or a sample (default: planning.wm_mean, the mean).",
                                                   show_default=False)]


def load_planning(config: Path | None, set_: list[str] | None) -> Any:
    """The ``planning`` section of ``-c/--config`` with ``--set`` applied (a bad key or value: one ConfigError naming it)."""
    from navwm_cli.config import load_config

    return load_config(config, set_ or []).planning
