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
