"""Retrieve codebase programs for one instruction with RAMP and print the hits as JSON.

Usage (overrides are ``retrieval.<field>=<value>`` for any RetrievalConfig field)::

    python -m pipelines.retrieve "Put the red swirl block into the blue bowl."
    python -m pipelines.retrieve "Rotate the green heart 90 degrees." retrieval.method=bm25 \\
        retrieval.coarse_k=4 retrieval.fine_k=2 --codebase tests/planning/fixtures/codebase
    python -m pipelines.retrieve "Rearrange to this <scene>." retrieval.use_rerank=false
    python -m pipelines.retrieve --file queries.jsonl retrieval.method=bm25 > hits.jsonl

``--file`` answers many instructions with one model load: a JSON-lines file (each line a string
or an object with an ``instruction`` field) or a plain text file (one instruction per line;
blank lines skipped); the output is one JSON result per line, in the input's order.

The logic lives in :func:`run` (a plain typed function) so a Hydra entry point can call it
with a composed config later; :func:`main` only parses ``argv``.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Mapping, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from pipelines.planning.retrieval import RetrievalConfig, Retriever, config_fields

DEFAULT_CODEBASE = Path(__file__).resolve().parents[1] / "codebase"
_PREFIX = "retrieval."
_TRUE = {"true", "1", "yes", "on"}
_FALSE = {"false", "0", "no", "off"}


def _convert(name: str, raw: str, default: Any) -> Any:
    """Parse ``raw`` to the type of the field's default."""
    if isinstance(default, bool):
        low = raw.strip().lower()
        if low in _TRUE | _FALSE:
            return low in _TRUE
        raise ValueError(f"{_PREFIX}{name}: expected true/false, got {raw!r}")
    try:
        if isinstance(default, int):
            return int(raw)
        if isinstance(default, float):
            return float(raw)
    except ValueError:
        raise ValueError(f"{_PREFIX}{name}: expected a {type(default).__name__}, got {raw!r}") from None
    if isinstance(default, tuple):
        return tuple(x.strip() for x in raw.split(",") if x.strip())
    return raw


def parse_overrides(items: Sequence[str]) -> dict[str, Any]:
    """``["retrieval.method=bm25", ...]`` -> ``{"method": "bm25", ...}`` (typed).

    Raises:
        ValueError: not ``key=value``, an unknown key (named in the message) or a bad value.
    """
    known = config_fields()
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep:
            raise ValueError(f"expected key=value, got {item!r}")
        key = key.strip()
        name = key[len(_PREFIX):] if key.startswith(_PREFIX) else None
        if name not in known:
            valid = ", ".join(_PREFIX + k for k in known)
            raise ValueError(f"unknown override key {key!r}; valid: {valid}")
        out[name] = _convert(name, raw, known[name])
    return out


def run(instruction: str, overrides: Mapping[str, Any] | None = None,
        codebase: str | Path = DEFAULT_CODEBASE) -> dict[str, Any]:
    """Retrieve for ``instruction``; returns the JSON-ready result.

    Keys: instruction, rewritten (None when the rewriter is off), retriever (summary),
    config, codebase, hits (rank order: program_id, tasks, coarse, fine, final, rank).
    """
    return run_many([instruction], overrides, codebase)[0]


def run_many(instructions: Sequence[str], overrides: Mapping[str, Any] | None = None,
             codebase: str | Path = DEFAULT_CODEBASE) -> list[dict[str, Any]]:
    """:func:`run` for many instructions with one retriever (one model load), in order."""
    config = RetrievalConfig(**dict(overrides or {}))
    retriever = Retriever.from_codebase(codebase, config)
    out = []
    for instruction in instructions:
        rewritten = retriever.rewrite(instruction)
        hits = retriever.retrieve(instruction, rewritten=rewritten)
        out.append({
            "instruction": instruction,
            "rewritten": rewritten,
            "retriever": retriever.describe(),
            "config": asdict(config),
            "codebase": str(codebase),
            "hits": [h.to_dict() for h in hits],
        })
    return out


def read_queries(path: str | Path) -> list[str]:
    """Instructions from a JSON-lines or text file (see the module docstring); errors name the line."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"queries file {p} does not exist")
    out = []
    for n, line in enumerate(p.read_text().splitlines(), 1):
        text = line.strip()
        if not text:
            continue
        if text[0] in "{[\"":
            try:
                item = json.loads(text)
            except json.JSONDecodeError as exc:
                raise ValueError(f"{p}:{n}: not valid JSON ({exc.msg})") from None
            if isinstance(item, dict):
                item = item.get("instruction")
            if not isinstance(item, str) or not item.strip():
                raise ValueError(f"{p}:{n}: expected a string or an object with a non-empty 'instruction'")
            text = item
        out.append(text)
    if not out:
        raise ValueError(f"{p} holds no instruction")
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry: ``"<instruction>" [retrieval.key=value ...] [--codebase PATH]``; 0 on success."""
    args = list(sys.argv[1:] if argv is None else argv)
    codebase: str | Path = DEFAULT_CODEBASE
    positional: list[str] = []
    overrides: list[str] = []
    paths: dict[str, str] = {}  # --file / --codebase, each followed by a path (or given as --opt=path)
    i = 0
    while i < len(args):
        arg = args[i]
        if arg in ("-h", "--help"):
            print(__doc__)
            return 0
        if arg in ("--file", "--codebase"):
            if i + 1 >= len(args):
                print(f"error: {arg} needs a path", file=sys.stderr)
                return 2
            paths[arg], i = args[i + 1], i + 2
            continue
        if arg.startswith(("--file=", "--codebase=")):
            opt, value = arg.split("=", 1)
            paths[opt] = value
        elif "=" in arg and not arg.startswith("-") and " " not in arg.split("=", 1)[0]:
            overrides.append(arg)
        elif arg.startswith("-"):
            print(f"error: unknown option {arg!r}", file=sys.stderr)
            return 2
        else:
            positional.append(arg)
        i += 1
    codebase = paths.get("--codebase", codebase)
    queries_file = paths.get("--file")
    one_query = queries_file is None and len(positional) == 1
    many_queries = queries_file is not None and not positional
    if not (one_query or many_queries):
        print('usage: python -m pipelines.retrieve ("<instruction>" | --file QUERIES) [retrieval.key=value ...] '
              "[--codebase PATH]", file=sys.stderr)
        return 2
    try:
        if queries_file is not None:
            results = run_many(read_queries(queries_file), parse_overrides(overrides), codebase)
        else:
            result = run(positional[0], parse_overrides(overrides), codebase)
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if queries_file is not None:
        for r in results:
            print(json.dumps(r))
    else:
        print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
