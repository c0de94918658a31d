"""Reward: the r_t rule, CLIP wiring (frozen tower behind the pooler, LoRA only on CLIP's q / v), adapter
save / reload, training examples from the labels, the (start frame, current frame) input actually used
by a tiny model trained a few steps on real demo frames, any sentence scored, and a few-step run of the
train_reward stage on a tiny real LeRobot dataset (two suites)."""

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
    sentence_reward,
    subgoal_reward,
)
from tests.models.multireact_fixtures import IMAGE, TINY_VISION, tiny_demos, tiny_stage_cfg  # noqa: F401

TINY_TEXT = {"hidden_size": 32, "num_hidden_layers": 1, "num_attention_heads": 2, "intermediate_size": 64,
             "max_position_embeddings": 24}
TINY_POOLER = {"dim": 32, "layers": 1, "heads": 2}
ASSERTIONS = ["the red block is in the blue bowl", "the red block is not in the blue bowl",
              "the green letter A is rotated 90 degrees", "the green letter A is not rotated 90 degrees"]


SENTENCES = ["put the red block into the blue bowl", "rotate the green letter A 90 degrees"]


def tiny_config(**kw) -> RewardConfig:
    return RewardConfig(**{"image_size": IMAGE, "vision_source": "scratch", "vision": TINY_VISION,
                           "pooler": TINY_POOLER, "text": TINY_TEXT, "projection_dim": 16, "change_cells": 4,
                           "fuse_text": True, **kw})


def tiny_model(**kw) -> RewardModel:
    cfg = tiny_config(**kw)
    torch.manual_seed(0)
    return RewardModel(cfg, build_tokenizer(cfg, ASSERTIONS + SENTENCES + ["not"]))


def _batch(model: RewardModel):
    shape = (2, 2, 3, *IMAGE) if model.config.frames > 1 else (2, 3, *IMAGE)
    images = torch.rand(*shape, generator=torch.Generator().manual_seed(0))
    if model.config.condition == "sentence":
        pos, neg = model.assertions(SENTENCES)
    else:
        pos, neg = [ASSERTIONS[0], ASSERTIONS[2]], [ASSERTIONS[1], ASSERTIONS[3]]
    return {"pixel_values": model.pixel_values(images), "positive": pos, "negative": neg, "sentence": SENTENCES,
            "holds": torch.tensor([True, False])}


# ------------------------------------------------------------------------------ the rule
def test_reward_rule():
    assert reward_rule(0.5, 0.4, 4) == 0.25
    assert reward_rule(0.4, 0.4, 2) == 0.5          # a tie counts as "holds" (positive >= negative)
    assert reward_rule(0.3, 0.4, 2) == 0.0
    with pytest.raises(ValueError):
        reward_rule(1.0, 0.0, 0)


def test_subgoal_reward_follows_the_scores():
    m = tiny_model().eval()
    rng = np.random.default_rng(0)
    start, img = ((rng.random((*IMAGE, 3)) * 255).astype(np.uint8) for _ in range(2))
    x = torch.stack([torch.from_numpy(a).permute(2, 0, 1).float() / 255 for a in (start, img)])[None]
    (pos,), (neg,) = m.assertions([SENTENCES[0]])
    assert (pos, neg) == (SENTENCES[0], f"not {SENTENCES[0]}")
    with torch.no_grad():
        s = m.pair_scores(m.pixel_values(x), [pos], [neg], [SENTENCES[0]])[0]
    r = sentence_reward(start, img, SENTENCES[0], 3, model=m)
    assert r == (1 / 3 if s[0] >= s[1] else 0.0)
    assert subgoal_reward(img, pos, neg, 3, model=m, start=start, sentence=SENTENCES[0]) == r
    with pytest.raises(ValueError):
        sentence_reward(start, img[..., 0], SENTENCES[0], 3, model=m)
    with pytest.raises(ValueError, match="start frame"):
        sentence_reward(start[:, :10], img, SENTENCES[0], 3, model=m)


def test_any_sentence_is_scored_and_changes_the_score():
    """No plan is looked up: a sentence never seen in training (unknown words included) is scored, and
    the pooler reads it (fuse_text), so another sentence gives another image embedding."""
    m = tiny_model().eval()
    b = _batch(m)
    pv = b["pixel_values"][:1]
    with torch.no_grad():
        e1 = m.image_embeds(pv, ["put the red block into the blue bowl"])
        e2 = m.image_embeds(pv, ["sweep the purple gizmo onto the moon"])
    assert not torch.allclose(e1, e2)
    img = np.zeros((*IMAGE, 3), np.uint8)
    assert sentence_reward(img, img, "sweep the purple gizmo onto the moon", 4, model=m) in (0.0, 0.25)


