"""The imitation-learning actor: network shapes, rotation conventions, expert steps from a tiny real
ravens dataset (both sources), a few-step training run of the stage, save / load, and ILActor on a
real env."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from pipelines.models.actor import (
    ActorConfig,
    ActorNet,
    ILActor,
    images_to_tensor,
    rotated_crops,
    rotation_angles,
    rotation_bin,
)

IMAGE = (64, 128)
#: (task, seed): one pick-place, one to three pick-places, and pushes (the spatula)
EPISODES = [("packing_shapes", 0), ("put_block_in_bowl", 1), ("separating_piles", 2)]
TINY = {"image_size": list(IMAGE), "widths": [8, 16], "decoder_widths": [8], "n_rotations": 4, "crop": 16,
        "crop_widths": [8]}


def _fake_embed(texts):
    """Deterministic stand-in for the sentence model (a hash of the text, unit length)."""
    out = []
    for t in texts:
        v = np.random.default_rng(abs(hash(t)) % 2**32).standard_normal(384).astype(np.float32)
        out.append(v / np.linalg.norm(v))
    return np.stack(out)


def _world(size=IMAGE):
    from pipelines.sim.world import WorldConfig

    return WorldConfig(image_height=size[0], image_width=size[1])


@pytest.fixture(scope="module")
def tiny_ravens(tmp_path_factory) -> Path:
    """The ``lerobot`` folder of a 3-episode ravens demo dataset at 64 x 128."""
    from pipelines.datasets.demos import DemoWriter, record_oracle_episode
    from pipelines.tasks.env import TabletopEnv

    root = tmp_path_factory.mktemp("actor") / "demos" / "lerobot"
    writer = DemoWriter(root, fps=10, image_shape=IMAGE, repo_id="local/ravens_demos")
    for task, seed in EPISODES:
        env = TabletopEnv("ravens", task, "seen", _world(), segmentation=False, render_assets=False)
        try:
            ep = record_oracle_episode(env, seed=seed)
        finally:
            env.close()
        assert ep.success, f"the oracle failed on {task}/{seed}"
        writer.add_episode(ep)
    writer.finalize()
    return root


# ------------------------------------------------------------------------------ the network
def test_shapes_and_targets():
    cfg = ActorConfig(**TINY)
    net = ActorNet(cfg)
    x, lang = torch.rand(3, 3, *IMAGE), torch.randn(3, 384)
    uv = torch.tensor([[5.0, 5.0], [65.0, 33.0], [120.0, 60.0]])
    out = net(x, lang, pick_uv=uv)
    assert out["pick"].shape == out["place"].shape == (3, 32, 64) == (3, *cfg.grid)
    t = net.target_map(uv)
    assert torch.allclose(t.sum(1), torch.ones(3))
    assert int(t[1].argmax()) == 16 * 64 + 32  # the cell under pixel (65, 33) at stride 2
    assert net.rotation_logits(x, lang, uv, uv).shape == (3, 4)
    pred = net.predict(x, lang)
    assert pred["pick_uv"].shape == (3, 2) and pred["rotation"].shape == (3,)
    assert torch.all((pred["pick_uv"] >= 0) & (pred["pick_uv"] <= torch.tensor([128.0, 64.0])))


def test_config_fails_naming_the_field():
    with pytest.raises(ValueError, match="decoder_widths"):
        ActorConfig(**{**TINY, "decoder_widths": [8, 8]})
    with pytest.raises(ValueError, match="unknown keys"):
        ActorConfig.from_dict({**TINY, "width": 3})
    with pytest.raises(ValueError, match="out_stride"):
        ActorConfig(**{**TINY, "out_stride": 3})


def test_rotation_bins_and_crop_direction():
    a = rotation_angles(24)
    assert np.allclose(a[rotation_bin(a, 24)], a) and rotation_bin(math.radians(-15), 24) == 23
    # a bright pixel 6 px above the centre (+x on the table); after a +90 degree yaw (x toward +y)
    # it lies at +y, which the top camera shows to the left
    img = torch.zeros(1, 3, 41, 41)
    img[0, :, 14, 20] = 1.0  # row 14 = 6 rows above the centre (20, 20)
    crops = rotated_crops(img, torch.tensor([[20.5, 20.5]]), 13, torch.tensor([0.0, math.pi / 2]))
    r0 = torch.nonzero(crops[0, 0, 0] > 0.5)[0].tolist()
    r90 = torch.nonzero(crops[0, 1, 0] > 0.5)[0].tolist()
    assert r0 == [0, 6] and r90 == [6, 0]  # (row, col) in the 13 x 13 crop: above, then left of its centre


# ------------------------------------------------------------------------------ the data
def test_dataset_and_replay_give_the_same_steps(tiny_ravens):
    from pipelines.datasets.actor_steps import load_steps, pixel_labels, split_episodes
    from pipelines.sim.world import World

    a, _ = load_steps(tiny_ravens, "dataset", "local/ravens_demos")
    b, _ = load_steps(tiny_ravens, "replay", "local/ravens_demos", "ravens", _world())
    assert len(a) == len(b) >= 4
    assert [(s.task, s.step, s.text, s.primitive, s.pose0) for s in a] == \
        [(s.task, s.step, s.text, s.primitive, s.pose0) for s in b]
    assert {s.primitive_name for s in a} == {"pick_place", "push"}
    # the video frames are lossy copies of the replayed ones
    err = np.mean([np.abs(x.image.astype(float) - y.image.astype(float)).mean() for x, y in zip(a, b, strict=True)])
    assert err < 8.0, err
    # the image before a later action shows the scene the earlier one left: not the reset frame
    piles = [s for s in a if s.task == "separating_piles"]
    assert len(piles) >= 2 and np.abs(piles[1].image.astype(float) - piles[0].image.astype(float)).mean() > 0.1
    w = World([], _world())
    p0, p1 = pixel_labels(a, w.camera("top"))
    w.close()
    assert np.all((p0 >= 0) & (p0 <= [128, 64])) and np.all((p1 >= 0) & (p1 <= [128, 64]))
    train, test = split_episodes(a, test_per_task=1)
    assert sorted(train + test) == list(range(len(a))) and not test  # one episode per task stays in training


def test_replay_refuses_a_demo_the_oracle_no_longer_makes(tiny_ravens, tmp_path):
    import shutil

    from pipelines.datasets.actor_steps import steps_from_replay

    root = tmp_path / "lerobot"
    shutil.copytree(tiny_ravens, root)
    side = root / "meta" / "subgoals.jsonl"
    lines = [json.loads(x) for x in side.read_text().splitlines()]
    lines[0]["actions"][0]["pose0"][0] += 0.01
    side.write_text("".join(json.dumps(x) + "\n" for x in lines))
    with pytest.raises(ValueError, match="differs from the demo"):
        steps_from_replay(root, "ravens", _world())


# ------------------------------------------------------------------------------ the stage
def _stage_cfg(demos: Path, tmp: Path, **actor):
    from omegaconf import OmegaConf

    from pipelines.config import compose

    cfg = compose(["sim.image_height=64", "sim.image_width=128"])
    a = cfg.actor
    a.demos_dir, a.out_dir, a.headline = str(demos), str(tmp / "actor"), str(tmp / "actor.json")
    a.checkpoint_dir, a.curve, a.figure = str(tmp / "ckpt"), str(tmp / "curves" / "actor"), str(tmp / "fig.png")
    a.test_per_task = 0
    a.model = OmegaConf.create(TINY)
    a.train.update({"max_steps": 40, "batch_size": 4, "lr": 3e-3, "warmup_steps": 2, "eval_every": 0,
                    "checkpoint_every": 0, "log_every": 5, "progress": False, "threads": 1})
    a.rollout.update({"episodes": 1, "tasks": ["packing_shapes"]})
    return OmegaConf.merge(cfg, OmegaConf.create({"actor": actor}))


def test_train_actor_stage_few_steps_lowers_the_loss_and_round_trips(tiny_ravens, tmp_path):
    from pipelines import train_actor

    cfg = _stage_cfg(tiny_ravens, tmp_path)
    m = train_actor.run(cfg)
    rows = [r for r in json.loads((tmp_path / "curves" / "actor.json").read_text()) if "loss" in r]
    assert rows[-1]["loss"] < 0.8 * rows[0]["loss"], [r["loss"] for r in rows]
    assert m["train"]["steps"] == 40 and m["train"]["stopped_by"] == "max_steps"
    assert m["data"]["steps"] >= 4 and m["train_fit"]["steps"] == m["data"]["steps"]
    assert 0.0 <= m["rollout"]["per_task"]["packing_shapes"]["mean_score"] <= 1.0
    assert (tmp_path / "fig.png").exists() and (tmp_path / "curves" / "actor_train.csv").exists()
    detail = json.loads((tmp_path / "actor" / "metrics.json").read_text())
    assert detail["rollout_mean_score"] == m["rollout_mean_score"] and detail["train"]["minutes"] > 0
    assert not (tmp_path / "actor.json").exists()  # run() writes no headline; the command line does
    head = train_actor.headline(cfg, m)
    assert str(head.path) == str(tmp_path / "actor.json")
    assert head.numbers["rollout_score"] == round(m["rollout_mean_score"], 4)
    # save / load: the reloaded network predicts the same
    net = ActorNet.from_pretrained(tmp_path / "actor")
    assert net.config == ActorConfig(**TINY)
    x, lang = torch.rand(2, 3, *IMAGE), torch.randn(2, 384)
    again = ActorNet.from_pretrained(tmp_path / "actor").predict(x, lang)
    first = net.predict(x, lang)
    for k in ("pick_uv", "place_uv", "rotation"):
        assert torch.equal(first[k], again[k])
    assert "ILActor.from_pretrained" in (tmp_path / "actor" / "README.md").read_text()


def test_the_stage_starts_afresh_when_the_datasets_bytes_change(tiny_ravens, tmp_path):
    """The same episodes and labels re-encoded (another codec) are other training data: a finished checkpoint
    of the old bytes is not resumed (it was, when the fingerprint knew only the sub-goal sidecar)."""
    import shutil

    from pipelines import train_actor

    demos = tmp_path / "lerobot"
    shutil.copytree(tiny_ravens, demos)
    cfg = _stage_cfg(demos, tmp_path / "run", train={"max_steps": 4, "checkpoint_every": 4})
    assert not train_actor.run(cfg)["train"]["resumed"]
    assert train_actor.run(cfg)["train"]["resumed"]                 # nothing changed: the checkpoint is reused
    info = demos / "meta" / "info.json"
    info.write_text(info.read_text() + "\n")                        # any other byte of the dataset
    assert not train_actor.run(cfg)["train"]["resumed"]


def test_stage_config_errors_name_the_field(tiny_ravens, tmp_path):
    from pipelines import train_actor
    from pipelines.config import ConfigError

    with pytest.raises(ConfigError, match="actor.frames"):
        train_actor.run(_stage_cfg(tiny_ravens, tmp_path, frames="video"))
    with pytest.raises(ConfigError, match="actor.rollout.seed_start"):
        train_actor.run(_stage_cfg(tiny_ravens, tmp_path, rollout={"seed_start": 5}))
    with pytest.raises(ConfigError, match="image_size"):
        train_actor.run(_stage_cfg(tiny_ravens, tmp_path, model={"image_size": [128, 256]}))


# ------------------------------------------------------------------------------ the actor on a real env
@pytest.mark.parametrize("task", ["stack_block_pyramid", "separating_piles"])
def test_ilactor_act_gives_a_valid_in_workspace_action(task, tmp_path):
    from pipelines.tasks.env import TabletopEnv, parse_action

    ActorNet(ActorConfig(**TINY)).save_pretrained(tmp_path / "actor")
    actor = ILActor.from_pretrained(tmp_path / "actor", embed=_fake_embed)
    env = TabletopEnv("ravens", task, "seen", _world(), segmentation=False, render_assets=False)
    try:
        obs, _ = env.reset(seed=3)
        a = actor.act(env, obs, env.episode.subgoals[0]["text"])
        assert a["primitive"] == ("push" if task == "separating_piles" else "pick_place")
        act = parse_action(a)
        assert not isinstance(act, str), act
        c = env.world_config
        for x, y in (act.pose0, act.pose1):
            assert c.workspace_x[0] <= x <= c.workspace_x[1] and c.workspace_y[0] <= y <= c.workspace_y[1]
        _, _, _, _, info = env.step(a)
        assert not str(info["reason"]).startswith("invalid action"), info["reason"]
        assert set(actor.last) >= {"pick_uv", "place_uv"}
    finally:
        env.close()


def test_ilactor_refuses_images_of_another_size(tmp_path):
    from pipelines.tasks.env import TabletopEnv

    actor = ILActor(ActorNet(ActorConfig(**TINY)), embed=_fake_embed)
    env = TabletopEnv("ravens", "packing_shapes", "seen", _world((128, 256)), segmentation=False,
                      render_assets=False)
    try:
        obs, _ = env.reset(seed=0)
        with pytest.raises(ValueError, match="trained on"):
            actor.act(env, obs, "put the red ring in the brown box")
    finally:
        env.close()


def test_images_to_tensor_range():
    x = images_to_tensor(np.full((2, 4, 4, 3), 255, np.uint8))
    assert x.shape == (2, 3, 4, 4) and float(x.max()) == 1.0


def test_the_actor_benchmark_times_a_training_step_and_an_act():
    from pipelines.models.bench import BENCHES, bench_models

    assert "actor" in BENCHES
    threads = torch.get_num_threads()
    try:
        out = bench_models(steps=1, queries=1, only=["actor"], threads=1)["actor"]
    finally:
        torch.set_num_threads(threads)
    assert out["threads"] == 1 and out["batch_size"] >= 1 and out["parameters"] > 0
    assert out["train_samples_per_s"] > 0 and out["train_ms_per_step"] > 0 and out["infer_ms_per_act"] > 0
