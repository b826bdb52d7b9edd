"""The records of a navigation evaluation: one JSON line per finished episode, safe against kills.

``records.jsonl`` in the output directory (``records-<i>of<n>.jsonl`` for shard i of n) is
append-only: each line is written whole and fsynced as its episode ends
(:func:`navwm_cli.jsonl.append_json_line`), and a half-written last line (a kill mid-write) is
cut off before the next append. ``load_records`` merges every shard's file.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from navwm_cli.errors import ConfigError, DataError
from navwm_cli.jsonl import append_json_line, json_lines

RECORDS_GLOB = "records*.jsonl"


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


def load_records(out_dir: Path) -> list[dict[str, Any]]:
    """Every record in ``out_dir``'s records files (all shards), one per (method, episode)."""
    files = sorted(Path(out_dir).glob(RECORDS_GLOB))
    if not files:
        raise DataError(f"{out_dir}: no {RECORDS_GLOB} files to report on (run navwm evaluate navigation first)")
    merged: dict[tuple[str, str], dict[str, Any]] = {}
    for f in files:
        for r in read_records(f):
            merged.setdefault((r["method"], r["episode_id"]), r)
    return list(merged.values())