def test_the_start_frame_enters_the_score():
    m = tiny_model().eval()
    b = _batch(m)
    pv = b["pixel_values"][:1]
    other_start = torch.cat([pv[:, 1:], pv[:, 1:]], 1)  # start = now: nothing happened
    with torch.no_grad():
        a = m.pair_scores(pv, b["positive"][:1], b["negative"][:1], SENTENCES[:1])
        c = m.pair_scores(other_start, b["positive"][:1], b["negative"][:1], SENTENCES[:1])
    assert not torch.allclose(a, c)
    with pytest.raises(ValueError, match="2 frame"):
        m.pair_scores(pv[:, 1], b["positive"][:1], b["negative"][:1], SENTENCES[:1])


def test_a_tiny_model_learns_what_only_the_start_frame_shows(tiny_demos):  # noqa: F811
    """Real demo frames: the frame after sub-goal i, judged against sub-goal i's sentence, holds when the
    start is the frame before the sub-goal and does not when the start is that frame itself. The current
    frame and the sentence are the same, so only the start frame can tell: a two-frame model trained a
    few dozen steps gets every pair right; a one-frame model cannot (it says the same for both)."""
    from pipelines.models.demo_clips import load_demo_episodes

    eps = load_demo_episodes(tiny_demos, keep="boundaries")
    pairs = []  # (episode, start, now, sentence, holds)
    for e, ep in enumerate(eps):
        b = ep.boundaries
        for i, sub in enumerate(ep.sub_instructions):
            pairs += [(e, b[i], b[i + 1], sub["text"], True), (e, b[i + 1], b[i + 1], sub["text"], False)]
    frames = lambda e, i: torch.from_numpy(eps[e].frames[i]).permute(2, 0, 1).float() / 255  # noqa: E731
    images = torch.stack([torch.stack([frames(e, s), frames(e, n)]) for e, s, n, _, _ in pairs])
    sentences = [p[3] for p in pairs]
    holds = torch.tensor([p[4] for p in pairs])

    def train(frames_in: int):
        torch.manual_seed(0)
        cfg = tiny_config(frames=frames_in, change_cells=4 if frames_in == 2 else 0)
        m = RewardModel(cfg, build_tokenizer(cfg, sentences + ["not"]))
        x = m.pixel_values(images if frames_in == 2 else images[:, 1])
        opt = torch.optim.AdamW([p for p in m.parameters() if p.requires_grad], lr=3e-3)
        pos, neg = m.assertions(sentences)
        for _ in range(60):
            loss, _ = m.loss({"pixel_values": x, "positive": pos, "negative": neg, "sentence": sentences,
                              "holds": holds})
            opt.zero_grad()
            loss.backward()
            opt.step()
        return m.judge(x, pos, neg, features=True, sentences=sentences)

    said = train(2)
    assert (said == holds.numpy()).all(), said
    said1 = train(1)
    assert (said1[0::2] == said1[1::2]).all()  # same current frame and sentence: the same answer


# ------------------------------------------------------------------------------ examples from the labels
def _ep(subs):
    return DemoEpisode(0, "t", "L1", 0, 100, subs, [0, 99])


def test_reward_examples_skip_ambiguous_before_frames():
    s = lambda text, obj, start, end: {"text": text, "positive": f"{text} holds", "negative": f"{text} not",  # noqa: E731
                                       "start": start, "end": end, "objects": [obj]}
    ep = _ep([s("move x to the left", "x", 0, 30), s("move y to the top", "y", 30, 60),
              s("move x to the left", "x", 60, 100)])
    direct = [(e.subgoal, e.start, e.frame, e.holds) for e in reward_examples([ep])]
    assert (0, 0, 29, True) in direct and (0, 0, 0, False) in direct
    assert (1, 29, 59, True) in direct and (1, 29, 29, False) in direct    # start: the boundary before the sub-goal
    assert (2, 59, 99, True) in direct and not any(g == 2 and not h for g, _, _, h in direct)  # repeated positive
    assert all(e.direct and e.pair in ("after", "before") for e in reward_examples([ep]))
    assert all(e.text == ep.sub_instructions[e.subgoal]["text"] for e in reward_examples([ep]))
    ext = [(e.subgoal, e.start, e.frame, e.holds) for e in reward_examples([ep], extended=True)]
    assert (0, 0, 59, True) in ext and (0, 0, 99, True) not in ext     # until x moves again
    other = [(e.subgoal, e.start, e.frame, e.holds) for e in reward_examples([ep], others=True) if e.pair == "other"]
    # sub-goal 1 (y) judged on sub-goal 0's change: x moved, y did not; nothing for the repeated sub-goal 2
    assert other == [(1, 0, 29, False)]


