"""Options shared by every command, as ``Annotated`` aliases."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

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
