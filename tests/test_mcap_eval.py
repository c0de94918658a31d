"""`evaluate` with eval.log_mcap=true writes one readable MCAP log per episode."""

from pipelines import evaluate
from pipelines.config import compose
from pipelines.datasets.mcap_log import read_mcap


def test_evaluate_logs_episodes_as_mcap(tmp_path):
    cfg = compose([f"eval.out_root={tmp_path}", "eval.episodes=1", "eval.tasks=[rotate]", "eval.levels=[L1]",
                   "eval.log_mcap=true", "eval.workers=0"])
    evaluate.run(cfg)
    logs = sorted((tmp_path / "vima" / "oracle" / "mcap").glob("*.mcap"))
    assert [p.name for p in logs] == ["rotate__L1__100000.mcap"]
    summary = read_mcap(logs[0])
    assert summary["schemas"]["/camera/top"] == "foxglove.CompressedImage"
    assert summary["counts"]["/camera/top"] == summary["counts"]["/camera/front"] > 1
    assert summary["counts"]["/action"] == 1
    assert summary["outcome"] == ["success"]
    assert summary["metadata"]["task"] == "rotate" and summary["metadata"]["seed"] == "100000"


def test_multireact_rewards_lie_on_the_mcap_timeline(tmp_path):
    """issue 11: with eval.log_mcap=true a MultiReAct episode's steps and sub-goal rewards are in its MCAP
    log, each reward at the frame after the act it checks (later than the one before, within the log)."""
    import json

    cfg = compose(["suite=ravens", "agent=multireact_cap_gt", "eval.episodes=1", "eval.tasks=[stack_block_pyramid]",
                   "eval.levels=[seen]", "eval.workers=0", "eval.keyframes=0", "eval.log_mcap=true",
                   f"eval.out_root={tmp_path}"])
    evaluate.run(cfg)
    run = tmp_path / "ravens" / "multireact_cap_gt"
    (log,) = sorted((run / "mcap").glob("*.mcap"))
    got = read_mcap(log)
    trace = [json.loads(x) for x in next((run / "traces").glob("*.jsonl")).read_text().splitlines()]
    rewards = [s for s in trace if s["tool"] == "get_reward"]
    assert rewards and len(got["rewards"]) == len(rewards)
    assert [r["reward"] for r in got["rewards"]] == [s["reward"] for s in rewards]
    assert [r["subgoal"] for r in got["rewards"]] == [str(s["arg"]) for s in rewards]
    assert len(got["react_steps"]) == len(trace) and got["react_steps"][0].startswith("Thought: ")
    times = [r["log_time"] for r in got["rewards"]]
    assert times == sorted(times) and times[0] > 0  # after the first act, not at the reset frame
    assert got["counts"]["/action"] == trace[-1]["env_steps"]
