"""Captioner: caption text and metrics, key frames, GIT wiring (frozen tower, LoRA only on the text
decoder's query / value), adapter save / reload, the video_captioning tool, and a few-step run of the
train_captioner stage on a tiny real LeRobot dataset."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from pipelines.models.captioner import (
    Captioner,
    CaptionerConfig,
    TowerFrameEncoder,
    apply_lora,
    build_word_tokenizer,
    caption_metrics,
    corpus_bleu,
    format_caption,
    keyframe_indices,
    parse_caption,
    select_frames,
    trainable_names,
    video_captioning,
)
from tests.models.multireact_fixtures import (  # noqa: F401
    IMAGE,
    TAGS,
    TINY_GIT,
    TINY_VISION,
    tiny_demos,
    tiny_stage_cfg,
)

CAPTIONS = [["put the red block into the blue bowl"],
            ["rotate the green letter A 90 degrees", "put the red block into the blue bowl"]]


def tiny_model(frames: int = 3, **kw) -> Captioner:
    kw = {"select_cells": 6, "pool": 1, "cell_dim": 8, **kw}
    cfg = CaptionerConfig(frames=frames, image_size=IMAGE, vision_source="scratch", vision=TINY_VISION,
                          git=TINY_GIT, max_new_tokens=12, **kw)
    torch.manual_seed(0)
    return Captioner(cfg, build_word_tokenizer([format_caption(c) for c in CAPTIONS]))


def _batch(model: Captioner, k: int = 3):
    g = torch.Generator().manual_seed(0)
    images = torch.rand(2, k, 3, *IMAGE, generator=g)
    return {"pixel_values": model.pixel_values(images), **model.encode_texts([format_caption(c) for c in CAPTIONS])}


# ------------------------------------------------------------------------------ text and metrics
def test_caption_round_trip_and_parsing_never_raises():
    for caps in CAPTIONS:
        assert parse_caption(format_caption(caps)) == caps
    assert parse_caption("1. a b 2 . c 3.") == ["a b", "c"]
    assert parse_caption(None) == [] or parse_caption(None) == ["None"]
    assert parse_caption("") == []
    tok = build_word_tokenizer([format_caption(c) for c in CAPTIONS])
    text = format_caption(CAPTIONS[1])
    assert tok.decode(tok(text, add_special_tokens=False)["input_ids"]) == text  # case and hyphens kept


def test_caption_metrics():
    refs = [["a b c", "d e"], ["x y"]]
    m = caption_metrics(refs, refs)
    assert m["exact_match"] == m["sub_instruction_accuracy"] == m["token_f1"] == 1.0
    assert m["bleu4"] == pytest.approx(1.0)
    m = caption_metrics([["a b c"], ["x z"]], refs)
    assert m["exact_match"] == 0.0 and m["sub_instruction_accuracy"] == pytest.approx(1 / 3)
    assert m["count_accuracy"] == 0.5 and 0 < m["token_f1"] < 1
    assert corpus_bleu(["a b"], ["c d"]) == 0.0
    with pytest.raises(ValueError):
        caption_metrics([["a"]], [])


def test_keyframes_find_rests_and_selection_pads_or_thins():
    v = np.zeros((60, 16, 16, 3), np.uint8)
    for t in range(5, 20):      # first action: something moves
        v[t, t % 16] = 200
    v[20:32] = v[19]            # the scene rests (tool out of view)
    for t in range(32, 50):     # second action
        v[t, :, t % 16] = 150
    v[50:] = v[49]
    kf = keyframe_indices(v, stride=1)
    assert kf[0] == 0 and kf[-1] == 59 and len(kf) == 3 and 19 <= kf[1] <= 21
    assert select_frames(kf, 5) == kf + [59, 59] and select_frames(kf, 5, pad=False) == kf
    assert select_frames(list(range(10)), 4) == [0, 3, 6, 9]
    with pytest.raises(ValueError):
        keyframe_indices(np.zeros((4, 4, 3)))


# ------------------------------------------------------------------------------ wiring
def test_tower_replaces_git_image_encoder_and_is_frozen():
    m = tiny_model()
    enc = m.base.git.image_encoder
    assert isinstance(enc, TowerFrameEncoder)
    assert m.image_tokens == enc.tokens * 3 == 6 * 3
    assert not any(p.requires_grad for p in enc.tower.parameters())
    assert len(m.base.git.img_temporal_embedding) == 3           # GIT's temporal (frame-index) embedding
    loss, _ = m.loss(_batch(m))
    loss.backward()
    assert torch.isfinite(loss)
    assert all(p.grad is None for p in enc.tower.parameters())
    assert m.base.git.img_temporal_embedding[1].grad is not None
    # cached per-frame tower features give the same GIT input as the images
    imgs = torch.rand(2, 3, 3, *IMAGE, generator=torch.Generator().manual_seed(0))
    pv = m.pixel_values(imgs)
    assert pv.shape[2] == 2 * enc.tower.dim                      # features + their change since the last frame
    assert torch.allclose(m.video_inputs(m.frame_features(imgs)), pv)
    assert torch.equal(pv[:, 0, enc.tower.dim:], torch.zeros_like(pv[:, 0, enc.tower.dim:]))


def test_object_centric_tokens_follow_what_changed_and_merge_mode_tiles_the_grid():
    m = tiny_model()
    enc = m.frame_encoder
    dim = enc.tower.dim
    x = torch.zeros(1, 2 * dim, 8, 16)
    x[0, dim:, 2, 5] = 3.0        # the cell (2, 5) changed most, then (7, 0) and (0, 15)
    x[0, dim:, 7, 0] = 2.0
    x[0, dim:, 0, 15] = 1.0
    cells = x.flatten(2).transpose(1, 2)
    top = set(enc.objectness(cells).topk(3, dim=1).indices[0].tolist())
    assert top == {2 * 16 + 5, 7 * 16, 15}
    assert enc(x).last_hidden_state.shape == (1, 6, 8)
    merged = tiny_model(select_cells=0, merge=(4, 8), cell_dim=4)
    assert merged.frame_encoder.tokens == (8 // 4) * (16 // 8) and merged.frame_encoder.out_dim == 4 * 32
    assert torch.isfinite(merged.loss(_batch(merged))[0])


def test_fewer_frames_than_the_maximum_work():
    m = tiny_model(frames=3).eval()
    b = _batch(m, k=2)
    assert torch.isfinite(m.loss(b)[0])
    assert len(m.generate(b["pixel_values"], max_new_tokens=4)) == 2
    with pytest.raises(ValueError):
        m.loss(_batch(m, k=4))


def test_lora_only_on_text_attention_query_value():
    m = apply_lora(tiny_model())
    names = trainable_names(m)
    lora = [n for n in names if "lora_" in n]
    assert lora and all(".attention.self.query." in n or ".attention.self.value." in n for n in lora)
    assert all("tower" not in n for n in names)
    others = {n for n in names if "lora_" not in n}
    assert others and all(any(t in n for t in ("image_encoder.reduce", "visual_projection", "img_temporal_embedding"))
                          for n in others)
    with pytest.raises(ValueError):
        apply_lora(m)


def test_adapter_saves_apart_and_reloads_to_identical_outputs(tmp_path):
    m = apply_lora(tiny_model())
    with torch.no_grad():  # make the adapter non-trivial (LoRA B starts at zero)
        for n, p in m.named_parameters():
            if "lora_B" in n:
                p.normal_(0, 0.5)
    m.eval()
    b = _batch(m)
    with torch.no_grad():
        want = m.base(**b).logits
    m.save_pretrained(tmp_path / "cap")
    assert (tmp_path / "cap" / "adapter" / "adapter_model.safetensors").exists()
    from safetensors.torch import load_file

    assert not any("lora_" in k for k in load_file(str(tmp_path / "cap" / "model.safetensors")))
    back = Captioner.from_pretrained(tmp_path / "cap")
    with torch.no_grad():
        got = back.base(**b).logits
    assert torch.allclose(want, got, atol=1e-5)
    assert back.generate(b["pixel_values"]) == m.generate(b["pixel_values"])


def test_video_captioning_returns_strings():
    m = tiny_model()
    video = (np.random.default_rng(0).random((30, *IMAGE, 3)) * 255).astype(np.uint8)
    out = video_captioning(video, model=m)
    assert isinstance(out, list) and all(isinstance(s, str) for s in out)
    with pytest.raises(ValueError):
        video_captioning(video[0], model=m)


# ------------------------------------------------------------------------------ the stage
def test_train_captioner_stage_few_steps_and_resume(tiny_demos, tmp_path):  # noqa: F811
    from pipelines import train_captioner

    cfg = tiny_stage_cfg("captioner", tiny_demos, tmp_path, {
        "heldout_dir": str(tiny_demos), "samples": 2,
        "model": {"select_cells": 6, "pool": 2, "cell_dim": 8, "git": TINY_GIT, "max_new_tokens": 12}})
    m = train_captioner.run(cfg)
    assert m["train"]["phases"]["base"]["steps"] == 3 and m["train"]["phases"]["lora"]["steps"] == 3
    t = m["test_L1"]
    assert t["episodes"] == 3 and 0.0 <= t["sub_instruction_accuracy"] <= 1.0 and "bleu4" in t
    assert len(t["samples"]) == 2 and isinstance(t["samples"][0]["predicted"], list)
    out = tmp_path / "captioner"
    assert json.loads((out / "metrics.json").read_text())["test_L1"]["episodes"] == 3
    assert (out / "adapter" / "adapter_config.json").exists() and (out / "model.safetensors").exists()
    assert (tmp_path / "figures" / "captioner_learning_curve.png").exists()
    assert (tmp_path / "curves" / "captioner.csv").exists() and (tmp_path / "curves" / "captioner_eval.csv").exists()
    assert "| test_L1 | 3 |" in (out / "README.md").read_text()
    # a finished run is not re-run: both phases resume from their final checkpoints
    again = train_captioner.run(cfg)
    assert [again["train"]["phases"][p]["stopped_by"] for p in ("base", "lora")] == ["max_steps"] * 2
    assert all(again["train"]["phases"][p]["resumed"] for p in ("base", "lora"))
    assert again["test_L1"]["sub_instruction_accuracy"] == t["sub_instruction_accuracy"]
    # the saved model serves the tool
    from pipelines.models.demo_clips import iter_episode_videos

    _, video = next(iter_episode_videos(tiny_demos))
    assert all(isinstance(s, str) for s in video_captioning(video, model=out))


TAG_CLASSES = {"texture": ["background", "red", "blue_swirl"], "shape": ["background", "block", "bowl"]}


def test_object_tags_are_word_embeddings_of_class_names_and_reload(tmp_path):
    cfg = CaptionerConfig(frames=3, image_size=IMAGE, vision_source="scratch", vision={**TINY_VISION,
                          "classes": TAG_CLASSES}, select_cells=6, pool=1, cell_dim=8, git=TINY_GIT,
                          max_new_tokens=6, tags=TAGS)
    torch.manual_seed(0)
    m = Captioner(cfg, build_word_tokenizer([format_caption(c) for c in CAPTIONS] + ["blue swirl bowl"]))
    proj = m.base.git.visual_projection
    assert m.base.output.weight is m.base.git.embeddings.word_embeddings.weight    # tied: tags can be copied out
    tok = m.tokenizer
    e = m.base.git.embeddings.word_embeddings.weight
    ids = tok("blue swirl", add_special_tokens=False)["input_ids"]
    assert torch.allclose(proj.tags.table(0)[2], e[ids].mean(0)) and torch.equal(proj.tags.table(0)[0], torch.zeros(32))
    assert m.frame_encoder.out_dim == 8 + 3 + 3
    b = _batch(m)
    loss, _ = m.loss(b)
    loss.backward()
    assert torch.isfinite(loss) and proj.scale.grad is not None
    m.eval()
    with torch.no_grad():
        want = m.base(**b).logits
    m.save_pretrained(tmp_path / "tagged")
    back = Captioner.from_pretrained(tmp_path / "tagged")
    with torch.no_grad():
        assert torch.allclose(back.base(**b).logits, want, atol=1e-5)
    with pytest.raises(ValueError):  # one class name too few
        Captioner(CaptionerConfig(**{**cfg.to_dict(), "tags": {"texture": ["", "red"], "shape": TAGS["shape"]}}), tok)


def test_object_words_are_read_off_the_descriptions():
    from pipelines.models.demo_clips import DemoEpisode, object_words

    objs = [{"description": "yellow and green stripe letter G", "shape": "letter_g", "texture": "yellow_green_stripe"},
            {"description": "purple letter G", "shape": "letter_g", "texture": "purple"},
            {"description": "purple bowl", "shape": "bowl", "texture": "purple"},
            {"description": "lonely cross", "shape": "cross", "texture": "lonely"}]
    w = object_words([DemoEpisode(0, "t", "L1", 0, 2, [], [0, 1], objects=objs)])
    assert w["shape"] == {"letter_g": "letter G"}                     # a shape seen once cannot be split
    assert w["texture"] == {"yellow_green_stripe": "yellow and green stripe", "purple": "purple"}


def test_paper_profile_path_loads_a_git_checkpoint_with_its_own_image_encoder(tmp_path):
    """A local stand-in for a published GIT checkpoint (git_source = its folder, vision_source = git)."""
    from transformers import GitConfig, GitForCausalLM

    tok = build_word_tokenizer([format_caption(c) for c in CAPTIONS])
    gc = GitConfig(vocab_size=len(tok), hidden_size=32, num_hidden_layers=1, num_attention_heads=2,
                   intermediate_size=64, pad_token_id=tok.pad_token_id, bos_token_id=tok.bos_token_id,
                   eos_token_id=tok.eos_token_id, vision_config={"hidden_size": 32, "num_hidden_layers": 1,
                   "num_attention_heads": 2, "intermediate_size": 64, "image_size": 32, "patch_size": 16})
    GitForCausalLM(gc).save_pretrained(tmp_path / "git")
    tok.save_pretrained(tmp_path / "git")
    cfg = CaptionerConfig(frames=2, image_size=IMAGE, vision_source="git", git_source=str(tmp_path / "git"),
                          tokenizer=str(tmp_path / "git"), max_new_tokens=4)
    m = Captioner(cfg, tok)
    assert not m.caches_features and m.image_tokens == (2 * 2 + 1) * 2       # CLIP patches + CLS, per frame
    assert len(m.base.git.img_temporal_embedding) == 2                      # added: the checkpoint had none
    pv = m.pixel_values(torch.rand(2, 2, 3, *IMAGE))
    assert pv.shape == (2, 2, 3, 32, 32)
    loss, _ = m.loss({"pixel_values": pv, **m.encode_texts([format_caption(c) for c in CAPTIONS])})
    assert torch.isfinite(loss)
    apply_lora(m, train_modules=("visual_projection", "img_temporal_embedding"))
    lora = [n for n in trainable_names(m) if "lora_" in n]
    assert lora and all(".attention.self." in n for n in lora)              # the CLIP encoder's q/v are not touched
    assert not any("image_encoder" in n for n in trainable_names(m))
    m.save_pretrained(tmp_path / "adapted")
    back = Captioner.from_pretrained(tmp_path / "adapted")
    m.eval()
    assert back.generate(pv) == m.generate(pv)


def test_renaming_moves_tag_probabilities_with_the_caption_words():
    from pipelines.models.captioner import Renamer

    cfg = CaptionerConfig(frames=2, image_size=IMAGE, vision_source="scratch", vision={**TINY_VISION,
                          "classes": TAG_CLASSES}, select_cells=4, pool=1, cell_dim=8, git=TINY_GIT, tags=TAGS)
    torch.manual_seed(0)
    m = Captioner(cfg, build_word_tokenizer(["put the red block into the blue swirl bowl"] + TAGS["texture"]))
    r = Renamer(TAGS["texture"])
    text, inverse = r.apply("put the red block into the blue swirl bowl", np.array([0, 2, 1]))
    assert text == "put the blue swirl block into the red bowl"
    x = m.pixel_values(torch.rand(1, 2, 3, *IMAGE))[:, 0]
    enc = m.frame_encoder
    plain = enc(x).last_hidden_state[..., 8:11]
    enc.renaming = {"texture": inverse}
    swapped = enc(x).last_hidden_state[..., 8:11]
    enc.renaming = None
    assert torch.allclose(swapped, plain[..., [0, 2, 1]])
    b = {"pixel_values": m.pixel_values(torch.rand(2, 2, 3, *IMAGE)), "renaming": {"texture": inverse},
         **m.encode_texts([text, text])}
    assert torch.isfinite(m.loss(b)[0]) and enc.renaming is None            # reset after the step
