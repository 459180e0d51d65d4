"""``results.jsonl``: one JSON line per pair and attempt, appended by the driver as results arrive.

A line has the pair's name, left, right, status (``ok``, ``failed``, or ``skipped`` for a pair a
later run found complete on disk), error, latency_ms (read + predict + write), model_ms, backend,
weights_sha256, the worker (host:pid), the files written and the options key of the run
(`job.options_key`: a rerun with other options redoes the pair). The last line of a name is its
current state. A line cut short by a killed driver is ignored when the file is read back.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, TextIO


def _jsonable(value: Any) -> Any:
    if hasattr(value, "item"):                      # numpy scalars from Ray Data rows
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def normalise(row: dict[str, Any]) -> dict[str, Any]:
    """A result row from Ray (numpy values, outputs joined by newlines) as a JSON-ready record."""
    record = {k: _jsonable(v) for k, v in row.items()}
    record["error"] = record.get("error") or None
    record["outputs"] = [p for p in str(record.get("outputs") or "").split("\n") if p]
    return record


def _last(path: Path, field: str) -> dict[str, Any]:
    """name -> `field` of its last readable line (empty when the file does not exist)."""
    out: dict[str, Any] = {}
    if not path.is_file():
        return out
    with path.open(encoding="utf-8") as f:
        for line in f:
            try:
                record = json.loads(line)
                out[str(record["name"])] = record[field] if field == "status" else record.get(field)
            except (json.JSONDecodeError, KeyError, TypeError, AttributeError):
                continue                            # a torn last line, or a foreign one
    return out


def last_status(path: Path) -> dict[str, str]:
    """name -> status of its last readable line (empty when the file does not exist)."""
    return {k: str(v) for k, v in _last(path, "status").items()}


def last_options(path: Path) -> dict[str, str | None]:
    """name -> the options key its last ok or skipped line was written with (None: unknown, or not ok)."""
    status, options = last_status(path), _last(path, "options")
    return {k: (options.get(k) if status.get(k) in ("ok", "skipped") else None) for k in status}


class ResultsLog:
    """Append-only writer of results.jsonl; each line is flushed as it is written."""

    def __init__(self, path: Path):
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        torn = False
        if path.is_file() and path.stat().st_size > 0:
            with path.open("rb") as f:
                f.seek(-1, 2)
                torn = f.read(1) != b"\n"
        self._file: TextIO = path.open("a", encoding="utf-8")
        if torn:                                    # start on a fresh line after a torn one
            self._file.write("\n")

    def append(self, record: dict[str, Any]) -> None:
        self._file.write(json.dumps(record, sort_keys=False) + "\n")
        self._file.flush()

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> "ResultsLog":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
