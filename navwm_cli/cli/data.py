"""``navwm data check`` and ``navwm data split``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.markup import escape
from rich.table import Table

from navwm_cli.cli.options import JsonOpt
from navwm_cli.cli.render import err, out, print_json

app = typer.Typer(no_args_is_help=True, help="Check and split GNM-format trajectory datasets.")


@app.command("check")
def check(
    dataset: Annotated[Path, typer.Argument(help="Dataset directory (ours or a public GNM one).")],
    splits: Annotated[Optional[Path], typer.Option("--splits", help="Splits directory if not DATASET/splits (GNM's data_splits/<name>).", show_default=False)] = None,
    json_: JsonOpt = False,
) -> None:
    """Validate layout, frames against poses, shapes, finite values, image decoding and splits.

    Every bad trajectory is reported by name and reason; exits 1 when any is bad.
    """
    from navwm_cli.data.check import check_dataset

    report = check_dataset(dataset, splits)
    if json_:
        print_json({"root": report.root, "ok": report.ok, "trajectories": report.trajectories,
                    "frames": report.frames, "bad": report.bad, "problems": report.problems,
                    "warnings": report.warnings})
    else:
        for w in report.warnings:
            err.print(f"[yellow]warning:[/yellow] {escape(w)}")
        if report.bad:
            table = Table("trajectory", "reason", title=f"{len(report.bad)} bad trajectories")
            for name, reasons in report.bad.items():
                table.add_row(name, escape("; ".join(reasons)))
            out.print(table)
        for p in report.problems:
            out.print(f"[red]problem:[/red] {escape(p)}")
        verdict = "[green]ok[/green]" if report.ok else "[red]FAILED[/red]"
        out.print(f"{escape(str(dataset))}: {report.trajectories} trajectories, {report.frames} frames, "
                  f"{len(report.bad)} bad: {verdict}")
    if not report.ok:
        raise typer.Exit(1)


@app.command("split")
def split(
    dataset: Annotated[Path, typer.Argument(help="Dataset directory.")],
    test_fraction: Annotated[float, typer.Option("--test-fraction", help="Share of trajectories in test.")] = 0.1,
    seed: Annotated[int, typer.Option("--seed")] = 0,
) -> None:
    """Write DATASET/splits/{train,test}/traj_names.txt (a name's split depends only on the name and seed)."""
    from navwm_cli.data import format as fmt

    names = fmt.list_trajectories(dataset)
    splits = fmt.assign_splits(names, test_fraction, seed)
    fmt.write_splits(dataset, splits)
    out.print(f"{dataset}: {len(splits['train'])} train, {len(splits['test'])} test")
