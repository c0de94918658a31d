"""The vision tower: dense per-cell targets from segmentation, shapes, persistence, the pretrain stage."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from pipelines.models.vision import (
    BACKGROUND,
    VisionConfig,
    VisionEncoder,
    cell_accuracy,
    dense_loss,
    dense_targets,
)
from pipelines.pretrain_vision import SceneTensors, shift

CLASSES = {"shape": [BACKGROUND, "block", "bowl"], "colour": [BACKGROUND, "red", "blue"]}


def _cfg(**kw) -> VisionConfig:
    return VisionConfig(**{"dim": 16, "layers": 1, "heads": 2, "stem_channels": (4, 8), "classes": CLASSES, **kw})


def test_dense_targets_label_cells_by_the_object_covering_them():
    seg = -np.ones((128, 256), dtype=np.int16)
    seg[0:16, 0:16] = 0            # object 0 fills cells (0,0), (0,1), (1,0), (1,1)
    seg[40:42, 80:82] = 1          # object 1: 4 pixels, below min_pixels -> background
    t = dense_targets(seg, {"shape": [1, 2], "colour": [2, -100]}, [[0, 0, 16, 16], [80, 40, 82, 42]], _cfg())
    shape = t["shape"].reshape(16, 32)
    assert shape[:2, :2].tolist() == [[1, 1], [1, 1]] and shape.sum() == 4
    assert t["colour"].reshape(16, 32)[0, 0] == 2 and (t["object"].reshape(16, 32)[5, 10] == -1)
    # box target of cell (0,0): centre (8, 8) is +0.5 cell right and down of the cell centre (4, 4); size 2 cells
    np.testing.assert_allclose(t["box"][0], [0.5, 0.5, np.log(2), np.log(2)], atol=1e-6)
    assert np.isnan(t["box"][100]).all()


def test_shift_moves_pixels_and_pads():
    a = np.arange(16).reshape(4, 4)
    assert shift(a, 1, 0, fill=-1)[:, 0].tolist() == [-1, -1, -1, -1] and shift(a, 1, 0, fill=-1)[0, 1] == 0
    assert shift(a, 0, -1)[-1].tolist() == [12, 13, 14, 15]  # edge repeated


def test_forward_loss_and_save_reload_identical(tmp_path):
    torch.manual_seed(0)
    enc = VisionEncoder(_cfg())
    x = torch.rand(2, 3, 128, 256)
    feats = enc(x)
    assert feats.shape == (2, 512, 16)
    logits = enc.dense_logits(feats)
    assert logits["shape"].shape == (2, 512, 3) and logits["box"].shape == (2, 512, 4)
    t = {"shape": torch.zeros(2, 512, dtype=torch.long), "colour": torch.zeros(2, 512, dtype=torch.long),
         "object": -torch.ones(2, 512, dtype=torch.long), "box": torch.full((2, 512, 4), float("nan"))}
    loss, logs = dense_loss(logits, t)
    assert torch.isfinite(loss) and "loss_shape" in logs
    assert 0 <= cell_accuracy(logits, t)["foreground_acc"] <= 1
    enc.save_pretrained(tmp_path / "v")
    again = VisionEncoder.from_pretrained(tmp_path / "v")
    enc.eval(), again.eval()
    assert torch.equal(enc(x), again(x))
    assert json.loads((tmp_path / "v" / "config.json").read_text())["classes"] == CLASSES


def test_other_image_sizes_are_resized():
    enc = VisionEncoder(_cfg()).eval()
    assert enc(torch.rand(1, 3, 64, 128)).shape == (1, 512, 16)


def test_config_validation_names_the_field():
    with pytest.raises(ValueError, match="background"):
        VisionConfig(classes={"shape": ["block"]})
    with pytest.raises(ValueError, match="divisible"):
        VisionConfig(dim=30, heads=4)


def test_targets_from_real_rendered_scenes(tiny_data):
    from pipelines.datasets.scenes import SceneStore
    from pipelines.pretrain_vision import COLUMNS, class_names

    tmp, cfg = tiny_data
    rows = list(SceneStore(tmp / "scenes").rows("train", COLUMNS))
    classes = class_names(rows)
    data = SceneTensors(rows, classes)
    x, t = data.batch([0, 1], VisionConfig(classes=classes), np.random.default_rng(0), max_shift=8)
    assert x.shape == (2, 3, 128, 256) and t["shape"].shape == (2, 512)
    fg = t["object"][0] >= 0
    assert 5 < int(fg.sum()) < 400           # objects cover some cells, not all
    # every labelled cell names one of the scene's objects with that object's class
    obj = rows[0]["objects"]
    for head, field in (("shape", "shape"), ("colour", "base_colour")):
        want = {classes[head].index(o[field]) for o in obj}
        assert set(t[head][0][fg].tolist()) <= want


def test_pretrain_stage_writes_model_metrics_and_curve(tiny_vision):
    tmp, cfg, metrics = tiny_vision
    out = tmp / "vision"
    assert {"config.json", "model.safetensors", "metrics.json"} <= {p.name for p in out.iterdir()}
    m = json.loads((out / "metrics.json").read_text())
    assert m["train"]["steps"] == 2 and m["grid"] == [16, 32]
    for split in ("val", "test_id", "test_ood"):
        assert 0 <= m[split]["colour_object_acc"] <= 1 and 0 <= m[split]["foreground_acc"] <= 1
    assert 0 <= m["test_id"]["shape_object_acc"] <= 1
    assert "shape_object_acc" not in m["test_L3"]  # novel shapes have no class: not scored, not counted wrong
    assert (tmp / "figures" / "vision_learning_curve.png").exists() and (tmp / "curves" / "vision.csv").exists()
    enc = VisionEncoder.from_pretrained(out)
    assert enc.grid == (16, 32)


def test_pretrain_stage_is_reproducible_bit_for_bit(tiny_data, tmp_path):
    """Two runs of the stage with one commit, seed and thread count write identical weights and
    metrics (timings aside): the numbers in README's model table can be reproduced exactly."""
    from omegaconf import OmegaConf

    from pipelines import pretrain_vision

    _, cfg = tiny_data
    outs = []
    for i in range(2):
        c = OmegaConf.merge(cfg, OmegaConf.create({"pretrain_vision": {
            "out_dir": str(tmp_path / f"v{i}"), "checkpoint_dir": str(tmp_path / f"ck{i}"),
            "curve": str(tmp_path / f"c{i}" / "vision"), "figure": str(tmp_path / f"f{i}.png"),
            "train": {"max_steps": 4, "threads": 2}}}))
        m = pretrain_vision.run(c)
        outs.append((m, (tmp_path / f"v{i}" / "model.safetensors").read_bytes()))
    (m0, w0), (m1, w1) = outs
    assert w0 == w1

    def untimed(d):
        skip = {"minutes", "samples_per_s", "seconds", "ms_per_image", "stage_minutes"}
        return {k: untimed(v) if isinstance(v, dict) else v for k, v in d.items() if k not in skip}

    assert untimed(m0) == untimed(m1) and m0["train"]["steps"] == 4 and not m0["train"]["cut_short"]
