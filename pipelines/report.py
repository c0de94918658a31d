"""Stage `report`: paper-style tables and figures from the evaluation rows.

For every (suite, agent) under ``reports/eval/<suite>/<agent>/episodes.parquet`` it renders the
RoboMP² paper's Table 8 layout (tasks as columns, levels as rows, each level's average in the
last column) to ``reports/tables/<suite>_<agent>.md`` and ``.tex`` (for a partial-credit suite
such as ravens the mean score x 100 comes first, success beside it), a long table with
confidence intervals (``<suite>_<agent>_ci.md``: Wilson for success, Student-t for the mean
score) so that small-sample numbers are not over-read, a heat-map figure
``reports/figures/eval/<suite>_<agent>.png`` and ``agents.md`` (one section per suite).
Every table states the profile, the agent and the number
of episodes behind each cell.

Commands:
    python -m pipelines.report
    python -m pipelines.report report.agents=[oracle]

Example:
    >>> wilson(9, 10)
    (0.5958, 0.9821)
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Sequence
from pathlib import Path

import pandas as pd
from omegaconf import DictConfig

from pipelines.config import repo_path, stage_main

log = logging.getLogger("pipelines.report")


def wilson(successes: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion (rounded to 4 places)."""
    if n <= 0:
        return (0.0, 1.0)
    from statistics import NormalDist

    z = NormalDist().inv_cdf(0.5 + level / 2)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (round(max(0.0, centre - half), 4), round(min(1.0, centre + half), 4))


_abs = repo_path  # one definition: pipelines.config.repo_path


def task_level_table(df: pd.DataFrame, task_order: Sequence[str], level_order: Sequence[str],
                     column: str = "success") -> pd.DataFrame:
    """Mean of ``column`` (success, or the partial-credit score) x 100, levels x tasks (NaN where
    a task is not part of a level), + Avg."""
    rates = df.groupby(["level", "task"])[column].mean().mul(100).unstack("task")
    tasks = [t for t in task_order if t in rates.columns]
    levels = [lv for lv in level_order if lv in rates.index]
    table = rates.reindex(index=levels, columns=tasks)
    table["Avg"] = table.mean(axis=1, skipna=True)
    return table


def mean_interval(values: Sequence[float], level: float = 0.95) -> tuple[float, float]:
    """Student-t interval of a mean score in [0, 1] (clipped; a single value or a constant
    sample gives a zero-width interval at the value).

    Example:
        >>> mean_interval([0.5, 1.0, 1.0, 0.75])
        (0.4316, 1.0)
    """
    import numpy as np
    from scipy import stats

    x = np.asarray(list(values), dtype=float)
    if len(x) == 0:
        return (0.0, 1.0)
    m = float(x.mean())
    if len(x) < 2 or float(x.std()) == 0.0:
        return (round(m, 4), round(m, 4))
    half = float(stats.t.ppf(0.5 + level / 2, len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x)))
    return (round(max(0.0, m - half), 4), round(min(1.0, m + half), 4))


def _fmt(v: float) -> str:
    return "-" if pd.isna(v) else f"{v:.1f}"


def to_markdown(table: pd.DataFrame, caption: str, numbered: dict[str, int], level_label: str = "level") -> str:
    cols = list(table.columns)
    head = f"| {level_label.capitalize()} | " + " | ".join(str(numbered.get(c, c)) for c in cols) + " |"
    sep = "|---|" + "---:|" * len(cols)
    lines = [f"**{caption}**", "", head, sep]
    for lv, row in table.iterrows():
        lines.append(f"| {lv} | " + " | ".join(_fmt(row[c]) for c in cols) + " |")
    key = ", ".join(f"{n} = {t}" for t, n in numbered.items() if t in cols)
    lines += ["", f"Columns: {key}."]
    return "\n".join(lines) + "\n"


