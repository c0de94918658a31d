"""A tiny real demo dataset for the captioner and reward tests: 3 oracle episodes written as LeRobot v3.

Imported by tests/models/test_captioner.py and test_reward.py (a module of its own, so that the
shared conftest.py stays the GCMP tests'). Frames are 64 x 128 to keep recording and decoding quick;
the models' towers are built from scratch at that size.
"""

from __future__ import annotations

from pathlib import Path

import pytest

IMAGE = (64, 128)
#: (task, level, seed): one-step, one-step and two-step episodes
EPISODES = [("visual_manipulation", "L1", 0), ("rotate", "L1", 1), ("same_shape", "L1", 2)]
TINY_VISION = {"stem_channels": [4, 8], "dim": 16, "layers": 1, "heads": 2}
#: a one-layer GIT text decoder for the captioner tests
TINY_GIT = {"hidden_size": 32, "num_hidden_layers": 1, "num_attention_heads": 2, "intermediate_size": 64,
            "hidden_dropout_prob": 0.0, "attention_probs_dropout_prob": 0.0, "max_position_embeddings": 64}
#: word forms of the tiny tag classes (texture / shape class index -> words)
TAGS = {"texture": ["", "red", "blue swirl"], "shape": ["", "block", "bowl"]}


def record_tiny_demos(root: Path) -> Path:
    """Record EPISODES with the task oracles into a new LeRobot dataset at ``root`` (returns it)."""
    from pipelines.datasets.demos import DemoWriter, record_oracle_episode
    from pipelines.sim.world import WorldConfig
    from pipelines.tasks.env import TabletopEnv

    wc = WorldConfig(image_height=IMAGE[0], image_width=IMAGE[1])
    writer = DemoWriter(root, fps=10, image_shape=IMAGE)
    for task, level, seed in EPISODES:
        env = TabletopEnv("vima", task, level, wc, segmentation=False, render_assets=False)
        try:
            ep = record_oracle_episode(env, seed=seed)
        finally:
            env.close()
        assert ep.success, f"the oracle failed on {task}/{level}/{seed}"
        writer.add_episode(ep)
    writer.finalize()
    return root


@pytest.fixture(scope="session")
def tiny_demos(tmp_path_factory) -> Path:
    """The ``lerobot`` folder of a 3-episode demo dataset (64 x 128 frames)."""
    return record_tiny_demos(tmp_path_factory.mktemp("multireact") / "demos" / "lerobot")


def tiny_stage_cfg(group: str, demos: Path, tmp: Path, overrides: dict | None = None):
    """The root config with ``conf/<group>/default.yaml``, every path under ``tmp`` and tiny sizes."""
    from omegaconf import OmegaConf

    from pipelines.config import compose, with_group

    cfg = with_group(compose(), group)
    g = cfg[group]
    g.demos_dir, g.heldout_dir = str(demos), None
    g.out_dir, g.checkpoint_dir, g.metrics = str(tmp / group), str(tmp / "ckpt" / group), str(tmp / f"{group}.json")
    g.curve, g.figure = str(tmp / "curves" / group), str(tmp / "figures" / f"{group}_learning_curve.png")
    g.test_per_task = 0
    g.model.image_size = list(IMAGE)
    g.model.vision_source = "scratch"
    g.model.vision = dict(TINY_VISION)
    if "ravens_dir" in g:   # the tests' own data only
        g.ravens_dir = None
    if "slots" in g.model:  # a scratch tower has no tag classes to copy names from
        g.model.slots = False
    small = {"max_steps": 3, "batch_size": 4, "eval_every": 2, "checkpoint_every": 2, "progress": False,
             "threads": 1, "warmup_steps": 1}
    g.train.update(small)
    g.lora.train.update(small)
    if overrides:
        cfg = OmegaConf.merge(cfg, OmegaConf.create({group: overrides}))
    return cfg
