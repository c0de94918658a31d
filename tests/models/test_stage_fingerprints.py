"""The demo-trained stages (captioner, reward) resume a checkpoint only of the same dataset bytes.

The sub-goal sidecar does not change when the same episodes are re-encoded with another codec; a
fingerprint that knew only the sidecar resumed finished checkpoints of the old frames (train_actor,
2026-12-24; its own test is in test_actor.py).
"""

from __future__ import annotations

import shutil

import pytest

from tests.models.multireact_fixtures import TINY_GIT, tiny_demos, tiny_stage_cfg  # noqa: F401

TINY = {
    "captioner": {"samples": 0, "model": {"select_cells": 6, "pool": 2, "cell_dim": 8, "git": TINY_GIT,
                                          "max_new_tokens": 6}},
    "reward": {"eval_batch_size": 8, "more_suites": {},
               "model": {"pooler": {"dim": 32, "layers": 1, "heads": 2}, "projection_dim": 16, "change_cells": 4,
                         "text": {"hidden_size": 32, "num_hidden_layers": 1, "num_attention_heads": 2,
                                  "intermediate_size": 64, "max_position_embeddings": 64}}},
}


def _resumed(metrics: dict) -> list[bool]:
    return [bool(p["resumed"]) for p in metrics["train"]["phases"].values()]


@pytest.mark.parametrize("group", ["captioner", "reward"])
def test_the_stage_starts_afresh_when_the_datasets_bytes_change(group, tiny_demos, tmp_path):  # noqa: F811
    import importlib

    stage = importlib.import_module(f"pipelines.train_{group}")
    demos = tmp_path / "lerobot"
    shutil.copytree(tiny_demos, demos)
    cfg = tiny_stage_cfg(group, demos, tmp_path / "run", {**TINY[group], "lora": {"enabled": False}})
    first = stage.run(cfg)
    assert _resumed(first) == [False]
    assert _resumed(stage.run(cfg)) == [True]                   # nothing changed: the checkpoint is reused
    info = demos / "meta" / "info.json"
    info.write_text(info.read_text() + "\n")                    # the same labels, another byte of the dataset
    assert _resumed(stage.run(cfg)) == [False]