def to_latex(table: pd.DataFrame, caption: str, numbered: dict[str, int], level_label: str = "level") -> str:
    cols = list(table.columns)
    spec = "l" + "r" * len(cols)
    lines = ["\\begin{table}[t]", "\\centering", "\\small", f"\\begin{{tabular}}{{{spec}}}", "\\toprule",
             f"{level_label.capitalize()} & " + " & ".join(str(numbered.get(c, c)) for c in cols) + " \\\\",
             "\\midrule"]
    for lv, row in table.iterrows():
        lines.append(f"{lv} & " + " & ".join(_fmt(row[c]) for c in cols) + " \\\\")
    esc = caption.replace("_", "\\_").replace("%", "\\%")
    lines += ["\\bottomrule", "\\end{tabular}", f"\\caption{{{esc}}}", "\\end{table}"]
    return "\n".join(lines) + "\n"


def ci_table(df: pd.DataFrame, level_ci: float, task_order: Sequence[str] = (), partial_credit: bool = False,
             level_label: str = "level") -> str:
    """Long table, one row per (task, level) in suite order, with the Wilson interval of the
    success rate (and, for partial-credit suites, the mean score x 100 with its t interval)."""
    head = f"| task | {level_label} | episodes | "
    if partial_credit:
        lines = [head + "mean score x100 | 95% CI | success % | Wilson CI % |", "|---|---|---:|---:|---|---:|---|"]
    else:
        lines = [head + "success % | Wilson CI % |", "|---|---|---:|---:|---|"]
    rank = {t: k for k, t in enumerate(task_order)}
    groups = sorted(df.groupby(["task", "level"]), key=lambda kv: (rank.get(kv[0][0], len(rank)), kv[0]))
    for (task, level), g in groups:
        k, n = int(g["success"].sum()), len(g)
        lo, hi = wilson(k, n, level_ci)
        success = f"{100 * k / n:.1f} | [{100 * lo:.1f}, {100 * hi:.1f}]"
        if partial_credit:
            slo, shi = mean_interval(g["score"], level_ci)
            score = f"{100 * g['score'].mean():.1f} | [{100 * slo:.1f}, {100 * shi:.1f}]"
            lines.append(f"| {task} | {level} | {n} | {score} "
                         f"| {success} |")
        else:
            lines.append(f"| {task} | {level} | {n} | {success} |")
    return "\n".join(lines) + "\n"


def heatmap(table: pd.DataFrame, path: Path, title: str, numbered: dict[str, int], label: str = "success %") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    data = table.to_numpy(dtype=float)
    fig, ax = plt.subplots(figsize=(1.0 + 0.55 * data.shape[1], 1.2 + 0.5 * data.shape[0]))
    im = ax.imshow(np.ma.masked_invalid(data), vmin=0, vmax=100, cmap="viridis", aspect="auto")
    ax.set_xticks(range(data.shape[1]), [str(numbered.get(c, c)) for c in table.columns])
    ax.set_yticks(range(data.shape[0]), list(table.index))
    for (r, c), v in np.ndenumerate(data):
        if not np.isnan(v):
            ax.text(c, r, f"{v:.0f}", ha="center", va="center", fontsize=7,
                    color="white" if v < 60 else "black")
    ax.set_title(title, fontsize=9)
    fig.colorbar(im, ax=ax, fraction=0.03, label=label)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    os.replace(tmp, path)


def _write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


def find_runs(eval_root: Path) -> list[tuple[str, str]]:
    """The (suite, agent) pairs with rows under ``eval_root/<suite>/<agent>/episodes.parquet``."""
    return sorted((p.parent.parent.name, p.parent.name) for p in eval_root.glob("*/*/episodes.parquet"))


