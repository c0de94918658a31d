"""RoboMP²'s paper tables: our cells with n and an interval, the published figures in their own columns."""

import json

import pandas as pd
import pytest

from pipelines import paper_tables as pt
from pipelines.report import wilson


def _run(root, name, rates, backend="offline (top-1 retrieved program)", perceptor="ground_truth", n=10,
         tasks=("rotate", "visual_manipulation"), llm_errors=0):
    """Rows of one agent: per level, ``rates[level]`` of n episodes per task succeed."""
    rows = []
    for level, rate in rates.items():
        for task in tasks:
            for s in range(n):
                ok = s < round(rate * n)
                rows.append({"suite": "vima", "task": task, "level": level, "seed": 100000 + s, "agent": name,
                             "success": ok, "score": 0.0, "steps": 1,
                             "outcome": "success" if ok else "code_error", "wall_time_s": 0.1, "program_hash": "",
                             "reason": "" if ok else "runtime_error: line 8: ProgramError: no {dragged} here",
                             "horizon": 3, "prompt": ""})
    for s in range(llm_errors):
        rows.append(rows[0] | {"seed": 200000 + s, "success": False, "outcome": "llm_error"})
    d = root / "vima" / name
    d.mkdir(parents=True)
    pd.DataFrame(rows).to_parquet(d / "episodes.parquet")
    (d / "metrics.json").write_text(json.dumps({"agent_description": {"backend": backend, "perceptor": perceptor}}))


def test_wilson_and_stratified_average_cells():
    c = pt.level_cell(7, 10)
    assert (c.lo, c.hi) == wilson(7, 10) and c.n == 10 and c.text().startswith("70.0 [")
    a = pt.avg_cell([pt.level_cell(10, 10), pt.level_cell(0, 10)])
    lo1, hi1 = wilson(10, 10)
    lo0, hi0 = wilson(0, 10)
    assert a.value == 0.5 and a.n == 20
    assert (a.lo, a.hi) == pytest.approx(((lo1 + lo0) / 2, (hi1 + hi0) / 2))
    zero = pt.avg_cell([pt.level_cell(0, 10), pt.level_cell(0, 40)])
    assert zero.value == 0 and zero.hi > 0  # 0 % is not certainty: the interval keeps its width


def test_tables_from_runs_with_published_columns_and_not_run_rows(tmp_path):
    eval_root, tables = tmp_path / "eval", tmp_path / "tables"
    full = {"L1": 0.8, "L2": 0.7, "L3": 0.6, "L4": 0.5}
    _run(eval_root, "ramp", full)
    _run(eval_root, "cap", {"L1": 0.3, "L2": 0.3, "L3": 0.2, "L4": 0.1},
         backend="offline (executes the best-matching of the 5 fixed examples)", llm_errors=3)
    _run(eval_root, "ramp_enriched", {"L1": 0.5}, tasks=("rotate",), n=4)
    _run(eval_root, "ramp_sweep_bm25_lam0.25", full, n=2)
    enriched = {"tasks": ["rotate"], "episodes": 4, "changed": 4, "methods": {"rules": 4},
                "retrieval": {"original": {"top1": 1.0, "per_task": {"rotate": 1.0}},
                              "enriched": {"top1": 0.75, "per_task": {"rotate": 0.75}}}}
    out = {t.number: t for t in pt.render_all(eval_root, tables, "default", enriched=enriched)}
    assert set(out) == {"1", "3", "4", "5", "6", "7"}
    for n in out:
        assert (tables / f"robomp2_table{n}.md").read_text() == out[n].markdown()
        assert "\\begin{tabular}" in (tables / f"robomp2_table{n}.tex").read_text()
    t1 = {r[0]: r for r in out["1"].rows}
    cap = t1["cap (CaP)"]
    assert cap[3] == pt.level_cell(6, 20).text()  # L1: 3 of 10 on each of the two tasks, llm errors left out
    assert cap[1].startswith("offline (executes the best-matching")
    assert cap[-5:] == ["71.2", "70.0", "42.8", "44.7", "57.2"]  # the paper's CaP row, in its own columns
    assert t1["ramp"][8] == "code_error: ProgramError: no {...} here (35%)"  # why a row is low
    assert "paper L1" in out["1"].header and "VIMA (published only)" in t1
    assert t1["i2a (I2A)"][3] == pt.NOT_RUN and t1["robomp2 (RoboMP2)"][3] == pt.NOT_RUN
    t3 = out["3"].rows[0]
    # the original side is restricted to the enriched run's episodes (4 seeds of rotate at L1)
    assert t3[1] == pt.level_cell(4, 4).text() and t3[2] == pt.level_cell(2, 4).text()
    assert t3[3] == "-50.0" and t3[4:] == ["100.0", "75.0"]
    t5 = {(r[0], r[1]): r for r in out["5"].rows}
    assert set(t5) == {("bm25", "0.25"), ("tfidf", "0.25")} and t5[("bm25", "0.25")][2].endswith("n=4")
    assert t5[("tfidf", "0.25")][2].endswith("n=4")  # `ramp` restricted to the sweep's episodes
    t6 = {r[0]: r for r in out["6"].rows}
    assert t6["text + prompt images"][3] == pt.NEEDS_LLM and t6["text only"][3] == t1["ramp"][3]
    assert any("not transcribed" in n for n in out["6"].notes)


