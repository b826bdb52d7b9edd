"""The navigation report: ``report.md`` (the paper's Table 2 shape, then per scene), ``report.json``
and one top-down plot per episode, from the merged records of one or more evaluations."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from navwm_cli.evaluation.records import load_records
from navwm_cli.metrics.navigation import summarize
from navwm_cli.sim.tasks import TASKS


def summary_table(records: list[dict[str, Any]]) -> dict[str, dict[str, dict[str, float]]]:
    """{method: {task: summary}} and {method: {scene/task: summary}} merged under keys ``task`` and
    ``scene/task`` (see :func:`~navwm_cli.metrics.navigation.summarize`)."""
    groups: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for r in records:
        by = groups.setdefault(r["method"], {})
        by.setdefault(r["task"], []).append(r)
        by.setdefault(f"{r['scene']}/{r['task']}", []).append(r)
    return {m: {k: summarize(v) for k, v in sorted(by.items())} for m, by in groups.items()}


def _method_order(records: list[dict[str, Any]]) -> list[str]:
    return list(dict.fromkeys(r["method"] for r in records))


def report_markdown(records: list[dict[str, Any]]) -> str:
    """The paper's Table 2 shape (rows methods; per task SR, SPL, s / plan step), then per scene."""
    table = summary_table(records)
    methods = _method_order(records)
    tasks = [t for t in TASKS if any(r["task"] == t for r in records)]
    head = "| method | " + " | ".join(f"{t} SR | {t} SPL | {t} s/step" for t in tasks) + " |"
    lines = ["# Closed-loop navigation", "", head, "|---|" + "---|" * (3 * len(tasks))]
    for m in methods:
        cells = []
        for t in tasks:
            s = table[m].get(t)
            cells += ["-", "-", "-"] if s is None else [f"{s['success_rate']:.2f}", f"{s['spl']:.2f}",
                                                        f"{s['seconds_per_plan']:.2f}"]
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    n = {t: len({r["episode_id"] for r in records if r["task"] == t}) for t in tasks}
    lines += ["", "Episodes per task: " + ", ".join(f"{t} {n[t]}" for t in tasks)
              + ". SR = success rate, SPL = success weighted by path length (Habitat), "
              "s/step = mean wall time of one plan step.", "", "## Per scene", "",
              "| scene | task | method | episodes | SR | SPL | collisions | path m | steps |", "|---|---|---|---|---|---|---|---|---|"]
    keys = sorted({k for m in methods for k in table[m] if "/" in k})
    for k in keys:
        scene, task = k.split("/")
        for m in methods:
            s = table[m].get(k)
            if s is not None:
                lines.append(f"| {scene} | {task} | {m} | {int(s['episodes'])} | {s['success_rate']:.2f} | "
                             f"{s['spl']:.2f} | {s['collisions']:.1f} | {s['path_length']:.2f} | {s['steps']:.1f} |")
    return "\n".join(lines) + "\n"


def build_report(out_dir: str | Path, plots: bool = True, sources: list[str | Path] | None = None) -> dict[str, Any]:
    """Merge ``out_dir``'s records (or those of every directory in ``sources``, e.g. one evaluation
    per scene) and write report.md, report.json and plots/<episode>.png into ``out_dir``."""
    out_dir = Path(out_dir)
    records: list[dict[str, Any]] = []
    for source in sources or [out_dir]:
        records += load_records(Path(source))
    out_dir.mkdir(parents=True, exist_ok=True)
    report = {"methods": _method_order(records), "summary": summary_table(records), "episodes": len(records)}
    (out_dir / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    (out_dir / "report.md").write_text(report_markdown(records))
    if plots:
        _plot_episodes(out_dir / "plots", records, report["methods"])
    return report


def _plot_episodes(plot_dir: Path, records: list[dict[str, Any]], methods: list[str]) -> None:
    """One top-down picture per episode: every method's path in its own colour, start and goal."""
    from PIL import Image, ImageDraw

    from navwm_cli.errors import SimError
    from navwm_cli.sim.scene import generate_apartment, parse_scene_name
    from navwm_cli.sim.topdown import TRAJECTORY_COLOURS, render_topdown

    plot_dir.mkdir(parents=True, exist_ok=True)
    colour = {m: TRAJECTORY_COLOURS[i % len(TRAJECTORY_COLOURS)] for i, m in enumerate(methods)}
    by_episode: dict[str, list[dict[str, Any]]] = {}
    for r in records:
        by_episode.setdefault(r["episode_id"], []).append(r)
    for episode_id, rs in by_episode.items():
        try:
            spec = generate_apartment(parse_scene_name(rs[0]["scene"]))
        except SimError:  # a plugin's scene: no floor plan to draw on
            continue
        rs = sorted(rs, key=lambda r: methods.index(r["method"]))
        trajectories = [np.asarray(r["trajectory"]) for r in rs]
        img = render_topdown(spec, trajectories, poses=[trajectories[0][0]], goals=[rs[0]["goal_pose"]],
                             colours=[colour[r["method"]] for r in rs], labels=False)
        picture = Image.fromarray(img)
        draw = ImageDraw.Draw(picture)
        for k, r in enumerate(rs):
            mark = "ok" if r["success"] else "x"
            draw.text((4, 4 + 12 * k), f"{r['method']} {mark} SPL {r['spl']:.2f}", fill=colour[r["method"]])
        picture.save(plot_dir / f"{episode_id}.png")
