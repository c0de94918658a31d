"""pipelines/headline.py refuses what would make `dvc exp show` unreadable; evaluate's headline is the
per-level mean over tasks (the report's "Avg" row)."""

import json

import pytest

from pipelines import evaluate
from pipelines.config import compose
from pipelines.headline import Headline, check, write


@pytest.mark.parametrize("numbers, why", [
    ({f"n{i}": i for i in range(9)}, "at most 8"),
    ({"per_task": {"rotate": 1.0}}, "finite number"),
    ({"mAP@0.5": 1.0}, "plain name"),
    ({"ok": float("nan")}, "finite number"),
    ({"ok": True}, "finite number"),
    ({}, "empty"),
])
def test_check_refuses(numbers, why):
    with pytest.raises(ValueError, match=why):
        check(Headline("x.json", "stage", numbers))


def test_write_nests_under_the_dotted_key(tmp_path):
    p = write(Headline(tmp_path / "m.json", "vima.ramp", {"L1": 0.5, "L4": None}))
    assert json.loads(p.read_text()) == {"vima": {"ramp": {"L1": 0.5, "L4": None}}}
    assert write(Headline(None, "vima.ramp", {"L1": 0.5})) is None


def test_evaluate_headline_is_the_mean_over_tasks_per_level():
    cfg = compose(["eval.headline=reports/metrics/eval"])
    metrics = {"suite": "vima", "agent": "ramp", "tasks": {
        "rotate": {"L1": {"success_rate": 1.0}, "L2": {"success_rate": 0.0}},
        "twist": {"L1": {"success_rate": 0.5}, "L2": {"success_rate": None}}}}
    h = evaluate.headline(cfg, metrics)
    assert str(h.path) == "reports/metrics/eval/vima-ramp.json" and h.key == "vima.ramp"
    assert h.numbers == {"avg": 0.375, "L4": None}  # the mean of the covered levels (L1 0.75, L2 0.0)
    metrics["tasks"]["twist"]["L4"] = {"success_rate": 0.25}
    assert evaluate.headline(cfg, metrics).numbers == {"avg": round((0.75 + 0.0 + 0.25) / 3, 4), "L4": 0.25}
    assert evaluate.headline(compose(["eval.headline=null"]), metrics).path is None
    ravens = evaluate.headline(cfg, {"suite": "ravens", "agent": "oracle", "tasks": {
        "towers_of_hanoi": {"seen": {"mean_score": 0.5, "success_rate": 0.0}}}})
    assert ravens.numbers == {"avg": 0.5}  # the splits covered; each split's figure stays in metrics.json
    ravens = evaluate.headline(cfg, {"suite": "ravens", "agent": "oracle", "tasks": {
        "towers_of_hanoi": {"seen": {"mean_score": 0.5}, "unseen": {"mean_score": 0.25}},
        "packing_shapes": {"seen": {"mean_score": 1.0}, "unseen": {"mean_score": 0.75}}}})
    assert ravens.numbers == {"avg": round((0.75 + 0.5) / 2, 4)}
