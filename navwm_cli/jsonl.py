"""JSON lines: the append that never leaves half a line, and the reader that names a bad line.

A neutral module (it imports only ``errors``), so every stage may use it: the simulator's
episode lists, the evaluation records and the training logs.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from navwm_cli.errors import DataError, OutputError


def append_json_line(path: str | Path, value: Any, sync: bool = False) -> None:
    """Append ``value`` as one JSON line (``sync``: fsync it); a write that fails (a full disk) leaves
    the file as it was, without a half-written line, and raises :class:`OutputError` naming it."""
    path = Path(path)
    line = (json.dumps(value) + "\n").encode("utf-8")
    with path.open("ab") as f:
        size = f.tell()
        try:
            f.write(line)
            f.flush()
            if sync:
                os.fsync(f.fileno())
        except OSError as exc:
            try:
                f.truncate(size)
            except OSError:
                pass  # a torn line is repaired on the next read
            raise OutputError(f"{path}: could not append a line ({exc.strerror or exc}); is the disk full? "
                              "Every line before it is intact") from None


def json_lines(path: str | Path, text: str | None = None) -> Iterator[tuple[int, Any]]:
    """(line number, decoded value) of each non-blank line of a JSON-lines file (or its ``text``).

    A line that is not JSON is a ``DataError`` naming the file and line.
    """
    path = Path(path)
    text = path.read_text(encoding="utf-8") if text is None else text
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            yield number, json.loads(line)
        except json.JSONDecodeError as exc:
            raise DataError(f"{path}:{number}: not valid JSON ({exc.msg})") from None