def render_run(df: pd.DataFrame, suite_name: str, agent: str, meta: dict, rc: DictConfig, profile: str,
               page=None, run_dir: Path | None = None, html_root: Path | None = None) -> dict:
    """One (suite, agent)'s tables and heat map (and its part of the HTML ``page``); returns its
    summary entry."""
    from pipelines.evaluation.episode import INFRA_OUTCOMES
    from pipelines.tasks import load_suite

    suite = load_suite(suite_name)
    infra = df["outcome"].isin(INFRA_OUTCOMES)  # LLM endpoint failures: not the agent's, left out
    n_infra = int(infra.sum())
    df = df[~infra]
    if df.empty:
        raise ValueError(f"{suite_name}/{agent}: every episode ended in an infrastructure fault ({n_infra} llm_error); "
                         "rerun the evaluation when the endpoint is back")
    order = suite.task_order  # benchmark numbering
    numbered = {t: k + 1 for k, t in enumerate(order)}
    partial = suite.scoring == "partial_credit"
    label = suite.level_label
    n = df.groupby(["task", "level"]).size()
    counts = f"{int(n.min())}-{int(n.max())}" if n.min() != n.max() else f"{int(n.min())}"
    cells = f"{counts} episodes per cell"
    if n_infra:
        cells += f" ({n_infra} more lost to LLM endpoint failures, outcome llm_error, left out)"
    stem = f"{suite_name}_{agent}"
    tables, figures = _abs(rc.tables_dir), _abs(rc.figures_dir)
    success = task_level_table(df, order, suite.level_names(), "success")
    success_caption = (f"Success rate (%) of agent `{agent}` on suite `{suite_name}` per task and {label}; "
                       f"profile {profile}; {cells}; Avg = mean over the {label}'s tasks.")
    md = to_markdown(success, success_caption, numbered, label)
    tex = to_latex(success, success_caption, numbered, label)
    headline = success
    if partial:
        score = task_level_table(df, order, suite.level_names(), "score")
        score_caption = (f"Mean score (partial credit x 100) of agent `{agent}` on suite `{suite_name}` per task and "
                         f"{label}; profile {profile}; {cells}; Avg = mean over the {label}'s tasks.")
        md = to_markdown(score, score_caption, numbered, label) + "\n" + md
        tex = to_latex(score, score_caption, numbered, label) + "\n" + tex
        headline = score
    _write(tables / f"{stem}.md", md)
    _write(tables / f"{stem}.tex", tex)
    _write(tables / f"{stem}_ci.md", f"**{score_caption if partial else success_caption}**\n\n" +
           ci_table(df, float(rc.ci_level), order, partial, label))
    heatmap(headline, figures / f"{stem}.png", f"{agent} on {suite_name} ({profile}, {int(n.min())} ep/cell)",
            numbered, "mean score x100" if partial else "success %")
    entry = {"suite": suite_name, "scoring": suite.scoring, "level_label": label,
             "level_avg": {lv: round(float(v), 2) for lv, v in success["Avg"].items()},
             "episodes": int(len(df)), "llm_errors": n_infra,
             "success_rate": round(float(df["success"].mean()), 4),
             "description": meta.get("agent_description", {"agent": agent})}
    if partial:
        entry["level_score_avg"] = {lv: round(float(v), 2) for lv, v in headline["Avg"].items()}
    if page is not None:
        _page_run(page, df, suite, agent, numbered, score_caption if partial else success_caption,
                  headline, success if partial else None, success_caption, figures / f"{stem}.png", run_dir,
                  html_root or tables.parent)
    return entry


def _page_run(page, df, suite, agent, numbered, caption, headline, success, success_caption, heat, run_dir,
              root: Path) -> None:
    """One (suite, agent)'s part of the HTML page: its tables, heat map and key-frame pairs."""
    from pipelines.evaluation.html import keyframe_examples

    page.section(f"{suite.name} / {agent}", 3)
    def named(t: pd.DataFrame) -> pd.DataFrame:
        t = t.rename(columns={c: f"{numbered[c]} {c}" for c in t.columns if c in numbered})
        t.columns.name, t.index.name = suite.level_label, None  # the label sits in the corner cell
        return t

    page.table(named(headline), caption)
    if success is not None:
        page.table(named(success), success_caption)
    page.figure(heat, f"heat map: {agent} on {suite.name}", root)
    examples = keyframe_examples(run_dir, df, suite.task_order) if run_dir is not None else {}
    if examples:
        page.paragraph("Key frames (top camera at reset and after every action) of one success and one failure "
                       "per task, where the recorded seeds have them:")
        for pairs in examples.values():
            page.pair(pairs, root)



