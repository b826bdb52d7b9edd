"""Tables in the docs that are generated from shipped records, so no published figure drifts from
the episodes behind it.

A generated table sits between two markers; the opening one names its records file (relative to
the document, as a Markdown link would) and the table kind::

    <!-- navwm-table: ../benchmarks/results/apartments-v1-validation-hard.jsonl.gz summary -->
    | method | ... |
    <!-- /navwm-table -->

Kinds: ``summary`` (:func:`~navwm_cli.evaluation.report.summary_markdown`: SR and SPL with their
95% intervals per cell) and ``paired`` or ``paired reference=NAME``
(:func:`~navwm_cli.evaluation.report.paired_markdown`); either may add ``routes=split``, which
splits each cell into the long routes (through the topological memory) and the direct ones
(:func:`~navwm_cli.evaluation.report.with_routes`). ``headline methods=A,B,...`` is the README's
table: SR with its 95% interval of each named method (rows, in that order) in every cell of the
records, which here may be a glob over several files (``apartments-v1-test-*.jsonl.gz``); a method's
episode in two files must say the same, or the table is refused (rows it does not name are not read). :func:`regenerate` rewrites every marked
table of a document from its records; ``navwm evaluate tables DOC`` writes it, and with ``--check``
(as the test suite runs it on docs/results.md) only says which tables differ.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from navwm_cli.errors import DataError
from navwm_cli.evaluation.records import load_records
from navwm_cli.evaluation.report import (
    check_one_run,
    default_reference,
    headline_markdown,
    paired_markdown,
    summary_markdown,
    with_routes,
)

_BLOCK = re.compile(r"(<!-- navwm-table: (?P<spec>[^>]*?) -->\n)(?P<body>.*?)(<!-- /navwm-table -->)", re.DOTALL)


@dataclass(frozen=True)
class MarkedTable:
    """One generated table of a document: where its records are, its kind, and what it says now."""

    records: Path
    kind: str  # summary | paired
    options: dict[str, str]
    body: str  # the table as the document has it

    @property
    def label(self) -> str:
        return f"{self.records.name} {self.kind}"


KINDS = {"summary": {"routes"}, "paired": {"reference", "routes"}, "headline": {"methods"}}  # kind -> its options


def _parse(spec: str, doc: Path) -> tuple[Path, str, dict[str, str]]:
    parts = spec.split()
    if len(parts) < 2 or parts[1] not in KINDS:
        raise DataError(f"{doc}: table marker {spec!r}: expected 'RECORDS summary [routes=split]', "
                        "'RECORDS paired [reference=NAME] [routes=split]' or 'RECORDS headline methods=A,B'")
    options = dict(p.split("=", 1) for p in parts[2:] if "=" in p)
    unknown = (set(options) - KINDS[parts[1]]) | {p for p in parts[2:] if "=" not in p}
    if options.get("routes", "split") != "split":
        raise DataError(f"{doc}: table marker {spec!r}: routes={options['routes']}: expected routes=split")
    if unknown:
        raise DataError(f"{doc}: table marker {spec!r}: unknown option(s) {', '.join(sorted(unknown))}")
    return (doc.parent / parts[0]).resolve(), parts[1], options


def marked_tables(doc: Path) -> list[MarkedTable]:
    """Every generated table of ``doc``, in order."""
    text = Path(doc).read_text(encoding="utf-8")
    return [MarkedTable(*_parse(m["spec"], Path(doc)), body=m["body"]) for m in _BLOCK.finditer(text)]


def _files(pattern: Path) -> list[Path]:
    if any(ch in pattern.name for ch in "*?["):
        files = sorted(pattern.parent.glob(pattern.name))
        if not files:
            raise DataError(f"{pattern}: no records file matches the pattern a generated table names")
        return files
    if not pattern.is_file():
        raise DataError(f"{pattern}: the records file a generated table names does not exist")
    return [pattern]


def _union(files: list[Path], methods: set[str] | None = None) -> list[dict]:
    """The records of several files (of ``methods`` only, when given), each (method, episode) once; two
    files that disagree on one are refused."""
    seen: dict[tuple[str, str], tuple[dict, Path]] = {}
    for f in files:
        for r in load_records(f):
            if methods is not None and r["method"] not in methods:
                continue
            key = (r["method"], r["episode_id"])
            if key in seen:
                before, where = seen[key]
                if (before["success"], before["spl"]) != (r["success"], r["spl"]):
                    raise DataError(f"{f.name} and {where.name}: method {key[0]!r} on episode {key[1]} differs "
                                    "(name the rows apart)")
                continue
            seen[key] = (r, f)
    return [r for r, _ in seen.values()]


def render(table: MarkedTable) -> str:
    """What ``table`` must say, from its records."""
    files = _files(table.records)
    if table.kind == "headline":
        methods = [m for m in table.options.get("methods", "").split(",") if m]
        records = _union(files, set(methods) or None)
        check_one_run(records)
        return headline_markdown(records, methods)
    records = _union(files) if len(files) > 1 else load_records(files[0])
    check_one_run(records)
    if table.options.get("routes") == "split":
        records = with_routes(records)
    if table.kind == "summary":
        return summary_markdown(records)
    return paired_markdown(records, table.options.get("reference") or default_reference(records))


def regenerate(doc: Path) -> tuple[str, list[str]]:
    """``doc``'s text with every marked table rewritten from its records, and the labels of the
    tables that changed."""
    doc = Path(doc)
    text = doc.read_text(encoding="utf-8")
    changed: list[str] = []

    def fill(m: re.Match) -> str:
        table = MarkedTable(*_parse(m["spec"], doc), body=m["body"])
        body = render(table)
        if body != table.body:
            changed.append(table.label)
        return m.group(1) + body + m.group(4)

    return _BLOCK.sub(fill, text), changed


__all__ = ["MarkedTable", "marked_tables", "regenerate", "render"]