def test_other_pairs_stop_at_the_objects_previous_move():
    s = lambda text, obj, start, end: {"text": text, "positive": f"{text} holds", "negative": f"{text} not",  # noqa: E731
                                       "start": start, "end": end, "objects": [obj]}
    ep = _ep([s("move y to the top", "y", 0, 20), s("move x to the right", "x", 20, 40),
              s("move z to the top", "z", 40, 60), s("put x back where it was", "x", 60, 100)])
    other = {(e.start, e.frame) for e in reward_examples([ep], others=True) if e.pair == "other" and e.subgoal == 3}
    assert other == {(39, 59), (19, 39)}   # z's move, then x's own earlier move (not to this goal); not y's
    assert all(not e.holds for e in reward_examples([ep], others=True) if e.pair == "other")


# ------------------------------------------------------------------------------ wiring
def test_swapped_sentences_change_only_what_the_sentence_says():
    from pipelines.models.demo_clips import swapped_examples

    sub = {"text": "rotate the red letter R 90 degrees", "kind": "rotate", "positive": "p", "negative": "n",
           "start": 0, "end": 40, "objects": ["red letter R"]}
    back = {"text": "put the red letter R back where it was", "kind": "put_back", "positive": "p", "negative": "n",
            "start": 40, "end": 100, "objects": ["red letter R"]}
    ep = DemoEpisode(0, "t", "L1", 3, 100, [sub, back], [0, 99],
                     objects=[{"description": "red letter R"}, {"description": "blue bowl"}])
    ex = swapped_examples([ep])
    rot = [e.text for e in ex if e.subgoal == 0]
    assert "rotate the blue bowl 90 degrees" in rot
    assert any(t.startswith("rotate the red letter R ") and t.endswith(" degrees") and " 90 " not in t for t in rot)
    assert not any(e.subgoal == 1 for e in ex)   # "the blue bowl back where it was": it never left, so it may hold
    assert all(not e.holds and (e.start, e.frame) == (ep.boundaries[e.subgoal], ep.boundaries[e.subgoal + 1])
               for e in ex)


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
        want = m.pair_scores(b["pixel_values"], b["positive"], b["negative"], b["sentence"])
    m.save_pretrained(tmp_path / "rw")
    assert (tmp_path / "rw" / "adapter" / "adapter_model.safetensors").exists()
    back = RewardModel.from_pretrained(tmp_path / "rw")
    with torch.no_grad():
        got = back.pair_scores(b["pixel_values"], b["positive"], b["negative"], b["sentence"])
    assert torch.allclose(want, got, atol=1e-5)


