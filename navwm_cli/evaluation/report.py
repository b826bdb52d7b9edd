"""The navigation report: ``report.md`` (the paper's Table 2 shape with 95% intervals, the paired
comparison of every method with a reference, then per scene), ``report.json`` and one top-down plot
per episode, from the merged records of one or more evaluations.

Statistics (:mod:`navwm_cli.metrics.stats`): SR carries its Wilson 95% interval, SPL a seeded
percentile-bootstrap 95% interval (2000 resamples). Against the reference method (``reference``,
by default the first world-model row), every method is paired episode by episode over the
episodes both ran (same task, tier, scene, seed and episode): wins (it succeeded, the reference
did not), losses, the SR difference with Newcombe's paired 95% interval, and the exact two-sided
McNemar p-value of wins against losses.

A table cell is a task, or ``task-tier`` for records of a protocol (``point-hard``), split by route
(``image-easy long`` / ``image-easy direct``) after :func:`with_routes`; the tables are
built by :func:`summary_markdown` and :func:`paired_markdown`, which the docs' generated tables
also use (:mod:`navwm_cli.evaluation.tables`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from navwm_cli.errors import ConfigError, DataError
from navwm_cli.evaluation.records import load_records
from navwm_cli.metrics.navigation import summarize
from navwm_cli.metrics.stats import bootstrap_mean_interval, mcnemar_exact, paired_difference_interval, wilson_interval
from navwm_cli.sim.tasks import TASKS
from navwm_cli.sim.tiers import TIERS

ROUTES = ("long", "direct")  # with_routes: through the topological memory, or not


def cell_of(record: dict[str, Any]) -> str:
    """The table column a record belongs to: its task, or ``task-tier`` when it ran a protocol tier, and
    its ``route`` after a space when :func:`with_routes` set one (``image-easy long``)."""
    cell = f"{record['task']}-{record['tier']}" if record.get("tier") else record["task"]
    return f"{cell} {record['route']}" if record.get("route") else cell


def with_routes(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """``records`` split into cells by route: ``long`` where the episode ran through the topological
    memory (its ``topomap``), else ``direct``; records without ``topomap`` are left as they are."""
    return [{**r, "route": ROUTES[0] if r["topomap"] else ROUTES[1]} if "topomap" in r else r for r in records]


def _cells(records: list[dict[str, Any]]) -> list[str]:
    """The cells present, in task order, then tier order (easy before hard), then route (long first)."""
    cells = {cell_of(r): (TASKS.index(r["task"]), TIERS.index(r["tier"]) if r.get("tier") in TIERS else -1,
                          ROUTES.index(r["route"]) if r.get("route") in ROUTES else -1)
             for r in records}
    return sorted(cells, key=cells.__getitem__)


def summarize_with_intervals(records: list[dict[str, Any]]) -> dict[str, Any]:
    """:func:`~navwm_cli.metrics.navigation.summarize` plus ``sr_interval`` (Wilson 95%) and
    ``spl_interval`` (percentile bootstrap 95%)."""
    s: dict[str, Any] = summarize(records)
    s["sr_interval"] = list(wilson_interval(sum(bool(r["success"]) for r in records), len(records)))
    s["spl_interval"] = list(bootstrap_mean_interval([float(r["spl"]) for r in records]))
    return s


def summary_table(records: list[dict[str, Any]]) -> dict[str, dict[str, dict[str, Any]]]:
    """{method: {cell: summary, scene/cell: summary}} (see :func:`summarize_with_intervals`)."""
    groups: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for r in records:
        by = groups.setdefault(r["method"], {})
        by.setdefault(cell_of(r), []).append(r)
        by.setdefault(f"{r['scene']}/{cell_of(r)}", []).append(r)
    return {m: {k: summarize_with_intervals(v) for k, v in sorted(by.items())} for m, by in groups.items()}


def _method_order(records: list[dict[str, Any]]) -> list[str]:
    return list(dict.fromkeys(r["method"] for r in records))


def default_reference(records: list[dict[str, Any]]) -> str:
    """The row every other is paired against: the first world-model method, else the first method."""
    return next((r["method"] for r in records if r.get("kind") == "world-model"), records[0]["method"])


def _pair_key(r: dict[str, Any]) -> tuple[Any, ...]:
    return cell_of(r), r["scene"], r.get("seed"), r["episode_id"]


def paired_table(records: list[dict[str, Any]], reference: str) -> dict[str, dict[str, dict[str, Any]]]:
    """{method: {cell: paired comparison with ``reference``}} over the episodes both ran.

    Each comparison: ``episodes`` (paired), ``wins`` (the method succeeded and the reference did not),
    ``losses``, ``both``, ``neither``, ``sr_difference`` (method minus reference) with its Newcombe
    95% ``sr_difference_interval``, and ``p_value``, exact two-sided McNemar.
    """
    ref = {_pair_key(r): bool(r["success"]) for r in records if r["method"] == reference}
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for method in _method_order(records):
        if method == reference:
            continue
        counts: dict[str, list[int]] = {}
        for r in records:
            key = _pair_key(r)
            if r["method"] != method or key not in ref:
                continue
            c = counts.setdefault(key[0], [0, 0, 0, 0])  # both, wins, losses, neither
            c[{(True, True): 0, (True, False): 1, (False, True): 2, (False, False): 3}[(bool(r["success"]), ref[key])]] += 1
        out[method] = {}
        for cell in _cells(records):
            if cell not in counts:
                continue
            both, wins, losses, neither = counts[cell]
            n = both + wins + losses + neither
            out[method][cell] = {"episodes": n, "wins": wins, "losses": losses, "both": both, "neither": neither,
                                 "sr_difference": (wins - losses) / n,
                                 "sr_difference_interval": list(paired_difference_interval(both, wins, losses, neither)),
                                 "p_value": mcnemar_exact(wins, losses)}
    return out


def _interval(value: float, interval: list[float]) -> str:
    return f"{value:.2f} [{interval[0]:.2f}, {interval[1]:.2f}]"


def summary_markdown(records: list[dict[str, Any]]) -> str:
    """The paper's Table 2 shape: rows methods; per cell SR [95%], SPL [95%], s / plan step, episodes."""
    table, cells = summary_table(records), _cells(records)
    head = "| method | " + " | ".join(f"{c} SR | {c} SPL | {c} s/step" for c in cells) + " |"
    lines = [head, "|---|" + "---|" * (3 * len(cells))]
    for m in _method_order(records):
        row = []
        for c in cells:
            s = table[m].get(c)
            row += ["-", "-", "-"] if s is None else [_interval(s["success_rate"], s["sr_interval"]),
                                                      _interval(s["spl"], s["spl_interval"]),
                                                      f"{s['seconds_per_plan']:.2f}"]
        lines.append(f"| {m} | " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def headline_markdown(records: list[dict[str, Any]], methods: list[str] | None = None) -> str:
    """Rows ``methods`` (default: every method, in order of appearance), one column per cell: SR [95%]
    and, in the header, the episodes of the cell; a method that did not run a cell gets '-'."""
    table, cells = summary_table(records), _cells(records)
    methods = methods or _method_order(records)
    missing = [m for m in methods if m not in table]
    if missing:
        raise DataError(f"headline: no records of method(s) {', '.join(missing)}; the records have "
                        f"{', '.join(_method_order(records))}")
    counts = {c: max(sum(1 for r in records if r["method"] == m and cell_of(r) == c) for m in methods) for c in cells}
    lines = ["| method | " + " | ".join(f"{c} ({counts[c]})" for c in cells) + " |", "|---|" + "---|" * len(cells)]
    for m in methods:
        row = ["-" if (s := table[m].get(c)) is None else _interval(s["success_rate"], s["sr_interval"]) for c in cells]
        lines.append(f"| {m} | " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def paired_markdown(records: list[dict[str, Any]], reference: str) -> str:
    """Every method against ``reference``, per cell: paired episodes, wins / losses, SR difference [95%], p."""
    lines = [f"| cell | method | episodes | wins / losses vs {reference} | SR difference [95%] | McNemar p |",
             "|---|---|---|---|---|---|"]
    paired = paired_table(records, reference)
    for c in _cells(records):
        for m, by in paired.items():
            p = by.get(c)
            if p is not None:
                lines.append(f"| {c} | {m} | {p['episodes']} | {p['wins']} / {p['losses']} | "
                             f"{p['sr_difference']:+.2f} [{p['sr_difference_interval'][0]:+.2f}, "
                             f"{p['sr_difference_interval'][1]:+.2f}] | {p['p_value']:.2g} |")
    return "\n".join(lines) + "\n"


def _runs(records: list[dict[str, Any]]) -> list[str]:
    """The protocol runs the records come from (``apartments-v1 test``), or [] for ad-hoc evaluations."""
    return list(dict.fromkeys(f"{r['protocol']} {r.get('split')}" for r in records if r.get("protocol")))


def check_one_run(records: list[dict[str, Any]]) -> None:
    """Refuse records of several protocol versions or splits (or of a protocol and ad hoc) in one table."""
    runs = _runs(records)
    ad_hoc = any(not r.get("protocol") for r in records)
    if len(runs) + ad_hoc > 1:
        raise DataError("the records mix " + ", ".join(runs + ["ad-hoc evaluations"] * ad_hoc)
                        + ": report each protocol version and split on its own")


def report_markdown(records: list[dict[str, Any]], reference: str | None = None) -> str:
    """The whole report.md: Table 2 with intervals, the paired comparison, then per scene."""
    reference = reference or default_reference(records)
    table, methods, cells = summary_table(records), _method_order(records), _cells(records)
    runs = _runs(records)
    n = {c: len({r["episode_id"] for r in records if cell_of(r) == c}) for c in cells}
    lines = ["# Closed-loop navigation", ""] + ([f"Protocol: {', '.join(runs)}.", ""] if runs else [])
    lines += [summary_markdown(records).rstrip("\n"), "",
              "Episodes per cell: " + ", ".join(f"{c} {n[c]}" for c in cells)
              + ". SR = success rate [Wilson 95% interval], SPL = success weighted by path length (Habitat) "
              "[percentile-bootstrap 95% interval], s/step = mean wall time of one plan step.", ""]
    if len(methods) > 1:
        lines += [f"## Paired against {reference}", "", paired_markdown(records, reference).rstrip("\n"), "",
                  f"Over the episodes both ran: wins = the method succeeded and {reference} did not, losses the "
                  "reverse; SR difference = method minus reference with Newcombe's paired 95% interval; McNemar p "
                  "= exact two-sided binomial test of wins against losses.", ""]
    lines += ["## Per scene", "",
              "| scene | cell | method | episodes | SR | SPL | collisions | path m | steps |",
              "|---|---|---|---|---|---|---|---|---|"]
    for k in sorted({k for m in methods for k in table[m] if "/" in k}):
        scene, cell = k.split("/")
        for m in methods:
            s = table[m].get(k)
            if s is not None:
                lines.append(f"| {scene} | {cell} | {m} | {int(s['episodes'])} | {s['success_rate']:.2f} | "
                             f"{s['spl']:.2f} | {s['collisions']:.1f} | {s['path_length']:.2f} | {s['steps']:.1f} |")
    return "\n".join(lines) + "\n"


def shippable(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """``records`` as they ship under benchmarks/results/: sorted by (cell, scene, episode, method),
    without the paths of GIFs that stay behind in the run directory."""
    order = {m: i for i, m in enumerate(_method_order(records))}
    rows = [{k: v for k, v in r.items() if k != "gif"} for r in records]
    return sorted(rows, key=lambda r: (cell_of(r), r["scene"], r["episode_id"], order[r["method"]]))


def build_report(out_dir: str | Path, plots: bool = True, sources: list[str | Path] | None = None,
                 reference: str | None = None) -> dict[str, Any]:
    """Merge ``out_dir``'s records (or those of every directory or records file in ``sources``, e.g.
    one evaluation per scene, or shipped ``*.jsonl.gz``) and write report.md, report.json and
    plots/<episode>.png into ``out_dir``. ``reference``: the method every other is paired against."""
    out_dir = Path(out_dir)
    records: list[dict[str, Any]] = []
    for source in sources or [out_dir]:
        records += load_records(Path(source))
    check_one_run(records)
    methods = _method_order(records)
    if reference is not None and reference not in methods:
        raise ConfigError(f"--reference {reference!r}: no such method in the records (they have {', '.join(methods)})")
    reference = reference or default_reference(records)
    out_dir.mkdir(parents=True, exist_ok=True)
    report = {"methods": methods, "protocol": _runs(records), "reference": reference,
              "summary": summary_table(records), "paired": paired_table(records, reference),
              "episodes": len(records)}
    (out_dir / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    (out_dir / "report.md").write_text(report_markdown(records, reference))
    if plots:
        _plot_episodes(out_dir / "plots", records, report["methods"])
    return report


PLOT_MIN_PX = 600  # the longer side of an episode plot's map, at least
LEGEND_PX = 230  # the legend panel beside the map


def _plot_episodes(plot_dir: Path, records: list[dict[str, Any]], methods: list[str]) -> None:
    """One top-down picture per episode: the map (its longer side at least ``PLOT_MIN_PX``) with every
    method's path in its own colour, start and goal, and beside it a legend: each method's colour,
    whether it reached the goal, its SPL and steps."""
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
        x0, y0, x1, y1 = spec.bounds
        px_per_m = max(40.0, PLOT_MIN_PX / (max(x1 - x0, y1 - y0) + 0.6))  # 0.6: the map's two margins
        img = render_topdown(spec, trajectories, poses=[trajectories[0][0]], goals=[rs[0]["goal_pose"]],
                             colours=[colour[r["method"]] for r in rs], labels=False, px_per_m=px_per_m)
        line = 16
        height = max(img.shape[0], (len(rs) + 3) * line)
        picture = Image.new("RGB", (img.shape[1] + LEGEND_PX, height), (255, 255, 255))
        picture.paste(Image.fromarray(img), (0, 0))
        draw = ImageDraw.Draw(picture)
        x = img.shape[1] + 10
        draw.text((x, 6), episode_id, fill=(20, 20, 20))
        for k, r in enumerate(rs, start=2):
            y = 6 + line * k
            draw.rectangle([x, y + 3, x + 14, y + 9], fill=colour[r["method"]])
            mark = "reached" if r["success"] else "failed"
            draw.text((x + 20, y), f"{r['method']}: {mark}, SPL {r['spl']:.2f}, {r['steps']} steps", fill=(20, 20, 20))
        draw.text((x, 6 + line * (len(rs) + 2)), "arrow: start   cross: goal", fill=(90, 90, 90))
        picture.save(plot_dir / f"{episode_id}.png")
