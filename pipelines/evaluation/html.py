"""The static HTML report, ``reports/index.html``: every table and figure of the report stage, and
per task a strip of key frames from one success and one failure.

Plain HTML and CSS (no script, nothing fetched from the network), images linked by relative
path, so the page opens from disk, from a copied ``reports/`` folder or from DVC's cache.

Example:
    >>> import pandas as pd, tempfile, pathlib
    >>> page = HtmlReport("Results")
    >>> page.section("vima")
    >>> page.table(pd.DataFrame({"L1": [100.0]}, index=["oracle"]), "success (%)")
    >>> out = pathlib.Path(tempfile.mkdtemp()) / "index.html"
    >>> page.write(out)
    >>> "<table" in out.read_text() and "success (%)" in out.read_text()
    True
"""

from __future__ import annotations

import html
import os
from pathlib import Path

import pandas as pd

CSS = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1200px; color: #222; }
h1 { font-size: 1.6em; } h2 { border-bottom: 1px solid #ccc; padding-top: 0.6em; } h3 { margin-top: 1.4em; }
table { border-collapse: collapse; margin: 0.5em 0 1em; font-size: 0.85em; }
th, td { border: 1px solid #ddd; padding: 2px 6px; text-align: right; }
th:first-child, td:first-child { text-align: left; }
caption { caption-side: top; text-align: left; font-size: 0.9em; color: #555; padding-bottom: 4px; }
figure { margin: 0.4em 0 1em; } figcaption { font-size: 0.8em; color: #555; }
img { max-width: 100%; image-rendering: pixelated; }
.strip img { height: 64px; max-width: none; } .strip { overflow-x: auto; }
.pair { display: grid; grid-template-columns: 1fr 1fr; gap: 1em; }
.wide { overflow-x: auto; }
details { margin: 0.5em 0 1em; } pre { font-size: 0.8em; background: #f6f6f6; padding: 0.6em; overflow-x: auto; }
"""


class HtmlReport:
    """Builds the page piece by piece (headings, tables, figures, key-frame pairs), then writes it."""

    def __init__(self, title: str, note: str = ""):
        self.title, self.parts = title, [f"<h1>{html.escape(title)}</h1>"]
        if note:
            self.parts.append(f"<p>{html.escape(note)}</p>")

    def section(self, text: str, level: int = 2) -> None:
        self.parts.append(f"<h{level}>{html.escape(text)}</h{level}>")

    def paragraph(self, text: str) -> None:
        self.parts.append(f"<p>{html.escape(text)}</p>")

    def table(self, df: pd.DataFrame, caption: str, digits: int = 1) -> None:
        body = df.to_html(float_format=lambda v: f"{v:.{digits}f}", na_rep="-", border=0, escape=True)
        body = body.replace('<table class="dataframe">', f"<table><caption>{html.escape(caption)}</caption>", 1)
        self.parts.append(f'<div class="wide">{body}</div>')  # a wide table scrolls, the page does not

    def preformatted(self, text: str, summary: str) -> None:
        self.parts.append(f"<details><summary>{html.escape(summary)}</summary><pre>{html.escape(text)}</pre></details>")

    def figure(self, path: Path, caption: str, root: Path, css: str = "") -> None:
        rel = os.path.relpath(path, root)
        self.parts.append(f'<figure class="{css}"><img src="{html.escape(rel)}" alt="{html.escape(caption)}">'
                          f"<figcaption>{html.escape(caption)}</figcaption></figure>")

    def pair(self, figures: list[tuple[Path, str]], root: Path) -> None:
        """Side-by-side strips (one success, one failure)."""
        self.parts.append('<div class="pair">')
        for path, caption in figures:
            self.figure(path, caption, root, css="strip")
        self.parts.append("</div>")

    def write(self, path: Path) -> None:
        text = (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
                f"<title>{html.escape(self.title)}</title><style>{CSS}</style></head><body>\n"
                + "\n".join(self.parts) + "\n</body></html>\n")
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
        tmp.write_text(text)
        os.replace(tmp, path)


def keyframe_examples(run_dir: Path, rows: pd.DataFrame, task_order: list[str]) -> dict[str, list[tuple[Path, str]]]:
    """Per task: the key-frame strip of its first recorded success and first recorded failure."""
    strips = {}
    for p in sorted((run_dir / "keyframes").glob("*.png")):
        parts = p.stem.split("__")
        if len(parts) == 3 and parts[2].isdigit():
            strips[(parts[0], parts[1], int(parts[2]))] = p
    out: dict[str, list[tuple[Path, str]]] = {}
    for task in task_order:
        shown = []
        for want in (True, False):
            hit = rows[(rows["task"] == task) & (rows["success"] == want)]
            for r in hit.itertuples():
                key = (r.task, r.level, int(r.seed))
                if key in strips:
                    what = "success" if want else f"{r.outcome}: {str(r.reason)[:120]}"
                    shown.append((strips[key], f"{r.task} / {r.level} / seed {r.seed}: score {r.score:.2f}, {what}"))
                    break
        if shown:
            out[task] = shown
    return out
