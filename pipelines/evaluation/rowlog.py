"""Rows appended as episodes finish, so that a killed evaluation resumes where it stopped.

The log is ``<out_dir>/.rows-<fingerprint>.jsonl``: one JSON row per line, flushed and fsynced
as each episode ends. The fingerprint covers the evaluation's config (suite, agent, eval
settings) and the code (every ``.py`` file under ``pipelines/`` and ``codebase/``), so a rerun
resumes only the run it belongs to: another config or edited code starts afresh. A half-written
last line (the process was killed while writing it) is ignored, and a row seen twice counts once.

Example:
    >>> import tempfile, pathlib
    >>> log = RowLog(pathlib.Path(tempfile.mkdtemp()) / "rows.jsonl")
    >>> log.append({"task": "rotate", "level": "L1", "seed": 1, "outcome": "success"})
    >>> with open(log.path, "a") as f:
    ...     _ = f.write('{"task": "rot')  # a line cut short by a kill
    >>> list(log.load())
    [('rotate', 'L1', 1)]
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

Key = tuple[str, str, int]


def row_key(row: dict[str, Any]) -> Key:
    return (str(row["task"]), str(row["level"]), int(row["seed"]))


def code_fingerprint(root: Path) -> str:
    """sha256 over the source of ``pipelines/`` and ``codebase/`` under ``root`` (paths and bytes)."""
    h = hashlib.sha256()
    for sub in ("pipelines", "codebase"):
        for p in sorted((root / sub).rglob("*.py")):
            h.update(str(p.relative_to(root)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()[:16]


class RowLog:
    """An append-only JSON-lines file of result rows (see the module docstring)."""

    def __init__(self, path: Path):
        self.path = Path(path)

    def load(self) -> dict[Key, dict[str, Any]]:
        """The rows logged so far, by (task, level, seed); the last copy of a row wins."""
        out: dict[Key, dict[str, Any]] = {}
        if not self.path.exists():
            return out
        with open(self.path) as f:
            for line in f:
                try:
                    row = json.loads(line)
                except json.JSONDecodeError:
                    continue  # a line cut short when the process was killed
                if isinstance(row, dict) and {"task", "level", "seed"} <= set(row):
                    out[row_key(row)] = row
        return out

    def append(self, row: dict[str, Any]) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        line = json.dumps(row, default=_plain) + "\n"
        with open(self.path, "a") as f:
            if f.tell() and not self._ends_with_newline():
                f.write("\n")  # after a cut-short line: start a fresh one
            f.write(line)
            f.flush()
            os.fsync(f.fileno())

    def _ends_with_newline(self) -> bool:
        with open(self.path, "rb") as f:
            f.seek(-1, os.SEEK_END)
            return f.read(1) == b"\n"

    def remove(self) -> None:
        self.path.unlink(missing_ok=True)


def _plain(x: Any) -> Any:
    import numpy as np

    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"cannot log {type(x).__name__} in a row")
