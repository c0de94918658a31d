"""Reward: the r_t rule, CLIP wiring (frozen tower behind the pooler, LoRA only on CLIP's q / v), adapter
save / reload, training examples from the labels, and a few-step run of the train_reward stage on a tiny
real LeRobot dataset."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from pipelines.models.captioner import trainable_names
from pipelines.models.demo_clips import DemoEpisode, reward_examples
from pipelines.models.reward import (
    RewardConfig,
    RewardModel,
    TowerPooler,
    apply_lora,
    build_tokenizer,
    reward_rule,
    subgoal_reward,
)
from tests.models.multireact_fixtures import IMAGE, TINY_VISION, tiny_demos, tiny_stage_cfg  # noqa: F401

TINY_TEXT = {"hidden_size": 32, "num_hidden_layers": 1, "num_attention_heads": 2, "intermediate_size": 64,
             "max_position_embeddings": 24}
TINY_POOLER = {"dim": 32, "layers": 1, "heads": 2}
ASSERTIONS = ["the red block is in the blue bowl", "the red block is not in the blue bowl",
              "the green letter A is rotated 90 degrees", "the green letter A is not rotated 90 degrees"]


def tiny_model() -> RewardModel:
    cfg = RewardConfig(image_size=IMAGE, vision_source="scratch", vision=TINY_VISION, pooler=TINY_POOLER,
                       text=TINY_TEXT, projection_dim=16)
    torch.manual_seed(0)
    return RewardModel(cfg, build_tokenizer(cfg, ASSERTIONS))


def _batch(model: RewardModel):
    images = torch.rand(2, 3, *IMAGE, generator=torch.Generator().manual_seed(0))
    return {"pixel_values": model.pixel_values(images), "positive": [ASSERTIONS[0], ASSERTIONS[2]],
            "negative": [ASSERTIONS[1], ASSERTIONS[3]], "holds": torch.tensor([True, False])}


# ------------------------------------------------------------------------------ the rule
def test_reward_rule():
    assert reward_rule(0.5, 0.4, 4) == 0.25
    assert reward_rule(0.4, 0.4, 2) == 0.5          # a tie counts as "holds" (positive >= negative)
    assert reward_rule(0.3, 0.4, 2) == 0.0
    with pytest.raises(ValueError):
        reward_rule(1.0, 0.0, 0)


def test_subgoal_reward_follows_the_scores():
    m = tiny_model().eval()
    img = (np.random.default_rng(0).random((*IMAGE, 3)) * 255).astype(np.uint8)
    x = torch.from_numpy(img).permute(2, 0, 1).float()[None] / 255
    with torch.no_grad():
        s = m.pair_scores(m.pixel_values(x), [ASSERTIONS[0]], [ASSERTIONS[1]])[0]
    r = subgoal_reward(img, ASSERTIONS[0], ASSERTIONS[1], 3, model=m)
    assert r == (1 / 3 if s[0] >= s[1] else 0.0)
    assert subgoal_reward(img, ASSERTIONS[1], ASSERTIONS[0], 3, model=m) == (1 / 3 if s[1] >= s[0] else 0.0)
    with pytest.raises(ValueError):
        subgoal_reward(img[..., 0], ASSERTIONS[0], ASSERTIONS[1], 3, model=m)


# ------------------------------------------------------------------------------ examples from the labels
def _ep(subs):
    return DemoEpisode(0, "t", "L1", 0, 100, subs, [0, 99])


def test_reward_examples_skip_ambiguous_before_frames():
    s = lambda text, obj, start, end: {"text": text, "positive": f"{text} holds", "negative": f"{text} not",  # noqa: E731
                                       "start": start, "end": end, "objects": [obj]}
    ep = _ep([s("move x to the left", "x", 0, 30), s("move y to the top", "y", 30, 60),
              s("move x to the left", "x", 60, 100)])
    direct = [(e.subgoal, e.frame, e.holds) for e in reward_examples([ep])]
    assert (0, 29, True) in direct and (0, 0, False) in direct
    assert (2, 99, True) in direct and not any(g == 2 and not h for g, _, h in direct)  # repeated positive
    ext = [(e.subgoal, e.frame, e.holds) for e in reward_examples([ep], extended=True)]
    assert (0, 59, True) in ext and (0, 99, True) not in ext     # until x moves again
    assert (1, 0, False) in ext                                   # y had not moved before
    assert all(e.direct for e in reward_examples([ep]))


# ------------------------------------------------------------------------------ wiring
def test_pooler_replaces_clip_vision_and_tower_is_frozen():
    m = tiny_model()
    assert isinstance(m.base.vision_model, TowerPooler)
    assert not any(p.requires_grad for p in m.base.vision_model.tower.parameters())
    loss, logs = m.loss(_batch(m))
    loss.backward()
    assert torch.isfinite(loss) and {"pair_loss", "clip_loss", "pair_acc"} <= set(logs)
    assert all(p.grad is None for p in m.base.vision_model.tower.parameters())
    assert m.base.vision_model.cls.grad is not None and m.base.text_projection.weight.grad is not None


def test_lora_only_on_clip_q_v():
    m = apply_lora(tiny_model())
    names = trainable_names(m)
    lora = [n for n in names if "lora_" in n]
    assert lora and all(".q_proj." in n or ".v_proj." in n for n in lora)
    assert all("tower" not in n for n in names)
    assert {n for n in names if "lora_" not in n} and all(
        any(t in n for t in ("visual_projection", "text_projection", "logit_scale")) for n in names if "lora_" not in n)


def test_adapter_saves_apart_and_reloads_to_identical_outputs(tmp_path):
    m = apply_lora(tiny_model())
    with torch.no_grad():
        for n, p in m.named_parameters():
            if "lora_B" in n:
                p.normal_(0, 0.5)
    m.eval()
    b = _batch(m)
    with torch.no_grad():
        want = m.pair_scores(b["pixel_values"], b["positive"], b["negative"])
    m.save_pretrained(tmp_path / "rw")
    assert (tmp_path / "rw" / "adapter" / "adapter_model.safetensors").exists()
    back = RewardModel.from_pretrained(tmp_path / "rw")
    with torch.no_grad():
        got = back.pair_scores(b["pixel_values"], b["positive"], b["negative"])
    assert torch.allclose(want, got, atol=1e-5)


# ------------------------------------------------------------------------------ the stage
def test_train_reward_stage_few_steps(tiny_demos, tmp_path):  # noqa: F811
    from pipelines import train_reward

    cfg = tiny_stage_cfg("reward", tiny_demos, tmp_path, {
        "heldout_dir": str(tiny_demos), "eval_batch_size": 8,
        "model": {"pooler": TINY_POOLER, "text": TINY_TEXT, "projection_dim": 16},
        "lora": {"enabled": True}})
    m = train_reward.run(cfg)
    assert m["train"]["phases"]["base"]["steps"] == 3 and m["train"]["phases"]["lora"]["steps"] == 3
    t = m["test_L1"]
    assert t["pairs"] == 8 and 0.0 <= t["agreement"] <= 1.0   # 1 + 1 + 2 sub-goals, before and after each
    assert set(t["per_kind"]) >= {"put_in", "rotate"}
    out = tmp_path / "reward"
    assert json.loads((out / "metrics.json").read_text())["test_L1"]["pairs"] == 8
    assert (out / "adapter" / "adapter_config.json").exists() and "| test_L1 | 8 |" in (out / "README.md").read_text()
    assert (tmp_path / "figures" / "reward_learning_curve.png").exists()
    back = RewardModel.from_pretrained(out)
    img = np.zeros((*IMAGE, 3), np.uint8)
    assert subgoal_reward(img, "the red block is in the blue bowl", "the red block is not in the blue bowl", 2,
                          model=back) in (0.0, 0.5)


def test_object_tags_enter_the_pooler_through_the_text_tower_embeddings():
    classes = {"texture": ["background", "red", "blue_swirl"], "shape": ["background", "block", "bowl"]}
    cfg = RewardConfig(image_size=IMAGE, vision_source="scratch", vision={**TINY_VISION, "classes": classes},
                       pooler=TINY_POOLER, text=TINY_TEXT, projection_dim=16,
                       tags={"texture": ["", "red", "blue swirl"], "shape": ["", "block", "bowl"]})
    torch.manual_seed(0)
    m = RewardModel(cfg, build_tokenizer(cfg, ASSERTIONS + ["blue swirl bowl"]))
    pooler = m.base.vision_model
    assert pooler.tags is not None and pooler.tag_heads == ("texture", "shape")
    emb = m.base.text_model.embeddings.token_embedding
    assert pooler.tags._embeddings[0] is emb and "tags" not in {n.split(".")[0] for n, _ in pooler.named_parameters()}
    loss, _ = m.loss(_batch(m))
    loss.backward()
    assert pooler.tag_proj.weight.grad is not None


@pytest.mark.slow
def test_bench_captioner_reward_tiny():
    from pipelines.models.bench_multireact import bench_captioner_reward

    r = bench_captioner_reward(steps=1, repeats=1, threads=1, tiny=True)
    assert r["captioner"]["train_samples_per_s"]["k3"] > 0 and r["captioner"]["video_captioning_ms"] > 0
    assert r["reward"]["train_samples_per_s"] > 0 and r["reward"]["subgoal_reward_ms"] > 0


def test_paper_profile_path_loads_a_clip_checkpoint_with_lora_on_both_towers(tmp_path):
    """A local stand-in for a published CLIP (clip_source = its folder, vision_source = clip)."""
    from transformers import CLIPConfig, CLIPModel

    cfg0 = RewardConfig(tokenizer="words")
    tok = build_tokenizer(cfg0, ASSERTIONS)
    cc = CLIPConfig(text_config={**TINY_TEXT, "vocab_size": len(tok), "pad_token_id": tok.pad_token_id,
                                 "bos_token_id": tok.bos_token_id, "eos_token_id": tok.eos_token_id},
                    vision_config={"hidden_size": 32, "num_hidden_layers": 1, "num_attention_heads": 2,
                                   "intermediate_size": 64, "image_size": 32, "patch_size": 16}, projection_dim=16)
    CLIPModel(cc).save_pretrained(tmp_path / "clip")
    tok.save_pretrained(tmp_path / "clip")
    cfg = RewardConfig(image_size=IMAGE, vision_source="clip", clip_source=str(tmp_path / "clip"),
                       tokenizer=str(tmp_path / "clip"))
    m = apply_lora(RewardModel(cfg, build_tokenizer(cfg, [])))
    assert not m.caches_features
    lora = [n for n in trainable_names(m) if "lora_" in n]
    assert any("vision_model" in n for n in lora) and any("text_model" in n for n in lora)
    assert all(".q_proj." in n or ".v_proj." in n for n in lora)
    b = _batch(m)
    assert b["pixel_values"].shape == (2, 3, 32, 32)
    loss, _ = m.loss(b)
    assert torch.isfinite(loss)
    m.save_pretrained(tmp_path / "adapted")
    back = RewardModel.from_pretrained(tmp_path / "adapted")
    m.eval()
    with torch.no_grad():
        assert torch.allclose(m.pair_scores(b["pixel_values"], b["positive"], b["negative"]),
                              back.pair_scores(b["pixel_values"], b["positive"], b["negative"]), atol=1e-5)


def test_renaming_moves_the_pooler_tags_and_resets():
    classes = {"texture": ["background", "red", "blue_swirl"], "shape": ["background", "block", "bowl"]}
    cfg = RewardConfig(image_size=IMAGE, vision_source="scratch", vision={**TINY_VISION, "classes": classes},
                       pooler=TINY_POOLER, text=TINY_TEXT, projection_dim=16,
                       tags={"texture": ["", "red", "blue swirl"], "shape": ["", "block", "bowl"]})
    torch.manual_seed(0)
    m = RewardModel(cfg, build_tokenizer(cfg, ASSERTIONS + ["blue swirl bowl"])).eval()
    b = _batch(m)
    with torch.no_grad():
        plain = m.image_embeds(b["pixel_values"])
        loss, _ = m.loss({**b, "renaming": {"texture": torch.tensor([0, 2, 1])}})
        assert torch.isfinite(loss) and m.base.vision_model.renaming is None
        m.base.vision_model.renaming = {"texture": torch.tensor([0, 2, 1])}
        swapped = m.image_embeds(b["pixel_values"])
    assert not torch.allclose(plain, swapped)
