"""The docs' generated tables equal what their shipped records give, and a stale one is caught."""

from __future__ import annotations

import json
import re
from pathlib import Path

from navwm_cli.evaluation.records import load_records, write_compressed
from navwm_cli.evaluation.report import summary_markdown
from navwm_cli.evaluation.tables import marked_tables, render
from tests.helpers import navwm

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), *sorted((ROOT / "navwm_cli" / "assets").glob("*/README.md"))]


def test_every_generated_table_in_the_docs_equals_its_records():
    tables = [t for doc in DOCS for t in marked_tables(doc)]
    assert any(t.records.parent == ROOT / "benchmarks" / "results" for t in tables), "no generated table in the docs"
    for t in tables:
        assert t.body == render(t), f"{t.label}: the docs' table differs from its records"
    r = navwm("evaluate", "tables", *map(str, DOCS), "--check")
    assert "up to date" in r.stdout


def test_shipped_records_are_small_and_say_their_protocol():
    files = sorted((ROOT / "benchmarks" / "results").glob("*.jsonl.gz"))
    assert files
    for f in files:
        assert f.stat().st_size < 512 * 1024, f"{f.name}: keep shipped records small"
        records = load_records(f)
        assert all(r.get("protocol") and r.get("split") and r.get("tier") for r in records), f.name


def _records(n_wins: int) -> list[dict]:
    rows = []
    for i in range(4):
        for name, kind, success in (("wm", "world-model", i < 3), ("warp", "warp", i < n_wins)):
            rows.append({"method": name, "kind": kind, "scene": "apartment-5", "seed": 0, "task": "point",
                         "tier": "hard", "protocol": "apartments-v1", "split": "validation",
                         "episode_id": f"apartment-5-point-hard-0-{i:04d}", "success": success, "spl": 0.9 * success,
                         "collisions": 0, "path_length": 5.0, "steps": 50, "plan_steps": 12, "seconds_per_plan": 1.0})
    return rows


def test_a_stale_table_is_caught_and_rewritten(tmp_path):
    results = tmp_path / "benchmarks" / "results"
    write_compressed(_records(1), results / "slice.jsonl.gz")
    doc = tmp_path / "docs" / "results.md"
    doc.parent.mkdir()
    doc.write_text("# Results\n\n<!-- navwm-table: ../benchmarks/results/slice.jsonl.gz summary -->\n| old |\n"
                   "<!-- /navwm-table -->\n\ntext after\n\n"
                   "<!-- navwm-table: ../benchmarks/results/slice.jsonl.gz paired reference=wm -->\n"
                   "<!-- /navwm-table -->\n")
    r = navwm("evaluate", "tables", str(doc), "--check", check=False)
    assert r.returncode == 1 and "slice.jsonl.gz summary" in r.stderr and "slice.jsonl.gz paired" in r.stderr
    assert "| old |" in doc.read_text()  # --check changes nothing
    navwm("evaluate", "tables", str(doc))
    text = doc.read_text()
    assert summary_markdown(load_records(results / "slice.jsonl.gz")) in text and "text after" in text
    assert re.search(r"\| point-hard \| warp \| 4 \| 0 / 2 \| -0\.50 \[", text)
    assert "up to date" in navwm("evaluate", "tables", str(doc), "--check").stdout
    # new records: the check fails again until the table is regenerated
    write_compressed(_records(3), results / "slice.jsonl.gz")
    assert navwm("evaluate", "tables", str(doc), "--check", check=False).returncode == 1
    # a bad marker and a missing records file are one clear error each
    doc.write_text("<!-- navwm-table: ../benchmarks/results/slice.jsonl.gz mean -->\n<!-- /navwm-table -->\n")
    r = navwm("evaluate", "tables", str(doc), "--check", check=False)
    assert r.returncode == 1 and "expected 'RECORDS summary" in r.stderr and "Traceback" not in r.stderr
    doc.write_text("<!-- navwm-table: ../benchmarks/results/nope.jsonl.gz summary -->\n<!-- /navwm-table -->\n")
    r = navwm("evaluate", "tables", str(doc), "--check", check=False)
    assert r.returncode == 1 and "nope.jsonl.gz" in r.stderr and "does not exist" in r.stderr


