"""MultiReAct's Table 1 from our ravens rows: tasks x agents, the published figures beside ours.

Rendered by the report stage to ``reports/tables/multireact.md`` and ``.tex``. Rows are the
ravens tasks (in the suite's order) and Avg; columns are the agents of the paper's Table 1 and
its section 3.3 (``cliport_gt``, ``multireact_il``, ``cap``, ``react_cap``, ``multireact_cap``,
``multireact_cap_no_reward``, ``multireact_cap_demo_gt`` (a perfect captioner: the demonstration's
expert sub-instructions), ``multireact_cap_gt``). Each of our cells is the mean score x 100
(the suite's partial credit) with its 95% interval (the wider of Student-t and Wilson at the mean)
and the number of episodes (both splits pooled); an agent with no rows is "not run". Beside them:

- "reward effect": ``multireact_cap`` minus ``multireact_cap_no_reward`` per task (the same learned
  captions and actor, with and without the learned reward's retries), the issue's "with vs without
  the reward" difference;
- the published figures (``pipelines/published/multireact.yaml``) in columns labelled "paper ...".

Every agent's planner backend is named under the table. Beside it, ``multireact_compute.md``: per
agent with traces, the compute of an episode outside the simulator (the sum of its trace steps'
``compute_s``: planner, captioner, reward, actor; one process, one core) against the issue's 2 s.

Example:
    >>> mean_cell([1.0, 0.5, 0.75, 1.0]).text()
    '81.2 [30.1, 100.0] n=4'
    >>> compute_row("a", [0.5, 1.0, 3.0], budget_s=2.0)
    ['a', '3', '1.50', '2.80', '3.00', '66.7%']
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import yaml

from pipelines.paper_tables import NOT_RUN, Cell, Run, Table, load_runs

COMPUTE_BUDGET_S = 2.0  # the bound on one MultiReAct episode's compute outside the simulator
AGENTS = ("cliport_gt", "multireact_il", "cap", "react_cap", "multireact_cap", "multireact_cap_no_reward",
          "multireact_cap_demo_gt", "multireact_cap_gt")
#: the "reward effect" column: (with the reward, without it)
REWARD_PAIR = ("multireact_cap", "multireact_cap_no_reward")
PUBLISHED = Path(__file__).with_name("published") / "multireact.yaml"


def mean_cell(scores: Sequence[float], ci: float = 0.95) -> Cell:
    """A mean partial-credit score in [0, 1] with the wider of its Student-t interval and the Wilson
    interval at the mean (a [0, 1] score's variance is at most m(1 - m), and a sample that happens to
    be constant, all 1.0 or all 0.0, must not claim a zero-width interval)."""
    from pipelines.report import mean_interval, wilson

    x = [float(v) for v in scores]
    if not x:
        return Cell(None, note="-")
    m = sum(x) / len(x)
    tlo, thi = mean_interval(x, ci)
    wlo, whi = wilson(round(m * len(x)), len(x), ci)
    return Cell(m, min(tlo, wlo), max(thi, whi), len(x))


def _task_cell(run: Run | None, task: str, ci: float) -> Cell:
    if run is None:
        return Cell(None, note=NOT_RUN)
    return mean_cell(run.df.loc[run.df["task"] == task, "score"].tolist(), ci)


def table1(runs: dict[str, Run], tasks: Sequence[str], pub: dict, profile: str, ci: float = 0.95) -> Table:
    """The table (see the module docstring)."""
    prows = ((pub.get("table1") or {}).get("rows") or {})
    present = [a for a in AGENTS if a in runs]
    pub_cols = [a for a in AGENTS if a in prows]
    head = ["task", *AGENTS, f"reward effect ({REWARD_PAIR[0]} - {REWARD_PAIR[1]})",
            *[f"paper {prows[a].get('label', a)}" for a in pub_cols]]
    t = Table("1 (MultiReAct)", f"Mean score x100 on suite ravens per task (profile {profile}); each cell: mean "
              f"[{100 * ci:.0f}% interval: the wider of Student-t and Wilson] n=episodes, both splits pooled.", head)
    cells: dict[str, list[Cell]] = {a: [] for a in AGENTS}
    for task in tasks:
        row = [task]
        for a in AGENTS:
            c = _task_cell(runs.get(a), task, ci)
            cells[a].append(c)
            row.append(c.text())
        w, nr = cells[REWARD_PAIR[0]][-1], cells[REWARD_PAIR[1]][-1]
        row.append("-" if None in (w.value, nr.value) else f"{100 * (w.value - nr.value):+.1f}")
        row += ["-" if prows[a].get(task) is None else f"{float(prows[a][task]):.1f}" for a in pub_cols]
        t.rows.append(row)
    avg = ["Avg"]
    for a in AGENTS:
        got = [c for c in cells[a] if c.value is not None]
        if len(got) < len(tasks) or not got:
            avg.append(NOT_RUN if a not in runs else "-")
            continue
        k = len(got)
        avg.append(Cell(sum(c.value for c in got) / k, sum(c.lo for c in got) / k, sum(c.hi for c in got) / k,
                        sum(c.n for c in got)).text())
    t.rows.append(avg + ["-"] + ["-"] * len(pub_cols))
    for a in present:
        d = runs[a].description
        what = ", ".join(f"{k} {d[k]}" for k in ("planner", "captioner", "grounding", "reward", "actor") if k in d)
        t.notes.append(f"`{a}`: {what or d.get('backend', 'scripted oracle')}.")
    missing = [a for a in AGENTS if a not in runs]
    if missing:
        t.notes.append(f"Not run here: {', '.join(f'`{a}`' for a in missing)} (no rows under reports/eval/ravens).")
    t.notes.append("Avg = mean of the task means; its interval = the mean of the tasks' intervals.")
    if pub_cols:
        t.notes.append(f"Columns 'paper ...': {(pub.get('table1') or {}).get('source')}; {pub.get('setting')}: another "
                       "simulator and other models, a reference point, not a result of ours; '-' = not transcribed.")
    return t


def compute_row(agent: str, seconds: Sequence[float], budget_s: float = COMPUTE_BUDGET_S) -> list[str]:
    """[agent, episodes, mean, 95th percentile, max (s), share within ``budget_s``] of per-episode compute."""
    import numpy as np

    x = np.asarray(seconds, float)
    return [agent, str(len(x)), f"{x.mean():.2f}", f"{np.percentile(x, 95):.2f}", f"{x.max():.2f}",
            f"{100 * float((x <= budget_s).mean()):.1f}%"]


def episode_compute(run_dir: Path, trace: str) -> tuple[float, float] | None:
    """An episode's compute outside the simulator, (CPU, wall) seconds: the sums of its trace steps' ``cpu_s``
    (the process's CPU time) and ``compute_s`` (wall time); a trace written before ``cpu_s`` existed counts its
    ``compute_s`` for both. None when the run has no trace for it."""
    import json

    if not trace or not (run_dir / trace).is_file():
        return None
    steps = [json.loads(line) for line in (run_dir / trace).read_text().splitlines() if line.strip()]
    wall = [float(s.get("compute_s") or 0.0) for s in steps]
    cpu = [float(s["cpu_s"]) if s.get("cpu_s") is not None else w for s, w in zip(steps, wall, strict=True)]
    return sum(cpu), sum(wall)


def compute_table(suite_root: Path, runs: dict[str, Run], budget_s: float = COMPUTE_BUDGET_S) -> Table | None:
    """Per agent with traces: episodes, mean / 95th percentile / max seconds of compute per episode, the
    share within the budget (None when no run has traces)."""
    t = Table("1b (MultiReAct compute)", f"Compute per episode outside the simulator: CPU seconds of the "
              f"episode's process, all threads (the sum of the trace steps' cpu_s: planner, captioner, reward, "
              f"actor), what one core would spend; target <= {budget_s:g} s. The last column is the wall-clock "
              f"maximum (compute_s), which a busy host inflates.",
              ["agent", "episodes", "mean", "p95", "max", f"<= {budget_s:g} s", "wall max"])
    for a in AGENTS:
        run = runs.get(a)
        if run is None or "trace" not in run.df:
            continue
        got = [c for c in (episode_compute(suite_root / a, tr) for tr in run.df["trace"].fillna("")) if c is not None]
        if got:
            t.rows.append([*compute_row(a, [cpu for cpu, _ in got], budget_s), f"{max(w for _, w in got):.2f}"])
    if not t.rows:
        return None
    t.notes.append("The simulator's own time (sim_s in the traces, and its CPU time) is left out, as in the "
                   "issue's target.")
    return t


def render(eval_root: Path, tables_dir: Path, profile: str, ci: float = 0.95,
           pub_path: Path = PUBLISHED) -> Table | None:
    """Write ``multireact.md`` / ``.tex`` from the ravens runs under ``eval_root`` (None without any)."""
    from pipelines.report import _write
    from pipelines.tasks import load_suite

    if not (eval_root / "ravens").is_dir():
        return None
    runs = load_runs(eval_root / "ravens")
    if not any(a in runs for a in AGENTS):
        return None
    pub = yaml.safe_load(pub_path.read_text()) if pub_path.exists() else {}
    t = table1(runs, load_suite("ravens").task_order, pub, profile, ci)
    ct = compute_table(eval_root / "ravens", runs)
    if ct is not None:
        _write(tables_dir / "multireact_compute.md", ct.markdown())
        t.notes.append("Compute per episode outside the simulator: multireact_compute.md ("
                       + "; ".join(f"`{r[0]}` mean {r[2]} s, max {r[4]} s" for r in ct.rows) + ").")
    _write(tables_dir / "multireact.md", t.markdown())
    _write(tables_dir / "multireact.tex", t.latex())
    return t
