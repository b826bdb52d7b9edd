"""The records of a navigation evaluation: one JSON line per finished episode, safe against kills.

``records.jsonl`` in the output directory (``records-<i>of<n>.jsonl`` for shard i of n) is
append-only: each line is written whole and fsynced as its episode ends
(:func:`navwm_cli.jsonl.append_json_line`), and a half-written last line (a kill mid-write) is
cut off before the next append. ``load_records`` merges every shard's file; it also reads a
gzip-compressed records file (``*.jsonl.gz``, as shipped under ``benchmarks/results/``) named
directly, or found in a directory, and ``write_compressed`` writes one.
"""

from __future__ import annotations

import gzip
import json
import os
from pathlib import Path
from typing import Any

from navwm_cli.errors import ConfigError, DataError
from navwm_cli.jsonl import append_json_line, json_lines

RECORDS_GLOB = "records*.jsonl"
COMPRESSED_GLOB = "*.jsonl.gz"


def parse_shard(text: str | None) -> tuple[int, int]:
    """``"i/n"`` (0 <= i < n) -> (i, n); None -> this process's torchrun rank, else (0, 1)."""
    if text is None:
        return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1))
    try:
        i, n = (int(v) for v in text.split("/"))
    except ValueError:
        raise ConfigError(f"--shard {text!r}: expected i/n, e.g. 0/4") from None
    if not 0 <= i < n:
        raise ConfigError(f"--shard {text!r}: need 0 <= i < n")
    return i, n


def records_path(out_dir: Path, shard: tuple[int, int]) -> Path:
    i, n = shard
    return out_dir / ("records.jsonl" if n == 1 else f"records-{i}of{n}.jsonl")


class RecordLog:
    """An append-only JSON-lines file of finished episodes, safe against kills."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.records = self._read_and_repair()

    def _read_and_repair(self) -> list[dict[str, Any]]:
        if not self.path.exists():
            return []
        data = self.path.read_bytes()
        if data and not data.endswith(b"\n"):  # killed mid-write: drop the partial line
            data = data[: data.rfind(b"\n") + 1]
            with self.path.open("r+b") as f:
                f.truncate(len(data))
        return read_records(self.path, data.decode("utf-8"))

    def done(self) -> set[tuple[str, str]]:
        return {(r["method"], r["episode_id"]) for r in self.records}

    def append(self, record: dict[str, Any]) -> None:
        append_json_line(self.path, record, sync=True)
        self.records.append(record)


def read_records(path: Path, text: str | None = None) -> list[dict[str, Any]]:
    """The records of one file; a line that is not a JSON object is a DataError naming it."""
    records = []
    for number, record in json_lines(path, text):
        if not isinstance(record, dict) or not {"method", "episode_id", "task", "success"} <= set(record):
            raise DataError(f"{path}:{number}: not an episode record (needs method, episode_id, task, success)")
        records.append(record)
    return records


def _read_any(path: Path) -> list[dict[str, Any]]:
    if path.name.endswith(".gz"):
        try:
            text = gzip.decompress(path.read_bytes()).decode("utf-8")
        except (OSError, EOFError, UnicodeDecodeError) as e:
            raise DataError(f"{path}: not a gzip-compressed JSON-lines file ({e})") from None
        return read_records(path, text)
    return read_records(path)


def load_records(source: Path) -> list[dict[str, Any]]:
    """Every record in ``source``: a records file (``.jsonl`` or ``.jsonl.gz``), or a directory's
    records files (all shards, and any ``*.jsonl.gz``); one record per (method, episode)."""
    source = Path(source)
    files = [source] if source.is_file() else sorted(source.glob(RECORDS_GLOB)) + sorted(source.glob(COMPRESSED_GLOB))
    if not files:
        raise DataError(f"{source}: no {RECORDS_GLOB} or {COMPRESSED_GLOB} files to report on "
                        "(run navwm evaluate navigation first)")
    merged: dict[tuple[str, str], dict[str, Any]] = {}
    for f in files:
        for r in _read_any(f):
            merged.setdefault((r["method"], r["episode_id"]), r)
    return list(merged.values())


def write_compressed(records: list[dict[str, Any]], path: Path) -> Path:
    """Write ``records`` as gzip-compressed JSON lines, byte-identical for the same records (no
    timestamp in the header), atomically (temp file + rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = "".join(json.dumps(r, sort_keys=True) + "\n" for r in records)
    tmp = path.with_name(f".{path.name}.{os.getpid()}")
    tmp.write_bytes(gzip.compress(text.encode("utf-8"), compresslevel=9, mtime=0))
    os.replace(tmp, path)
    return path
