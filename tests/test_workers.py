"""Episodes in killable workers: hostile programs become rows, parallel = serial, kills resume."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from pipelines import evaluate
from pipelines.agents.oracle import OracleAgent
from pipelines.config import ROOT, compose

AGENT = "tests.test_workers.HostileAgent"
_SEED_AT_IMPORT = os.environ.get("PYTHONHASHSEED")


class HostileAgent:
    """The oracle, except on the first seed, where it does what ``mode`` says."""

    def __init__(self, name: str = "hostile", mode: str = "none", calls: str = "", marker: str = "",
                 sleep_s: float = 0.0):
        self.name, self.mode, self.calls, self.marker, self.sleep_s = name, mode, calls, marker, sleep_s

    def run_episode(self, env, obs, info):
        seed = int(env.episode.seed)
        if self.calls:
            with open(self.calls, "a") as f:
                f.write(f"{env.episode.task} {seed}\n")
        time.sleep(self.sleep_s)
        if seed == 100000:
            if self.mode == "hang":  # C-level work no Python timeout can interrupt
                x, y = [], []
                for _ in range(64):
                    x, y = [x, x], [y, y]
                _ = x == y
            elif self.mode == "memory":
                hoard = []
                while True:
                    hoard.append(b"x" * 50_000_000)
            elif self.mode == "segfault":
                os.kill(os.getpid(), signal.SIGSEGV)
            elif self.mode == "llm" and not (self.marker and Path(self.marker).exists()):
                from pipelines.planning.llm import LLMError

                raise LLMError("POST http://127.0.0.1:9/v1/chat/completions: HTTP 500 after 3 retries", 500)
        return OracleAgent().run_episode(env, obs, info)


#: words whose set order follows the interpreter's hash seed (the control below shows it does)
WORDS = ("put the red block", "move the small disk", "push the pile", "align the rope", "pack the shape", "taller")


class SetOrderAgent:
    """The oracle, whose row says the order its interpreter iterates a set of strings in: the stand-in for a
    program that breaks a tie by set order (``max(set(xs), key=xs.count)``, as two codebase programs did)."""

    def __init__(self, name: str = "set_order"):
        self.name = name

    def run_episode(self, env, obs, info):
        from dataclasses import replace

        res = OracleAgent().run_episode(env, obs, info)
        return replace(res, reason=" | ".join(set(WORDS)))


def _cfg(tmp_path, mode, *extra, episodes=2, tasks="[rotate]"):
    return compose([f"eval.out_root={tmp_path / 'eval'}", f"eval.episodes={episodes}", f"eval.tasks={tasks}",
                    "eval.levels=[L1]", f"agent._target_={AGENT}", "agent.name=hostile", f"+agent.mode={mode}",
                    *extra])


def _rows(tmp_path):
    return pd.read_parquet(tmp_path / "eval" / "vima" / "hostile" / "episodes.parquet")


@pytest.mark.parametrize("mode, limits, outcome, says", [
    ("hang", ["eval.limits.wall_s=4", "eval.limits.cpu_s=null"], "timeout", "wall-clock limit of 4 s"),
    ("hang", ["eval.limits.wall_s=30", "eval.limits.cpu_s=3"], "budget_exceeded", "CPU s, over the limit of 3 s"),
    ("memory", ["eval.limits.wall_s=30", "eval.limits.memory_mb=1500"], "budget_exceeded", "over the memory limit"),
    ("segfault", [], "crashed", "SIGSEGV"),
])
def test_a_hostile_episode_becomes_a_row_and_the_run_goes_on(tmp_path, mode, limits, outcome, says):
    t0 = time.monotonic()
    m = evaluate.run(_cfg(tmp_path, mode, "eval.workers=1", *limits))
    took = time.monotonic() - t0
    df = _rows(tmp_path)
    first, second = df.iloc[0], df.iloc[1]
    assert first["seed"] == 100000 and first["outcome"] == outcome and says in first["reason"], first["reason"]
    assert first["horizon"] == 3 and first["prompt"].startswith("Rotate the ")  # the row is still described
    assert second["outcome"] == "success"  # a fresh worker took over
    assert m["outcomes"] == {outcome: 1, "success": 1}
    if mode == "hang" and outcome == "timeout":
        assert first["wall_time_s"] < 4 + 5 and took < 60


def test_rows_are_the_same_for_any_number_of_workers(tmp_path):
    sel = ["eval.episodes=3", "eval.tasks=[rotate,visual_manipulation,follow_order]", "eval.levels=[L1,L2]",
           "eval.keyframes=0"]
    serial = evaluate.run_episodes(compose([*sel, "eval.workers=0"]), evaluate.selection(compose(sel)))
    parallel = evaluate.run_episodes(compose([*sel, "eval.workers=2"]), evaluate.selection(compose(sel)))
    assert len(serial) == 18
    assert serial.drop(columns="wall_time_s").equals(parallel.drop(columns="wall_time_s"))


def test_llm_errors_are_counted_apart_and_a_rerun_retries_exactly_them(tmp_path):
    calls, marker = tmp_path / "calls.txt", tmp_path / "endpoint_back"
    cfg = _cfg(tmp_path, "llm", "eval.workers=0", f"+agent.calls={calls}", f"+agent.marker={marker}", episodes=3)
    m = evaluate.run(cfg)
    assert m["llm_errors"] == 1 and m["success_rate"] == 1.0 and m["episodes"] == 2
    assert m["tasks"]["rotate"]["L1"] == {"success_rate": 1.0, "mean_score": 1.0, "episodes": 2, "llm_errors": 1}
    row = _rows(tmp_path).iloc[0]
    assert row["outcome"] == "llm_error" and "HTTP 500" in row["reason"]
    marker.write_text("the endpoint is back")
    calls.write_text("")
    m2 = evaluate.run(cfg)
    assert calls.read_text().split("\n")[:-1] == ["rotate 100000"]  # only the failed episode ran again
    assert m2["llm_errors"] == 0 and m2["episodes"] == 3 and m2["success_rate"] == 1.0


def test_a_killed_run_resumes_without_losing_or_repeating_an_episode(tmp_path):
    calls = tmp_path / "calls.txt"
    args = [f"eval.out_root={tmp_path / 'eval'}", "eval.episodes=4", "eval.tasks=[rotate,visual_manipulation]",
            "eval.levels=[L1,L2]", f"agent._target_={AGENT}", "agent.name=hostile", "+agent.sleep_s=0.4",
            f"+agent.calls={calls}", "eval.headline=null", "eval.workers=1"]
    env = {**os.environ, "PIPELINES_NO_PROGRESS": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "pipelines.evaluate", *args], cwd=ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    out = tmp_path / "eval" / "vima" / "hostile"
    deadline = time.monotonic() + 120
    logged = 0
    while time.monotonic() < deadline and logged < 5:  # kill it part way, while episodes are running
        time.sleep(0.1)
        logs = list(out.glob(".rows-*.jsonl"))
        logged = sum(1 for _ in open(logs[0])) if logs else 0
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    logged = sum(1 for _ in open(next(out.glob(".rows-*.jsonl"))))
    assert 5 <= logged < 16 and not (out / "episodes.parquet").exists()
    before = len(calls.read_text().splitlines())
    m = evaluate.run(compose([*args[:-1], "eval.workers=0"]))  # another worker count resumes the same run
    ran = calls.read_text().splitlines()[before:]
    df = pd.read_parquet(out / "episodes.parquet")
    assert len(df) == 16 and not df.duplicated(["task", "level", "seed"]).any() and m["episodes"] == 16
    assert (df["outcome"] == "success").all()
    assert len(ran) == 16 - logged  # what was logged did not run again; the episode cut off mid-way did
    assert not list(out.glob(".rows-*.jsonl"))  # the log is gone once the outputs are written
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["run_fingerprint"] == evaluate.fingerprint(compose(args))["run"]


def test_report_leaves_llm_errors_out_of_rates_and_counts_them(tmp_path, report_overrides):
    from pipelines import report

    evaluate.run(_cfg(tmp_path, "llm", "eval.workers=0", episodes=3))
    cfg = compose(report_overrides)
    summary = report.run(cfg)
    entry = summary["suites"]["vima"]["hostile"]
    assert entry["llm_errors"] == 1 and entry["episodes"] == 2 and entry["level_avg"] == {"L1": 100.0}
    assert "1 more lost to LLM endpoint failures" in (tmp_path / "t" / "vima_hostile.md").read_text()
    assert "| hostile | 100.0 | 2 | 1 |" in (tmp_path / "t" / "agents.md").read_text()


@pytest.mark.parametrize("workers", [0, 1])
def test_an_evaluation_run_as_a_program_acts_the_same_under_any_hash_seed(tmp_path, workers):
    """``python -m pipelines.evaluate`` re-runs itself under PYTHONHASHSEED=0 and spawns its workers under it,
    so two runs started under different hash seeds write the same rows; the headline of a run whose rows go
    elsewhere (``eval.out_root``) goes with them, never over the stage's tracked file."""
    env = {**os.environ, "PIPELINES_NO_PROGRESS": "1"}
    control = {subprocess.run([sys.executable, "-c", f"print(' | '.join(set({WORDS!r})))"], env={**env,
               "PYTHONHASHSEED": seed}, capture_output=True, text=True, check=True).stdout.strip() for seed in "12"}
    assert len(control) == 2  # the seed does change the order outside the pipeline
    reasons = []
    for seed in ("1", "2"):
        out = tmp_path / f"run{seed}"
        r = subprocess.run([sys.executable, "-m", "pipelines.evaluate", f"eval.out_root={out}", "eval.episodes=1",
                            "eval.tasks=[rotate]", "eval.levels=[L1]", "eval.keyframes=0", f"eval.workers={workers}",
                            "agent._target_=tests.test_workers.SetOrderAgent", "agent.name=set_order"],
                           cwd=ROOT, env={**env, "PYTHONHASHSEED": seed}, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr[-3000:]
        reasons.append(pd.read_parquet(out / "vima" / "set_order" / "episodes.parquet")["reason"].iloc[0])
        assert json.loads((out / "metrics" / "vima-set_order.json").read_text()) == {"vima": {"set_order": {
            "avg": 1.0, "L4": None}}}
    assert reasons[0] == reasons[1] and set(reasons[0].split(" | ")) == set(WORDS)
    assert not (ROOT / "reports" / "metrics" / "eval" / "vima-set_order.json").exists()


def test_pool_workers_share_one_hash_seed_whoever_starts_them(tmp_path):
    """Workers spawned from this (pytest) process, whatever its own seed, iterate sets in the pinned order."""
    sel = ["eval.episodes=2", "eval.tasks=[rotate]", "eval.levels=[L1]", "eval.keyframes=0",
           "agent._target_=tests.test_workers.SetOrderAgent", "agent.name=set_order", "eval.workers=1"]
    rows = evaluate.run_episodes(compose(sel), evaluate.selection(compose(sel)))
    pinned = subprocess.run([sys.executable, "-c", f"print(' | '.join(set({WORDS!r})))"],
                            env={**os.environ, "PYTHONHASHSEED": "0"}, capture_output=True, text=True,
                            check=True).stdout.strip()
    assert rows["reason"].tolist() == [pinned, pinned]
    assert os.environ.get("PYTHONHASHSEED") == _SEED_AT_IMPORT  # the parent's environment is left as it was