# ------------------------------------------------------------------------------ the stage
def test_train_reward_stage_few_steps(tiny_demos, tmp_path):  # noqa: F811
    from pipelines import train_reward

    cfg = tiny_stage_cfg("reward", tiny_demos, tmp_path, {
        "heldout_dir": str(tiny_demos), "eval_batch_size": 8,
        # the same tiny dataset stands in for a second suite: trained on together, evaluated apart
        "more_suites": {"ravens": {"demos_dir": str(tiny_demos), "heldout_dir": str(tiny_demos),
                                   "repo_id": "local/vima_demos"}},
        "model": {"pooler": TINY_POOLER, "text": TINY_TEXT, "projection_dim": 16, "change_cells": 4},
        "lora": {"enabled": True}})
    m = train_reward.run(cfg)
    assert m["train"]["phases"]["base"]["steps"] == 3 and m["train"]["phases"]["lora"]["steps"] == 3
    assert m["train"]["episodes"] == 6                          # both suites' episodes
    t = m["test_L1"]
    assert t["pairs"] == 8 and 0.0 <= t["agreement"] <= 1.0   # 1 + 1 + 2 sub-goals, before and after each
    assert t["other_pairs"] == 1 and t["other_agreement"] in (0.0, 1.0)  # same_shape's 2nd judged on its 1st move
    assert t["swapped_pairs"] >= 4 and 0.0 <= t["swapped_agreement"] <= 1.0  # counterfactual sentences
    # "the frame changed" agrees on every direct pair and no discriminative (other + swapped) one
    assert t["change_detector"] == {"agreement": 1.0, "discriminative_agreement": 0.0}
    n_disc = t["other_pairs"] + t["swapped_pairs"]
    assert round(t["discriminative_agreement"] * n_disc) == round(
        t["other_agreement"] * t["other_pairs"] + t["swapped_agreement"] * t["swapped_pairs"])
    assert set(t["per_kind"]) >= {"put_in", "rotate"}
    assert m["ravens/test_L1"]["pairs"] == 8                   # the second suite's sets carry its prefix
    assert set(m["per_suite"]) == {"vima", "ravens"} and m["per_suite"]["ravens"]["test_L1"]["pairs"] == 8
    out = tmp_path / "reward"
    assert json.loads((out / "metrics.json").read_text())["test_L1"]["pairs"] == 8
    assert (out / "adapter" / "adapter_config.json").exists() and "| test_L1 | 8 |" in (out / "README.md").read_text()
    assert (tmp_path / "figures" / "reward_learning_curve.png").exists()
    back = RewardModel.from_pretrained(out)
    assert back.config.frames == 2 and back.config.fuse_text
    img = np.zeros((*IMAGE, 3), np.uint8)
    assert sentence_reward(img, img, "put the red block into the blue bowl", 2, model=back) in (0.0, 0.5)
    # MultiReAct's tool: any captioned sentence (none of these is in a plan), the loop's start frame passed
    from types import SimpleNamespace

    from pipelines.agents.multireact_tools import LearnedReward

    env = SimpleNamespace(world=SimpleNamespace(render=lambda camera: img))
    tool = LearnedReward(str(out))
    caps = ["put the purple gizmo onto the moon", "rotate the red letter R 45 degrees"]
    assert tool.reads_start and tool(env, 1, caps, start=np.full_like(img, 255)) in (0.0, 0.5)
    with pytest.raises(ValueError, match="no sub-instruction"):
        tool(env, 2, caps)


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
    assert b["pixel_values"].shape == (2, 2, 3, 32, 32)   # (start, now), each resized for CLIP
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
        plain = m.image_embeds(b["pixel_values"], b["sentence"])
        loss, _ = m.loss({**b, "renaming": {"texture": torch.tensor([0, 2, 1])}})
        assert torch.isfinite(loss) and m.base.vision_model.renaming is None
        m.base.vision_model.renaming = {"texture": torch.tensor([0, 2, 1])}
        swapped = m.image_embeds(b["pixel_values"], b["sentence"])
    assert not torch.allclose(plain, swapped)


def test_the_loops_reward_tool_computes_each_frames_tower_once_and_scores_as_sentence_reward(tmp_path):
    from types import SimpleNamespace

    from pipelines.agents.multireact_tools import LearnedReward

    cfg = RewardConfig(image_size=IMAGE, vision_source="scratch", vision=TINY_VISION, pooler=TINY_POOLER,
                       text=TINY_TEXT, projection_dim=16, change_cells=4)
    torch.manual_seed(0)
    net = RewardModel(cfg, build_tokenizer(cfg, ASSERTIONS + ["put the red block into the blue bowl", "not"])).eval()
    assert net.caches_features and net.config.frames == 2
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, (*IMAGE, 3), dtype=np.uint8) for _ in range(3)]
    now = {"frame": frames[1]}
    env = SimpleNamespace(world=SimpleNamespace(render=lambda camera: now["frame"]))
    tool = LearnedReward(str(tmp_path / "unused"))
    tool._net = net
    towers = []
    real = net.pixel_values
    net.pixel_values = lambda x: towers.append(len(x)) or real(x)
    caps = ["put the red block into the blue bowl", "put the red block into the blue bowl"]
    calls = ((frames[0], frames[1]), (frames[0], frames[2]), (frames[2], frames[2]), (None, frames[1]))
    got = []
    for start, frame in calls:
        now["frame"] = frame
        got.append(tool(env, 1, caps, start=start))
    net.pixel_values = real
    assert towers == [1, 1, 1]  # three distinct frames: one tower pass each, however often they are judged
    assert got == [sentence_reward(start, frame, caps[1], 2, model=net) for start, frame in calls]
    # the scores themselves, not only the decision: the cached features give sentence_reward's sums
    (p,), (q,) = net.assertions(caps[:1])
    with torch.no_grad():
        cached = net.pair_scores(torch.stack([tool._features(frames[0]), tool._features(frames[2])])[None], [p], [q],
                                 caps[:1])
        direct = net.pair_scores(net.pixel_values(torch.stack([torch.from_numpy(f).permute(2, 0, 1).float() / 255
                                                               for f in (frames[0], frames[2])])[None]), [p], [q],
                                 caps[:1])
    assert torch.allclose(cached, direct, atol=1e-5)
