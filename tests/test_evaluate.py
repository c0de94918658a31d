"""The evaluate and report stages on tiny selections: rows, metrics shape, crashes, shards."""

import json
from pathlib import Path

import pandas as pd
import pytest

from pipelines import evaluate, report
from pipelines.agents.base import EpisodeResult
from pipelines.config import compose
from pipelines.tasks import task_names


def _cfg(tmp_path: Path, *extra: str):
    return compose([f"eval.out_root={tmp_path / 'eval'}", "eval.episodes=2", "eval.workers=0",
                    "eval.tasks=[visual_manipulation,rotate]", "eval.levels=[L1,L3]", *extra])


def test_evaluate_writes_rows_and_metrics(tmp_path):
    m = evaluate.run(_cfg(tmp_path))
    out = tmp_path / "eval" / "vima" / "oracle"
    df = pd.read_parquet(out / "episodes.parquet")
    assert list(df.columns) == evaluate.COLUMNS
    assert len(df) == 2 * 2 * 2
    assert df["success"].all() and (df["outcome"] == "success").all()
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["suite"] == "vima"
    assert saved["tasks"]["rotate"]["L3"] == {"success_rate": 1.0, "mean_score": 1.0, "episodes": 2}
    assert saved["success_rate"] == saved["mean_score"] == 1.0 and saved["episodes"] == 8
    assert saved["llm_errors"] == 0 and saved["outcomes"] == {"success": 8}
    assert m["tasks"] == saved["tasks"]
    # the same config gives the same rows (wall time aside)
    evaluate.run(_cfg(tmp_path))
    df2 = pd.read_parquet(out / "episodes.parquet")
    assert df.drop(columns="wall_time_s").equals(df2.drop(columns="wall_time_s"))


class _CrashingAgent:
    name = "crashy"

    def __init__(self):
        self.calls = 0

    def run_episode(self, env, obs, info):
        self.calls += 1
        if self.calls == 2:
            raise RuntimeError("boom")
        return EpisodeResult(False, 0.0, 0, "planning_error", "gave up")


def test_a_crash_is_that_episode_failure_and_the_run_goes_on(tmp_path):
    cfg = _cfg(tmp_path)
    triples = evaluate.selection(cfg)
    df = evaluate.run_episodes(cfg, triples, agent=_CrashingAgent())
    assert len(df) == len(triples)
    assert df.iloc[1]["reason"].startswith("crash: RuntimeError: boom")
    assert df.iloc[1]["outcome"] == "crashed" and not df.iloc[1]["success"]
    assert (df.drop(index=1)["outcome"] == "planning_error").all()


def test_shards_merge_into_one_metrics_file(tmp_path):
    evaluate.run(_cfg(tmp_path, "eval.shard=a", "eval.seed_start=0", "eval.episodes=1"))
    evaluate.run(_cfg(tmp_path, "eval.shard=b", "eval.seed_start=1", "eval.episodes=1"))
    m = evaluate.run(_cfg(tmp_path, "eval.merge=true"))
    assert m["tasks"]["visual_manipulation"]["L1"]["episodes"] == 2
    df = pd.read_parquet(tmp_path / "eval" / "vima" / "oracle" / "episodes.parquet")
    assert sorted(df["seed"].unique()) == [0, 1]
    # overlapping shards are refused
    evaluate.run(_cfg(tmp_path, "eval.shard=c", "eval.seed_start=1", "eval.episodes=1"))
    with pytest.raises(ValueError, match="overlap"):
        evaluate.run(_cfg(tmp_path, "eval.merge=true"))


def test_report_renders_table8_layout(tmp_path, report_overrides):
    evaluate.run(_cfg(tmp_path))
    cfg = compose(report_overrides)
    summary = report.run(cfg)
    md = (tmp_path / "t" / "vima_oracle.md").read_text()
    assert "| Level | 1 | 3 | Avg |" in md and "| L1 | 100.0 | 100.0 | 100.0 |" in md
    assert "profile default" in md and "2 episodes per cell" in md
    tex = (tmp_path / "t" / "vima_oracle.tex").read_text()
    assert "\\begin{tabular}" in tex and "L3 & 100.0 & 100.0 & 100.0" in tex
    assert (tmp_path / "f" / "vima_oracle.png").stat().st_size > 1000
    assert "[" in (tmp_path / "t" / "vima_oracle_ci.md").read_text()
    assert summary["suites"]["vima"]["oracle"]["level_avg"] == {"L1": 100.0, "L3": 100.0}
    assert "| oracle | 100.0 | 100.0 |" in (tmp_path / "t" / "agents.md").read_text()


