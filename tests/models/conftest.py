"""Tiny real datasets for the model tests: rendered scenes -> refexp triplets -> a 2-step vision tower."""

from __future__ import annotations

from pathlib import Path

import pytest

from pipelines.config import compose

PARTS = {
    "train": {"split": "train", "level": "L1", "scenes": 12, "seed_start": 0},
    "val": {"split": "val", "level": "L1", "scenes": 3, "seed_start": 20000},
    "test_id": {"split": "test", "level": "L1", "scenes": 3, "seed_start": 40000},
    "test_l3": {"split": "test", "level": "L3", "scenes": 3, "seed_start": 80000},
}


def with_groups(cfg):
    """Add the model groups when the root defaults do not list them yet."""
    from pipelines.config import with_group

    return with_group(with_group(cfg, "pretrain_vision"), "gcmp")


def tiny_cfg(tmp: Path, overrides: list[str] = ()):
    """Every path under ``tmp``, small budgets, no progress bars."""
    cfg = compose([f"scenes.out_dir={tmp}/scenes", f"scenes.metrics={tmp}/scenes.json",
                   f"refexp.scenes_dir={tmp}/scenes", f"refexp.out_dir={tmp}/refexp",
                   f"refexp.metrics={tmp}/refexp.json"])
    cfg.scenes.parts = PARTS
    cfg = with_groups(cfg)
    pv, g = cfg.pretrain_vision, cfg.gcmp
    pv.scenes_dir, pv.out_dir, pv.checkpoint_dir = f"{tmp}/scenes", f"{tmp}/vision", f"{tmp}/ckpt/vision"
    pv.curve, pv.figure = f"{tmp}/curves/vision", f"{tmp}/figures/vision_learning_curve.png"
    pv.metrics = f"{tmp}/metrics/vision.json"
    pv.model.update({"stem_channels": [8, 16], "dim": 32, "layers": 1, "heads": 2})
    pv.train.update({"max_steps": 2, "batch_size": 4, "eval_every": 0, "checkpoint_every": 0, "progress": False,
                     "threads": 1})
    g.refexp_dir, g.scenes_dir, g.out_dir, g.checkpoint_dir = f"{tmp}/refexp", f"{tmp}/scenes", f"{tmp}/gcmp", \
        f"{tmp}/ckpt/gcmp"
    g.curve, g.figure = f"{tmp}/curves/gcmp", f"{tmp}/figures/gcmp_learning_curve.png"
    g.metrics = f"{tmp}/metrics/gcmp.json"
    g.threads = 1
    g.model.vision_source = f"{tmp}/vision"
    g.model.lm.update({"d_model": 32, "d_kv": 8, "d_ff": 64, "num_layers": 1, "num_decoder_layers": 1,
                       "num_heads": 2})
    for phase in ("base", "adapt"):
        g[phase].train.update({"max_steps": 3, "batch_size": 4, "eval_every": 0, "checkpoint_every": 2,
                               "progress": False, "threads": 1})
    g.eval.update({"limit": 6, "val_queries": 8, "latency_queries": 3, "batch_size": 8})
    from omegaconf import OmegaConf

    return OmegaConf.merge(cfg, OmegaConf.from_dotlist(list(overrides)))


@pytest.fixture(scope="session")
def tiny_data(tmp_path_factory):
    """(tmp, cfg) with data/scenes and data/refexp written for the tiny parts."""
    from pipelines import refexp, scenes

    tmp = tmp_path_factory.mktemp("models")
    cfg = tiny_cfg(tmp)
    scenes.run(cfg)
    refexp.run(cfg)
    return tmp, cfg


@pytest.fixture(scope="session")
def tiny_vision(tiny_data):
    """(tmp, cfg, metrics) after a 2-step pretrain_vision run."""
    from pipelines import pretrain_vision

    tmp, cfg = tiny_data
    return tmp, cfg, pretrain_vision.run(cfg)
