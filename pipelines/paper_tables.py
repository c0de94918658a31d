"""RoboMP²'s paper tables from our evaluation rows, the published figures beside ours.

Rendered by the report stage to ``reports/tables/robomp2_table<N>.md`` and ``.tex``:

- Table 1: agents x L1-L4 + Avg (oracle, ``ramp``, the perceptor variants ``robomp2`` (GCMP) and
  ``ramp_classical``, and the fixed-prompt baselines ``cap`` and ``i2a``);
- Table 3: the enriched test set (``ramp`` on the original vs the reworded instructions of the
  ``enrich`` stage, per task; RAMP's retrieval on both);
- Table 4: the retrieval ablations as success rates (and their retrieval top-1);
- Table 5: coarse scorer x lambda as success rates (the ``ramp_sweep_<scorer>_lam<lambda>`` runs);
- Table 6: the planner reading text only vs text + the prompt's images;
- Table 7 (success side): success per level with each perceptor.

Every cell of ours is a success rate (%) with its number of episodes and a 95% interval (Wilson
for a level; for Avg, the mean of the level rates as the paper averages, with the mean of the
levels' Wilson bounds). An agent with no rows is "not run"; a row that needs a language model and
has none is "not run (needs an LLM backend)", never a number from a stand-in. Published figures
(``pipelines/published/robomp2.yaml``) sit in their own columns, labelled with their setting.

Example:
    >>> cell = level_cell(17, 20)
    >>> cell.text()
    '85.0 [64.0, 94.8] n=20'
    >>> avg_cell([level_cell(9, 10), level_cell(5, 10)]).text()
    '70.0 [41.6, 87.3] n=20'
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd
import yaml

LEVELS = ("L1", "L2", "L3", "L4")
PUBLISHED = Path(__file__).with_name("published") / "robomp2.yaml"
NOT_RUN = "not run"
NEEDS_LLM = "not run (needs an LLM backend)"


@dataclass(frozen=True)
class Cell:
    """A success rate with its interval and count (``value`` None: nothing measured)."""

    value: float | None
    lo: float | None = None
    hi: float | None = None
    n: int = 0
    note: str = ""

    def text(self) -> str:
        if self.value is None:
            return self.note or "-"
        return f"{100 * self.value:.1f} [{100 * self.lo:.1f}, {100 * self.hi:.1f}] n={self.n}"


def level_cell(successes: int, n: int, level: float = 0.95) -> Cell:
    """A binomial success rate with its Wilson interval."""
    from pipelines.report import wilson

    if n <= 0:
        return Cell(None, note="-")
    lo, hi = wilson(successes, n, level)
    return Cell(successes / n, lo, hi, n)


def avg_cell(cells: Sequence[Cell], level: float = 0.95) -> Cell:
    """The mean of the level rates (the paper's Avg); its interval is the mean of the levels' Wilson
    bounds (conservative, and never of zero width at 0 % or 100 %)."""
    got = [c for c in cells if c.value is not None and c.n > 0]
    if not got:
        return Cell(None, note="-")
    k = len(got)
    return Cell(sum(c.value for c in got) / k, sum(c.lo for c in got) / k, sum(c.hi for c in got) / k,
                sum(c.n for c in got))


@dataclass
class Table:
    """A paper-style table: header, rows of cells (strings), a caption and notes."""

    number: str
    caption: str
    header: list[str]
    rows: list[list[str]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def markdown(self) -> str:
        out = [f"**Table {self.number}. {self.caption}**", "", "| " + " | ".join(self.header) + " |",
               "|" + "|".join(["---"] + ["---:"] * (len(self.header) - 1)) + "|"]
        out += ["| " + " | ".join(r) + " |" for r in self.rows]
        if self.notes:
            out += [""] + [f"- {n}" for n in self.notes]
        return "\n".join(out) + "\n"

    def latex(self) -> str:
        def esc(s: str) -> str:
            return re.sub(r"([_%&#$])", r"\\\1", s).replace("[", "{[}").replace("]", "{]}")

        out = ["\\begin{table}[t]", "\\centering", "\\small", f"\\begin{{tabular}}{{l{'r' * (len(self.header) - 1)}}}",
               "\\toprule", " & ".join(esc(h) for h in self.header) + " \\\\", "\\midrule"]
        out += [" & ".join(esc(c) for c in r) + " \\\\" for r in self.rows]
        out += ["\\bottomrule", "\\end{tabular}", f"\\caption{{{esc(self.caption)}}}"]
        if self.notes:
            out.append("% " + " | ".join(self.notes).replace("\n", " "))
        out.append("\\end{table}")
        return "\n".join(out) + "\n"


# ---------------------------------------------------------------------------- inputs


@dataclass
class Run:
    """One evaluated agent: its rows (infrastructure faults left out) and its description."""

    name: str
    df: pd.DataFrame
    description: dict
    llm_errors: int = 0

    def cells(self, levels: Sequence[str] = LEVELS, tasks: Sequence[str] | None = None,
              ci: float = 0.95) -> list[Cell]:
        d = self.df if tasks is None else self.df[self.df["task"].isin(tasks)]
        out = []
        for lv in levels:
            g = d[d["level"] == lv]
            out.append(level_cell(int(g["success"].sum()), len(g), ci))
        return out + [avg_cell(out, ci)]


def main_failure(run: Run | None, width: int = 70) -> str:
    """The commonest failure reason of a run and its share of the episodes ("-" when none failed), so a
    row at 0 says why (e.g. a perceptor that cannot name what a prompt image shows)."""
    if run is None or run.df.empty:
        return "-"
    failed = run.df[~run.df["success"].astype(bool)]
    if failed.empty:
        return "-"
    reasons = failed["outcome"].astype(str) + ": " + failed["reason"].astype(str).str.replace(
        r"^[a-z_]+: line \d+: ", "", regex=True).str.replace(r"\{[A-Za-z0-9_]+\}", "{...}", regex=True)
    top = reasons.value_counts()
    text = top.index[0] if len(top.index[0]) <= width else top.index[0][: width - 3] + "..."
    return f"{text} ({100 * top.iloc[0] / len(run.df):.0f}%)"


def load_runs(suite_root: Path) -> dict[str, Run]:
    """Every run under ``reports/eval/<suite>/<name>/`` (episodes.parquet + metrics.json)."""
    from pipelines.evaluation.episode import INFRA_OUTCOMES

    runs = {}
    for p in sorted(suite_root.glob("*/episodes.parquet")):
        df = pd.read_parquet(p)
        meta = json.loads((p.parent / "metrics.json").read_text()) if (p.parent / "metrics.json").exists() else {}
        infra = df["outcome"].isin(INFRA_OUTCOMES)
        runs[p.parent.name] = Run(p.parent.name, df[~infra], meta.get("agent_description") or {},
                                  int(infra.sum()))
    return runs


def published(path: Path = PUBLISHED) -> dict:
    """The published figures file (see its header)."""
    return yaml.safe_load(path.read_text()) if path.exists() else {}


def _pub_cols(pub: dict, key: str, cols: Sequence[str]) -> tuple[list[str], dict[str, list[str]]]:
    """Header and per-row cells of the published columns of one table (empty when not transcribed)."""
    rows = (pub.get(key) or {}).get("rows") or {}
    if not rows:
        return [], {}
    header = [f"paper {c}" for c in cols]
    return header, {k: [_num(v.get(c)) for c in cols] for k, v in rows.items()}


def _num(v) -> str:
    return "-" if v is None else f"{float(v):.1f}"


def _published_note(pub: dict, key: str) -> str:
    t = pub.get(key) or {}
    if t.get("rows"):
        return (f"Columns 'paper ...': the published figures ({t.get('source')}; {pub.get('setting')}): "
                "another simulator and other models, a reference point, not a result of ours.")
    return ("Published figures: not transcribed here (pipelines/published/robomp2.yaml has none for this table; "
            "see arXiv 2404.04929).")


def _who(run: Run | None) -> tuple[str, str]:
    if run is None:
        return "-", "-"
    d = run.description
    return str(d.get("backend", "scripted oracle")), str(d.get("perceptor", "ground truth"))


def _row(name: str, run: Run | None, missing: str, ci: float, levels: Sequence[str] = LEVELS,
         tasks: Sequence[str] | None = None) -> list[str]:
    backend, perceptor = _who(run)
    cells = run.cells(levels, tasks, ci) if run is not None else [Cell(None, note=missing)] * (len(levels) + 1)
    return [name, backend, perceptor] + [c.text() for c in cells]


# ---------------------------------------------------------------------------- tables

TABLE1_AGENTS = ("oracle", "ramp", "robomp2", "ramp_classical", "cap", "i2a")
TABLE4_AGENTS = (("ramp", "full RAMP"), ("ramp_no_coarse", "without coarse retrieval"),
                 ("ramp_no_rewriter", "without rewriter"), ("ramp_no_reorder", "without reorder"),
                 ("ramp_no_ramp", "without RAMP (random examples)"))
TABLE4_RETRIEVAL = {"ramp": "full", "ramp_no_coarse": "without_coarse", "ramp_no_rewriter": "without_rewriter",
                    "ramp_no_ramp": "without_ramp_random"}
TABLE7_PERCEPTORS = (("ramp", "ground truth"), ("ramp_classical", "classical (colour / shape heuristics)"),
                     ("robomp2", "GCMP (trained here)"))
SWEEP = re.compile(r"ramp_sweep_(?P<method>[a-z0-9]+)_lam(?P<lam>[0-9.]+)$")


def table1(runs: dict[str, Run], pub: dict, profile: str, ci: float) -> Table:
    head = ["agent", "backend", "perceptor", *LEVELS, "Avg", "main failure (% of episodes)"]
    pub_head, pub_rows = _pub_cols(pub, "table1", [*LEVELS, "Avg"])
    t = Table("1", f"Success rate (%) on suite vima per level, our agents (profile {profile}); each cell: rate "
              f"[{100 * ci:.0f}% interval] n=episodes.", head + pub_head)
    for name in TABLE1_AGENTS:
        extra = pub_rows.get(name, ["-"] * len(pub_head)) if pub_head else []
        label = name + (f" ({pub['table1']['rows'][name]['label']})" if name in pub_rows else "")
        t.rows.append(_row(label, runs.get(name), NOT_RUN, ci) + [main_failure(runs.get(name))] + extra)
    for r in ((pub.get("table1") or {}).get("published_only") or []) if pub_head else []:
        t.rows.append([f"{r['label']} (published only)", "-", "-"] + ["-"] * (len(LEVELS) + 2)
                      + [_num(r.get(c)) for c in [*LEVELS, "Avg"]])
    t.notes += ["Avg = mean of the level rates (as the paper averages); its interval = the mean of the levels' "
                "Wilson bounds.",
                "cap / i2a: one fixed prompt of 5 hand-picked examples, no retrieval; with the offline backend they "
                "execute the shown example that best matches the instruction (the backend column says so).",
                _published_note(pub, "table1")]
    return t


def table3(runs: dict[str, Run], enriched: dict | None, pub: dict, profile: str, ci: float) -> Table:
    head = ["task", "original instruction", "enriched instruction", "difference (points)",
            "retrieval top-1 original", "retrieval top-1 enriched"]
    t = Table("3", f"The enriched test set: success rate (%) of `ramp` on the original and on the reworded "
              f"instructions of the same episodes (profile {profile}); each cell: rate [{100 * ci:.0f}% Wilson] "
              "n=episodes, pooled over the task's levels.", head)
    base, enr = runs.get("ramp"), runs.get("ramp_enriched")
    tasks = list((enriched or {}).get("tasks") or [])
    if enr is not None and not tasks:
        tasks = list(dict.fromkeys(enr.df["task"]))
    retr = (enriched or {}).get("retrieval") or {}
    pairs = []
    for task in tasks:
        cells = []
        for run in (base, enr):
            if run is None:
                cells.append(Cell(None, note=NOT_RUN))
                continue
            g = run.df[run.df["task"] == task]
            if enr is not None and run is base:  # the same episodes as the enriched run
                g = g.merge(enr.df[enr.df["task"] == task][["task", "level", "seed"]], on=["task", "level", "seed"])
            cells.append(level_cell(int(g["success"].sum()), len(g), ci))
        pairs.append(cells)
        diff = "-" if None in (cells[0].value, cells[1].value) else f"{100 * (cells[1].value - cells[0].value):+.1f}"
        top = [f"{100 * retr[k]['per_task'][task]:.1f}" if task in (retr.get(k) or {}).get("per_task", {}) else "-"
               for k in ("original", "enriched")]
        t.rows.append([task, cells[0].text(), cells[1].text(), diff, *top])
    if pairs:
        avg = [avg_cell([p[k] for p in pairs], ci) for k in (0, 1)]
        diff = "-" if None in (avg[0].value, avg[1].value) else f"{100 * (avg[1].value - avg[0].value):+.1f}"
        top = [f"{100 * retr[k]['top1']:.1f}" if k in retr else "-" for k in ("original", "enriched")]
        t.rows.append(["Avg", avg[0].text(), avg[1].text(), diff, *top])
    if enriched:
        t.notes.append(f"{enriched.get('changed')} of {enriched.get('episodes')} instructions reworded "
                       f"({', '.join(f'{k}: {v}' for k, v in (enriched.get('methods') or {}).items())}); "
                       "retrieval top-1: a program of the episode's task ranked first (%).")
    t.notes += ["Avg = mean of the task rates; its interval = the mean of the tasks' Wilson bounds.",
                _published_note(pub, "table3")]
    return t


def table4(runs: dict[str, Run], index: dict | None, pub: dict, profile: str, ci: float) -> Table:
    head = ["variant", "backend", "perceptor", *LEVELS, "Avg", "retrieval top-1"]
    t = Table("4", f"RAMP ablations as success rates (%) on suite vima per level (profile {profile}); each cell: "
              f"rate [{100 * ci:.0f}% interval] n=episodes; retrieval top-1 from the index stage.", head)
    abl = (index or {}).get("ablations") or {}
    for name, label in TABLE4_AGENTS:
        key = TABLE4_RETRIEVAL.get(name)
        top = f"{100 * abl[key]['top1']:.1f}" if key in abl else "-"
        t.rows.append(_row(f"{label} (`{name}`)", runs.get(name), NOT_RUN, ci) + [top])
    t.notes += ["Reorder changes only the order of the examples in the prompt: with the offline backend (which "
                "executes the top-ranked example) it cannot change a result, so its row equals the full one.",
                _published_note(pub, "table4")]
    return t


def table5(runs: dict[str, Run], index: dict | None, pub: dict, profile: str, ci: float,
           default: tuple[str, float] = ("tfidf", 0.25)) -> Table:
    head = ["coarse scorer", "lambda", *LEVELS, "Avg", "retrieval top-1"]
    t = Table("5", f"Coarse scorer x lambda (final = lambda x coarse + (1 - lambda) x fine) as success rates (%) "
              f"of RAMP on suite vima (profile {profile}); each cell: rate [{100 * ci:.0f}% interval] n=episodes.",
              head)
    found: dict[tuple[str, float], Run] = {}
    for name, run in runs.items():
        m = SWEEP.match(name)
        if m:
            found[(m["method"], float(m["lam"]))] = run
    episodes = set()
    for run in found.values():
        episodes |= set(zip(run.df["task"], run.df["level"], run.df["seed"], strict=True))
    if "ramp" in runs:
        found.setdefault(default, runs["ramp"])
    for (method, lam), run in sorted(found.items()):
        if episodes:  # the same episodes in every row (`ramp` itself ran more seeds)
            keys = pd.Series(list(zip(run.df["task"], run.df["level"], run.df["seed"], strict=True)),
                             index=run.df.index)
            run = Run(run.name, run.df[keys.isin(episodes)], run.description)
        cells = run.cells(LEVELS, None, ci)
        retr = (index or {}).get("lambda", {}).get(f"{lam:g}") if method == default[0] else None
        top = f"{100 * retr['top1']:.1f}" if retr else "-"
        t.rows.append([method, f"{lam:g}", *[c.text() for c in cells], top])
    if not found:
        t.rows.append([NOT_RUN, "-", *["-"] * (len(LEVELS) + 1), "-"])
    t.notes += [f"Runs: `ramp_sweep_<scorer>_lam<lambda>` (dvc.yaml's evaluate_sweep) and `ramp` "
                f"({default[0]}, lambda {default[1]:g}), every row on the sweep's episodes (sweep.episodes seeds "
                "per task and level).",
                "Retrieval top-1 of the full pipeline per lambda (index stage, TF-IDF coarse scorer); '-' where not "
                "measured.", _published_note(pub, "table5")]
    return t


def table6(runs: dict[str, Run], pub: dict, profile: str, ci: float) -> Table:
    head = ["planner input", "agent", "backend", *LEVELS, "Avg"]
    t = Table("6", f"The planner reading the text prompt only vs text + the prompt's images: success rate (%) on "
              f"suite vima (profile {profile}); each cell: rate [{100 * ci:.0f}% interval] n=episodes.", head)
    for label, name in (("text only", "ramp"), ("text + prompt images", "ramp_multimodal")):
        run = runs.get(name)
        missing = NEEDS_LLM if name == "ramp_multimodal" else NOT_RUN
        row = _row(name, run, missing, ci)
        t.rows.append([label, row[0], row[1], *row[3:]])
    t.notes += ["The offline backend executes retrieved programs and reads no image, so the multimodal row needs a "
                "real model (agent=ramp_multimodal llm=openai); without one it is not run, never copied from the "
                "text-only row.", _published_note(pub, "table6")]
    return t


def table7(runs: dict[str, Run], gcmp: dict | None, pub: dict, profile: str, ci: float) -> Table:
    head = ["perceptor", "agent", *LEVELS, "Avg", "main failure (% of episodes)"]
    t = Table("7", f"What perception costs the planner: success rate (%) of RAMP on suite vima per level with each "
              f"perceptor (profile {profile}); each cell: rate [{100 * ci:.0f}% interval] n=episodes.", head)
    for name, label in TABLE7_PERCEPTORS:
        run = runs.get(name)
        missing = NOT_RUN + (" (needs models/gcmp: stage train_gcmp)" if name == "robomp2" else "")
        row = _row(name, run, missing, ci)
        t.rows.append([label, name, *row[3:], main_failure(run)])
    if gcmp:
        t.notes.append("The detection side (mAP of GCMP per split, kind and IoU) is in models/gcmp/metrics.json "
                       "(its headline: reports/metrics/gcmp.json).")
    t.notes.append(_published_note(pub, "table7"))
    return t


def render_all(eval_root: Path, tables_dir: Path, profile: str, ci: float = 0.95, index: dict | None = None,
               enriched: dict | None = None, gcmp: dict | None = None, pub: dict | None = None) -> list[Table]:
    """Write every RoboMP² table of the vima runs under ``eval_root`` (md + tex); returns them."""
    from pipelines.report import _write

    runs = load_runs(eval_root / "vima")
    pub = published() if pub is None else pub
    tables = [table1(runs, pub, profile, ci), table3(runs, enriched, pub, profile, ci),
              table4(runs, index, pub, profile, ci), table5(runs, index, pub, profile, ci),
              table6(runs, pub, profile, ci), table7(runs, gcmp, pub, profile, ci)]
    for t in tables:
        _write(tables_dir / f"robomp2_table{t.number}.md", t.markdown())
        _write(tables_dir / f"robomp2_table{t.number}.tex", t.latex())
    return tables