def test_report_without_rows_names_the_folder(tmp_path):
    cfg = compose([f"report.eval_root={tmp_path / 'nothing'}"])
    with pytest.raises(FileNotFoundError, match="nothing"):
        report.run(cfg)


def test_wilson_interval():
    lo, hi = report.wilson(0, 10)
    assert lo == 0.0 and 0.25 < hi < 0.35
    lo, hi = report.wilson(10, 10)
    assert hi == 1.0 and 0.65 < lo < 0.75


def test_suites_write_apart_and_report_keys_by_suite_and_agent(tmp_path, report_overrides):
    """A second suite's run lands beside the first, never over it; ravens tables lead with the score."""
    evaluate.run(_cfg(tmp_path, "eval.episodes=1"))
    m = evaluate.run(compose([f"eval.out_root={tmp_path / 'eval'}", "suite=ravens", "eval.episodes=1", "eval.workers=0",
                              "eval.tasks=[packing_shapes,towers_of_hanoi]"]))
    assert m["suite"] == "ravens" and set(m["tasks"]) == {"packing_shapes", "towers_of_hanoi"}
    assert set(m["tasks"]["towers_of_hanoi"]) == {"seen", "unseen"}
    assert (tmp_path / "eval" / "vima" / "oracle" / "episodes.parquet").exists()
    rows = pd.read_parquet(tmp_path / "eval" / "ravens" / "oracle" / "episodes.parquet")
    assert set(rows["suite"]) == {"ravens"} and len(rows) == 4
    cfg = compose(report_overrides)
    summary = report.run(cfg)
    assert set(summary["suites"]) == {"vima", "ravens"}
    md = (tmp_path / "t" / "ravens_oracle.md").read_text()
    assert md.index("Mean score") < md.index("Success rate") and "| Split | 1 | 4 | Avg |" in md
    ci = (tmp_path / "t" / "ravens_oracle_ci.md").read_text()
    assert "| towers_of_hanoi | seen | 1 | 100.0 |" in ci
    agents = (tmp_path / "t" / "agents.md").read_text()
    assert "per level, all agents (suite vima)" in agents and "per split, all agents (suite ravens)" in agents
    assert "| oracle | 100.0 (100.0) | 100.0 (100.0) |" in agents


def test_the_composed_suite_config_is_the_one_used(tmp_path):
    """An override of the suite group changes what evaluate runs (it is not reread from the file)."""
    base = compose(["suite=ravens"])
    n_tasks = len(task_names("ravens"))
    assert len(evaluate.selection(base)) == n_tasks * 2 * 25  # eval.episodes_per_suite.ravens
    cfg = compose(["suite=ravens", "~suite.splits.unseen", "eval.episodes=1", "eval.keyframes=0",
                   "suite.splits.seen.colours=[orange,purple,pink,white,red,green]"])
    triples = evaluate.selection(cfg)
    assert {lv for _, lv, _ in triples} == {"seen"} and len(triples) == n_tasks
    df = evaluate.run_episodes(cfg, [("stack_block_pyramid", "seen", 100000)])
    prompt = df.iloc[0]["prompt"]
    assert all(c in prompt for c in ("orange", "purple", "pink", "white", "red", "green")), prompt
    with pytest.raises(ValueError, match="unknown colour 'mauve'"):
        compose(["suite=ravens", "suite.splits.seen.colours=[mauve,red,green,blue,cyan,gray]"])


def test_an_empty_selection_is_a_one_line_error():
    import subprocess
    import sys

    from pipelines.config import ROOT

    p = subprocess.run([sys.executable, "-m", "pipelines.evaluate", "eval.tasks=[rotate]", "eval.levels=[L4]"],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert "selects no episode of suite vima (rotate is in ['L1', 'L2', 'L3'])" in p.stderr.strip().splitlines()[-1]