def run(cfg: DictConfig) -> dict:
    """Render every (suite, agent)'s tables and figure; returns per-suite, per-agent averages."""
    rc = cfg.report
    eval_root = _abs(rc.eval_root)
    found = find_runs(eval_root)
    agents = {a for _, a in found}
    wanted = found if rc.agents in (None, "all") else [(s, a) for s, a in found if a in set(rc.agents)]
    missing = [] if rc.agents in (None, "all") else [a for a in rc.agents if a not in agents]
    if missing or not wanted:
        raise FileNotFoundError(f"no evaluation rows for {missing or 'any agent'} under {eval_root}/<suite>/<agent>/ "
                                f"(found: {[f'{s}/{a}' for s, a in found]}); run `python -m pipelines.evaluate` first")
    from pipelines.evaluation.html import HtmlReport

    html_path = _abs(rc.get("html") or "reports/index.html")
    page = HtmlReport("pipelines: evaluation report",
                      f"Generated by the report stage from {eval_root}; every table names its profile, agent and "
                      "episode counts.")
    summary: dict = {"suites": {}}
    current_suite = None
    for suite_name, agent in wanted:
        run_dir = eval_root / suite_name / agent
        df = pd.read_parquet(run_dir / "episodes.parquet")
        if df.empty:
            raise ValueError(f"{run_dir / 'episodes.parquet'} has no rows")
        stray = sorted(set(df["suite"]) - {suite_name})
        if stray:
            raise ValueError(f"{run_dir / 'episodes.parquet'} holds rows of suite(s) {stray}, not only {suite_name!r}")
        meta = json.loads((run_dir / "metrics.json").read_text()) if (run_dir / "metrics.json").exists() else {}
        profile = meta.get("profile", cfg.get("profile", "default"))
        if suite_name != current_suite:
            page.section(f"Suite {suite_name}")
            current_suite = suite_name
        entry = render_run(df, suite_name, agent, meta, rc, profile, page, run_dir, html_path.parent)
        summary["suites"].setdefault(suite_name, {})[agent] = entry
        log.info("%s / %s: %s", suite_name, agent, entry.get("level_score_avg", entry["level_avg"]))
    tables = _abs(rc.tables_dir)
    agents_md = agents_table(summary["suites"])
    _write(tables / "agents.md", agents_md)
    page.section("All agents")
    page.preformatted(agents_md, "agents.md (per suite: level averages, backend, perceptor)")
    index_path = _abs(rc.index_metrics) if rc.get("index_metrics") else None
    if index_path is not None and index_path.exists():
        retrieval_md = retrieval_tables(json.loads(index_path.read_text()))
        _write(tables / "retrieval.md", retrieval_md)
        summary["retrieval"] = str(tables / "retrieval.md")
        page.section("Retrieval (RoboMP² Tables 4-5)")
        page.preformatted(retrieval_md, "retrieval.md")
    from pipelines import multireact_tables

    mr = multireact_tables.render(eval_root, tables, cfg.get("profile", "default"), float(rc.ci_level))
    if mr is not None:
        summary["multireact_table"] = str(tables / "multireact.md")
        page.section("MultiReAct's Table 1 (ours beside the published figures)")
        frame = pd.DataFrame(mr.rows, columns=mr.header).set_index(mr.header[0])
        frame.index.name = None
        page.table(frame, f"Table {mr.number}. {mr.caption}")
        for note in mr.notes:
            page.paragraph(note)
    paper = paper_tables(cfg, eval_root, tables, summary)
    if paper:
        page.section("RoboMP² paper tables (ours beside the published figures)")
        for t in paper:
            frame = pd.DataFrame(t.rows, columns=t.header).set_index(t.header[0])
            frame.index.name = None
            page.table(frame, f"Table {t.number}. {t.caption}")
            for note in t.notes:
                page.paragraph(note)
    curves = sorted((html_path.parent / "figures").glob("*_learning_curve.png"))
    if curves:  # the model stages' figures, where they have been made
        page.section("Models: learning curves")
        for c in curves:
            page.figure(c, c.stem.replace("_", " "), html_path.parent)
    page.write(html_path)
    summary["html"] = str(html_path)
    _write(_abs(rc.summary), json.dumps(summary, indent=1) + "\n")
    return summary


def paper_tables(cfg: DictConfig, eval_root: Path, tables: Path, summary: dict) -> list:
    """RoboMP²'s Tables 1, 3-7 (:mod:`pipelines.paper_tables`) when vima runs exist; [] otherwise."""
    from pipelines import paper_tables as pt

    if not (eval_root / "vima").is_dir():
        return []
    rc = cfg.report

    def read(key: str) -> dict | None:
        path = rc.get(key)
        return json.loads(_abs(path).read_text()) if path and _abs(path).exists() else None

    out = pt.render_all(eval_root, tables, cfg.get("profile", "default"), float(rc.ci_level),
                        index=read("index_metrics"), enriched=read("enriched_metrics"), gcmp=read("gcmp_metrics"))
    summary["robomp2_tables"] = [str(tables / f"robomp2_table{t.number}.md") for t in out]
    return out


