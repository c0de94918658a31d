"""The frozen tower's identity in checkpoint fingerprints: a stage trained on another tower must not
resume (or declare finished) a run made on the old one."""

from __future__ import annotations

import torch

from pipelines.models.demo_clips import tower_hash
from pipelines.models.vision import VisionConfig, VisionEncoder


def _tower(path, seed):
    torch.manual_seed(seed)
    cfg = VisionConfig(dim=16, layers=1, heads=2, image_size=(32, 64), classes={"shape": ["background", "block"]})
    return VisionEncoder(cfg).save_pretrained(path)


def test_the_tower_hash_follows_the_weights_not_the_path_or_its_metrics(tmp_path):
    a, b, c = _tower(tmp_path / "a", 0), _tower(tmp_path / "b", 1), _tower(tmp_path / "c", 0)
    assert tower_hash(a) != tower_hash(b)          # other weights: another fingerprint
    assert tower_hash(a) == tower_hash(c)          # the same bytes elsewhere: the same one
    (a / "metrics.json").write_text("{}")
    assert tower_hash(a) == tower_hash(c)          # its metrics are not the tower
    assert tower_hash("scratch") == "scratch" and tower_hash("hf:org/model") == "hf:org/model"
