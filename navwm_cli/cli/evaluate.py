"""``navwm evaluate``: the paper's two tables, generation quality and closed-loop navigation, and the
learned distance's quality."""

from __future__ import annotations

import typer

from navwm_cli.cli import evaluate_generation, evaluate_navigation, policy

app = typer.Typer(no_args_is_help=True, help="Generation metrics and closed-loop navigation benchmarks.")
app.command("generation")(evaluate_generation.generation)
app.command("navigation")(evaluate_navigation.navigation)
app.command("report")(evaluate_navigation.report)
app.command("tables")(evaluate_navigation.tables)
app.command("distance")(policy.distance)
