"""``navwm data check``, ``split``, ``export-config`` and ``nwm-eval``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.markup import escape
from rich.table import Table

from navwm_cli.cli.options import JsonOpt, SplitsOpt
from navwm_cli.cli.render import err, out, print_json

app = typer.Typer(no_args_is_help=True, help="Check and split GNM-format trajectory datasets; hand them to "
                  "visualnav-transformer and NWM.")


@app.command("check")
def check(
    dataset: Annotated[Path, typer.Argument(help="Dataset directory (ours or a public GNM one).")],
    splits: SplitsOpt = None,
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
    test_fraction: Annotated[float, typer.Option("--test-fraction", help="Share of new trajectories in test.")] = 0.1,
    seed: Annotated[int, typer.Option("--seed")] = 0,
    splits: Annotated[Optional[Path], typer.Option("--splits", help="Write visualnav-transformer's layout: DIR/<name>/{train,test}/traj_names.txt (their data_splits folder).", show_default=False)] = None,
    name: Annotated[Optional[str], typer.Option("--name", help="The dataset's name under --splits (default: its folder's name).", show_default=False)] = None,
    fresh: Annotated[bool, typer.Option("--fresh", help="Draw every trajectory's split anew (moves trajectories between train and test).")] = False,
) -> None:
    """Write the train/test split: DATASET/splits/{train,test}/traj_names.txt, or under --splits.

    A trajectory already in a split stays there (the target's split files, else DATASET/splits);
    a new one goes to test when the hash of its name and --seed falls under --test-fraction.
    """
    from navwm_cli.data import format as fmt
    from navwm_cli.data.interop import stale_caches
    from navwm_cli.errors import ConfigError

    if not 0.0 <= test_fraction < 1.0:
        raise ConfigError(f"--test-fraction {test_fraction}: expected a fraction in [0, 1)")
    if name is not None and splits is None:
        raise ConfigError("--name names the dataset under --splits; give --splits DIR too")
    names = fmt.list_trajectories(dataset)
    folder = fmt.splits_dir(dataset) if splits is None else splits / (name or fmt.dataset_name(dataset))
    before = fmt.read_splits(folder)
    kept = {} if fresh else before or fmt.read_splits(fmt.splits_dir(dataset))
    result = fmt.assign_splits(names, test_fraction, seed, kept)
    fmt.write_splits(dataset, result, folder)
    old = {n for listed in kept.values() for n in listed} & set(names)
    out.print(f"{escape(str(folder))}: {len(result['train'])} train, {len(result['test'])} test "
              f"({len(old)} kept where they were, {len(names) - len(old)} new)")
    stale = stale_caches(folder)
    if stale and result != {split: before.get(split, []) for split in fmt.SPLITS}:
        err.print(f"[yellow]warning:[/yellow] {len(stale)} visualnav-transformer cache(s) in the split folder predate "
                  f"this split and would hide the changes, e.g. {escape(str(stale[0]))}; remove them: "
                  + escape(" ".join(f"rm -r {p}" for p in stale)))


@app.command("export-config")
def export_config(
    dataset: Annotated[Path, typer.Argument(help="Dataset directory.")],
    splits: SplitsOpt = None,
    name: Annotated[Optional[str], typer.Option("--name", help="Dataset name in their configs (default: the folder's name).", show_default=False)] = None,
    data_config: Annotated[Optional[Path], typer.Option("--data-config", help="Append the entry to this data_config.yaml (theirs; comments kept).", show_default=False)] = None,
    json_: JsonOpt = False,
) -> None:
    """Print the config entries visualnav-transformer (GNM, ViNT, NoMaD) and NWM need to train on DATASET.

    Their data_config.yaml entry (metric_waypoint_spacing), and the `datasets:` entries of their
    training configs (and NWM's eval_config.yaml), with this dataset's folder and split folders.
    """
    import yaml

    from navwm_cli.data.interop import add_to_data_config
    from navwm_cli.data.interop import export_config as entries

    found = entries(dataset, name, splits)
    added = add_to_data_config(data_config, found["data_config"]) if data_config is not None else None
    if json_:
        print_json({**found, "data_config_file": None if data_config is None else str(data_config), "added": added})
        return
    where = {"data_config": "visualnav-transformer train/vint_train/data/data_config.yaml and NWM config/data_config.yaml",
             "vint_datasets": "under `datasets:` in visualnav-transformer train/config/{gnm,vint,nomad}.yaml",
             "nwm_datasets": "under `datasets:` in NWM config/nwm_cdit_xl.yaml",
             "nwm_eval_datasets": "under `eval_datasets:` in NWM config/eval_config.yaml"}
    for key, entry in found.items():
        out.print(escape(f"# {where[key]}"))
        out.print(escape(yaml.safe_dump(entry, sort_keys=False)))
    if data_config is not None:
        err.print(f"{escape(str(data_config))}: " + ("entry added" if added else "already lists it; unchanged"))


@app.command("nwm-eval")
def nwm_eval(
    dataset: Annotated[Path, typer.Argument(help="Dataset directory.")],
    splits: SplitsOpt = None,
    len_traj_pred: Annotated[int, typer.Option("--len-traj-pred", help="Frames predicted per entry (NWM's eval_len_traj_pred).")] = 64,
    context_size: Annotated[int, typer.Option("--context-size", help="Context frames (NWM's eval_context_size).")] = 4,
    seed: Annotated[int, typer.Option("--seed", help="Seeds which entries are drawn.")] = 0,
    json_: JsonOpt = False,
) -> None:
    """Write NWM's evaluation files for the test split: rollout_traj_names.txt, time.pkl, rollout.pkl, navigation_eval.pkl.

    They go into the test split folder, where NWM's isolated_nwm_infer.py and planning_eval.py
    read them (data_splits/<name>/test/ relative to its working directory).
    """
    from navwm_cli.data.interop import NwmEvalSettings, write_nwm_eval

    written = write_nwm_eval(dataset, splits, NwmEvalSettings(context_size=context_size, len_traj_pred=len_traj_pred),
                             seed)
    if json_:
        print_json(written)
        return
    counts = ", ".join(f"{k} {v}" for k, v in written.items() if k != "folder")
    out.print(f"{escape(written['folder'])}: {counts}")