def agents_table(suites: dict) -> str:
    """Per suite, one row per agent: each level's average (mean score for partial-credit
    suites, with success beside it) and what produced it."""
    out = []
    for suite_name, agents in suites.items():
        partial = any(a.get("scoring") == "partial_credit" for a in agents.values())
        levels = list(dict.fromkeys(lv for a in agents.values() for lv in a["level_avg"]))
        what = "mean score x100 (success %)" if partial else "success rate (%)"
        label = next(iter(agents.values())).get("level_label", "level")
        out += [f"**Average {what} per {label}, all agents (suite {suite_name}).**", "",
                "| agent | " + " | ".join(levels) + " | episodes | llm errors | backend | perceptor |",
                "|---|" + "---:|" * len(levels) + "---:|---:|---|---|"]
        for name, a in agents.items():
            d = a.get("description", {})
            if partial:
                nan = float("nan")
                cells = [f"{_fmt(a['level_score_avg'].get(lv, nan))} ({_fmt(a['level_avg'].get(lv, nan))})"
                         for lv in levels]
            else:
                cells = [_fmt(a["level_avg"].get(lv, float("nan"))) for lv in levels]
            backend = d.get("backend", "scripted oracle")
            out.append(f"| {name} | " + " | ".join(cells) + f" | {a['episodes']} | {a.get('llm_errors', 0)} | {backend}"
                       f" | {d.get('perceptor', 'ground truth')} |")
        out.append("")
    return "\n".join(out)


def retrieval_tables(m: dict) -> str:
    """The paper's Tables 4 (coarse scorer) and 5 (lambda), plus the retrieval ablations."""
    q = m.get("queries", 0)
    out = [f"**Retrieval accuracy (%) over {q} suite instructions, {m.get('programs')} programs: "
           "is a program of the episode's task ranked first (top-1) / returned (top-k)?**", "",
           "| coarse scorer | top-1 | top-k |", "|---|---:|---:|"]
    for name, r in m.get("coarse", {}).items():
        out.append(f"| {name} | {100 * r['top1']:.1f} | {100 * r['topk']:.1f} |")
    out += ["", "| lambda (final = lambda * coarse + (1 - lambda) * fine) | top-1 | top-k |", "|---|---:|---:|"]
    for lam, r in m.get("lambda", {}).items():
        out.append(f"| {lam} | {100 * r['top1']:.1f} | {100 * r['topk']:.1f} |")
    out += ["", "| retrieval ablation | top-1 | top-k |", "|---|---:|---:|"]
    for name, r in m.get("ablations", {}).items():
        out.append(f"| {name} | {100 * r['top1']:.1f} | {100 * r['topk']:.1f} |")
    return "\n".join(out) + "\n"



def sweep_name(method: str, lam: float) -> str:
    """A sweep run's headline name: ``tfidf_lam50`` for scorer tfidf, lambda 0.5 (DVC splits names on dots)."""
    return f"{method}_lam{round(100 * float(lam))}"


def headline(cfg: DictConfig, summary: dict):
    """``sweep.<scorer>_lam<100 lambda>``: the success rate (all episodes) of each retrieval-sweep run that the
    report found (RoboMP² Tables 4-5 as success; the sweep runs have no headline of their own). Every table
    and per-agent summary: ``report.summary``."""
    from pipelines.headline import Headline, rnd
    from pipelines.paper_tables import SWEEP

    numbers = {}
    for agent, entry in sorted(summary["suites"].get("vima", {}).items()):
        m = SWEEP.match(agent)
        if m:
            numbers[sweep_name(m["method"], float(m["lam"]))] = rnd(entry["success_rate"])
    return Headline(cfg.report.get("headline") if numbers else None, "sweep", numbers)


def main(argv: Sequence[str] | None = None) -> int:
    return stage_main(run, argv, headline=headline)


if __name__ == "__main__":
    raise SystemExit(main())