def test_report_saves_shippable_records(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "records.jsonl").write_text("".join(json.dumps({**r, "gif": "gifs/x.gif"}) + "\n" for r in _records(2)))
    shipped = tmp_path / "out.jsonl.gz"
    navwm("evaluate", "report", str(run), "--no-plots", "--save-records", str(shipped))
    again = tmp_path / "again.jsonl.gz"
    navwm("evaluate", "report", str(run), "--no-plots", "--save-records", str(again))
    assert shipped.read_bytes() == again.read_bytes()  # deterministic: no timestamp, sorted
    records = load_records(shipped)
    assert len(records) == 8 and not any("gif" in r for r in records)
    r = navwm("evaluate", "report", str(run), "--no-plots", "--save-records", str(tmp_path / "x.json"), check=False)
    assert r.returncode == 1 and "FILE.jsonl.gz" in r.stderr


def test_routes_split_gives_long_and_direct_cells_paired_within_each(tmp_path):
    from navwm_cli.evaluation.tables import MarkedTable

    rows = _records(1)
    for r in rows:
        r.update(task="image", tier="easy", topomap=r["episode_id"].endswith(("0", "1")))
    write_compressed(rows, tmp_path / "r.jsonl.gz")
    summary = render(MarkedTable(tmp_path / "r.jsonl.gz", "summary", {"routes": "split"}, ""))
    assert summary.splitlines()[0].startswith("| method | image-easy long SR |") and "image-easy direct SR" in summary
    paired = render(MarkedTable(tmp_path / "r.jsonl.gz", "paired", {"routes": "split", "reference": "wm"}, ""))
    assert "| image-easy long | warp | 2 | 0 / 1 |" in paired and "| image-easy direct | warp | 2 | 0 / 1 |" in paired
    doc = tmp_path / "d.md"
    doc.write_text("<!-- navwm-table: r.jsonl.gz summary routes=all -->\n<!-- /navwm-table -->\n")
    r = navwm("evaluate", "tables", str(doc), "--check", check=False)
    assert r.returncode == 1 and "expected routes=split" in r.stderr and "Traceback" not in r.stderr


def test_a_headline_table_joins_several_records_files_and_refuses_disagreement(tmp_path):
    res = tmp_path / "results"

    def rec(m: str, e: str, ok: bool) -> dict:
        return {"method": m, "kind": "world-model", "task": "image", "tier": "easy", "scene": "apartment-40", "seed": 0,
                "episode_id": e, "success": ok, "spl": 0.5 * ok, "collisions": 0, "path_length": 2.0, "steps": 10,
                "plan_steps": 3, "seconds_per_plan": 1.0, "protocol": "apartments-v1", "split": "test"}

    write_compressed([rec("wm", "a", True), rec("policy", "a", False)], res / "apartments-v1-test-x.jsonl.gz")
    write_compressed([rec("wm", "a", True), rec("wm", "b", False), rec("critic", "a", True)],
                     res / "apartments-v1-test-y.jsonl.gz")
    doc = tmp_path / "README.md"
    doc.write_text("<!-- navwm-table: results/apartments-v1-test-*.jsonl.gz headline methods=critic,wm,policy -->\n"
                   "<!-- /navwm-table -->\n")
    navwm("evaluate", "tables", str(doc))
    lines = doc.read_text().splitlines()
    assert lines[1] == "| method | image-easy (2) |"
    assert [line.split(" | ")[0] for line in lines[3:6]] == ["| critic", "| wm", "| policy"]
    assert "0.50" in lines[4] and "1.00" in lines[3] and "0.00" in lines[5]
    write_compressed([rec("wm", "a", False)], res / "apartments-v1-test-z.jsonl.gz")
    r = navwm("evaluate", "tables", str(doc), "--check", check=False)
    assert r.returncode == 1 and "differs" in r.stderr
