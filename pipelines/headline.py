"""Headline metrics: the few numbers per stage that DVC compares (``dvc exp show``, ``dvc metrics diff``).

Every stage keeps its detailed figures (per task, per kind, per split) in an ordinary output that
the report reads; what dvc.yaml declares under ``metrics:`` is one small file per stage run,
``reports/metrics/<stage>.json``, shaped ``{"<stage>": {"<name>": number, ...}}`` with at most
:data:`MAX_NUMBERS` numbers. DVC flattens nested keys with dots and drops the file path from a
column name that no other file has, so the columns read ``gcmp.simple_id_map50`` or
``vima.ramp.L1``. The whole DAG stays under :data:`DAG_BUDGET` numbers (``tests/test_dvc.py``
adds up what every stage declares), so ``dvc exp show`` stays a table a person can read.

A stage's command line (:func:`pipelines.config.stage_main`) writes its headline after ``run``;
``run(cfg)`` itself returns the detailed metrics and writes no headline, so tests that call it
never touch ``reports/metrics/``.

Example:
    >>> import json, tempfile
    >>> p = tempfile.mkdtemp() + "/gcmp.json"
    >>> _ = write(Headline(p, "gcmp", {"simple_id_map50": 66.9, "ms_per_query": 57.7}))
    >>> json.load(open(p))
    {'gcmp': {'simple_id_map50': 66.9, 'ms_per_query': 57.7}}
"""

from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

MAX_NUMBERS = 8    # per stage run (issue 13: "about 8 numbers at most")
DAG_BUDGET = 80    # for the whole DAG
_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")  # no dots, slashes or @: DVC splits column names on dots


@dataclass(frozen=True)
class Headline:
    """``numbers`` written to ``path`` under the dotted ``key`` (``"vima.ramp"`` -> ``{"vima": {"ramp": ...}}``);
    ``path`` None: the run writes no headline (e.g. the sweep runs, whose figures the report tabulates)."""

    path: str | Path | None
    key: str
    numbers: dict[str, Any]


def check(h: Headline) -> None:
    """Refuse what would make ``dvc exp show`` unreadable: too many numbers, nested values, names DVC
    would split, non-numbers. ``None`` (a level the run did not cover) is allowed: DVC shows ``-``."""
    if not h.numbers:
        raise ValueError(f"headline {h.key!r} is empty")
    if len(h.numbers) > MAX_NUMBERS:
        raise ValueError(f"headline {h.key!r} has {len(h.numbers)} numbers (at most {MAX_NUMBERS}): "
                         f"{sorted(h.numbers)}; keep the detail in the stage's outputs")
    for part in h.key.split("."):
        if not _NAME.match(part):
            raise ValueError(f"headline key {h.key!r}: part {part!r} must be a plain name")
    for name, v in h.numbers.items():
        if not _NAME.match(name):
            raise ValueError(f"headline {h.key!r}: metric name {name!r} must be a plain name (letters, digits, _)")
        if v is None:
            continue
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ValueError(f"headline {h.key}.{name} must be a finite number or None, got {v!r}")


def write(h: Headline, root: Path | None = None) -> Path | None:
    """Check and write ``h`` atomically; a relative path is taken from ``root`` (the repo root)."""
    if h.path is None:
        return None
    check(h)
    doc: dict[str, Any] = dict(h.numbers)
    for part in reversed(h.key.split(".")):
        doc = {part: doc}
    p = Path(h.path)
    if not p.is_absolute():
        from pipelines.config import ROOT

        p = (root or ROOT) / p
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(f".{p.name}.tmp{os.getpid()}")
    tmp.write_text(json.dumps(doc, indent=1) + "\n")
    os.replace(tmp, p)
    return p


def flatten(doc: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": 1}}`` -> ``{"a.b": 1}``: the column names DVC shows."""
    out: dict[str, Any] = {}
    for k, v in doc.items():
        name = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, dict):
            out.update(flatten(v, name))
        else:
            out[name] = v
    return out


def rnd(x: Any, digits: int = 4) -> float | None:
    """A headline number: rounded (stable columns), None for a missing figure."""
    if x is None:
        return None
    x = float(x)
    return round(x, digits) if math.isfinite(x) else None