def test_latex_escapes_specials():
    t = pt.Table("9", "50% of a_b", ["a_b", "x"], [["c_d", "1.0 [0.5, 2.0] n=3"]])
    tex = t.latex()
    assert "50\\% of a\\_b" in tex and "c\\_d" in tex and "{[}0.5, 2.0{]}" in tex


def test_multireact_table_tasks_by_agents_with_reward_effect_and_published_columns(tmp_path):
    from pipelines import multireact_tables as mt

    root = tmp_path / "eval" / "ravens"

    def run(name, scores):
        rows = [{"suite": "ravens", "task": task, "level": lv, "seed": s, "agent": name, "success": sc >= 0.99,
                 "score": sc, "steps": 1, "outcome": "success" if sc >= 0.99 else "execution_failure",
                 "wall_time_s": 0.1, "program_hash": "", "reason": "", "horizon": 3, "prompt": ""}
                for task, sc in scores.items() for lv in ("seen", "unseen") for s in range(3)]
        (root / name).mkdir(parents=True)
        pd.DataFrame(rows).to_parquet(root / name / "episodes.parquet")
        (root / name / "metrics.json").write_text(json.dumps({"agent_description": {"planner": "offline (test)"}}))

    run("multireact_cap_gt", {"towers_of_hanoi": 1.0, "stack_block_pyramid": 0.5})
    run("multireact_cap", {"towers_of_hanoi": 1.0, "stack_block_pyramid": 0.25})
    run("multireact_cap_no_reward", {"towers_of_hanoi": 0.75, "stack_block_pyramid": 0.5})
    pub = {"setting": "elsewhere", "table1": {"source": "a paper", "rows": {
        "multireact_cap": {"label": "MultiReAct (CaP)", "towers_of_hanoi": 90}}}}
    t = mt.table1(mt.load_runs(root), ["towers_of_hanoi", "stack_block_pyramid"], pub, "default")
    rows = {r[0]: dict(zip(t.header, r, strict=True)) for r in t.rows}
    assert rows["towers_of_hanoi"]["multireact_cap_gt"] == pt.level_cell(6, 6).text()  # constant: Wilson width
    effect = "reward effect (multireact_cap - multireact_cap_no_reward)"
    assert rows["towers_of_hanoi"][effect] == "+25.0"  # the learned captions with and without the reward
    assert rows["stack_block_pyramid"][effect] == "-25.0"
    assert rows["towers_of_hanoi"]["multireact_cap_demo_gt"] == pt.NOT_RUN
    assert rows["towers_of_hanoi"]["cliport_gt"] == pt.NOT_RUN and rows["Avg"]["cliport_gt"] == pt.NOT_RUN
    assert rows["towers_of_hanoi"]["paper MultiReAct (CaP)"] == "90.0"
    assert rows["stack_block_pyramid"]["paper MultiReAct (CaP)"] == "-"  # not transcribed
    assert rows["Avg"]["multireact_cap_gt"].startswith("75.0 [")
    assert any("offline (test)" in n for n in t.notes) and any("Not run here" in n for n in t.notes)


def test_multireact_compute_table_sums_each_episodes_trace_steps(tmp_path):
    from pipelines import multireact_tables as mt

    root = tmp_path / "eval" / "ravens"
    (root / "multireact_cap" / "traces").mkdir(parents=True)
    rows = []
    for seed, steps in ((0, [0.25, 0.5]), (1, [1.0, 1.5, 0.25]), (2, None), (3, "old")):  # 2 left no trace
        trace = ""
        if steps == "old":  # a trace from before cpu_s: its wall compute_s counts
            trace = f"traces/pyramid_seen_{seed}.jsonl"
            (root / "multireact_cap" / trace).write_text(json.dumps({"step": 0, "compute_s": 0.5, "sim_s": 1.0}) + "\n")
        elif steps is not None:  # CPU seconds as given; the wall clock read 3x that (a busy host)
            trace = f"traces/pyramid_seen_{seed}.jsonl"
            (root / "multireact_cap" / trace).write_text(
                "".join(json.dumps({"step": k, "compute_s": 3 * c, "sim_s": 9.0, "cpu_s": c}) + "\n"
                        for k, c in enumerate(steps)))
        rows.append({"suite": "ravens", "task": "pyramid", "level": "seen", "seed": seed, "agent": "multireact_cap",
                     "success": True, "score": 1.0, "steps": 1, "outcome": "success", "wall_time_s": 0.1,
                     "program_hash": "", "reason": "", "horizon": 3, "prompt": "", "trace": trace})
    pd.DataFrame(rows).to_parquet(root / "multireact_cap" / "episodes.parquet")
    (root / "multireact_cap" / "metrics.json").write_text(json.dumps({"agent_description": {"planner": "offline"}}))
    t = mt.compute_table(root, mt.load_runs(root))
    assert t is not None and len(t.rows) == 1
    agent, n, mean, p95, mx, within, wall_max = t.rows[0]
    # CPU 0.75 s, 2.75 s and the old trace's 0.5 s (the simulator's sim_s is not compute); the traceless
    # episode is not counted; the wall maximum is 3 x 2.75
    assert (agent, n, mean, mx, within, wall_max) == ("multireact_cap", "3", "1.33", "2.75", "66.7%", "8.25")
    assert mt.compute_table(root, {}) is None
