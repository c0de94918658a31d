"""GCMP: architecture wiring (LoRA only on q / v, frozen tower), adapter save / reload, answer parsing,
metrics, tokenizer, and a few-step run of the train_gcmp stage on rendered scenes."""

from __future__ import annotations

import json

import numpy as np
import torch

from pipelines.models.gcmp import (
    GCMP,
    BoxCodec,
    GCMPConfig,
    apply_lora,
    average_precision,
    boxes_to_text,
    detection_metrics,
    exact_match,
    parse_answer,
    parse_text_answer,
    trainable_names,
)
from pipelines.models.tokenizer import build_tokenizer, location_tokens

CODEC = BoxCodec((128, 256), (8, 16), 16, 64, 8.0, 72.0)
TINY_LM = {"d_model": 32, "d_kv": 8, "d_ff": 64, "num_layers": 1, "num_decoder_layers": 1, "num_heads": 2,
           "dropout_rate": 0.0}
TINY_VISION = {"dim": 16, "layers": 1, "heads": 2, "stem_channels": [4, 8]}


def tiny_model(answer_format: str = "location", **kw) -> GCMP:
    cfg = GCMPConfig(vision_source="scratch", vision=TINY_VISION, lm=TINY_LM, tokenizer="corpus",
                     init_embeddings="random", answer_format=answer_format, **kw)
    extra = location_tokens((8, 16), cfg.offset_bins, cfg.size_bins) if answer_format == "location" else []
    corpus = [cfg.prompt.format(query=q) for q in ("the red block", "all blue objects", "the leftmost bowl")]
    corpus += ["[1, 2, 3, 4] ; 0 1 2 3 4 5 6 7 8 9 10 20 30 40 50 60 70 80 90 100 128 200 256"]
    torch.manual_seed(0)
    return GCMP(cfg, build_tokenizer("corpus", corpus=corpus, extra_tokens=extra))


BATCH_BOXES = [[[10.0, 20.0, 30.0, 44.0]], [[100.0, 50.0, 120.0, 70.0], [200.0, 10.0, 240.0, 50.0]]]


def _batch(model: GCMP):
    tok = model.tokenize(["the red block", "all blue objects"])
    return {"images": torch.rand(2, 3, 128, 256, generator=torch.Generator().manual_seed(0)), **tok,
            "boxes": BATCH_BOXES}


# ------------------------------------------------------------------------------ parsing
def test_parse_one_box_many_boxes_and_garbage():
    one = CODEC.to_text([[10, 20, 30, 44]])
    assert len(parse_answer(one, CODEC)) == 1
    many = CODEC.to_text([[10, 20, 30, 44], [100, 50, 120, 70], [200, 90, 250, 120]])
    got = parse_answer(many, CODEC)
    want = [[10, 20, 30, 44], [100, 50, 120, 70], [200, 90, 250, 120]]
    assert len(got) == 3
    assert all(abs(a - b) <= 1.5 for g, w in zip(got, want, strict=True) for a, b in zip(g, w, strict=True))
    assert parse_answer(many.replace(" ", ""), CODEC) == got        # with or without spaces
    for garbage in ("", "nonsense", "<cell_5> <dx_1>", "<cell_999> <dx_0> <dy_0> <w_0> <h_0>",
                    "<cell_1> <dx_99> <dy_0> <w_0> <h_0>", None, 12, b"\xff", "<cell_-1>" * 50):
        assert parse_answer(garbage, CODEC) == []
    # a truncated second box keeps the complete first one
    assert len(parse_answer(one + " <cell_3> <dx_2>", CODEC)) == 1


def test_parse_text_answers():
    assert parse_text_answer("[1, 2, 30, 40]", (128, 256)) == [[1.0, 2.0, 30.0, 40.0]]
    assert parse_text_answer("[1, 2, 30, 40] ; [50.5, 60, 70, 80]", (128, 256))[1] == [50.5, 60.0, 70.0, 80.0]
    assert parse_text_answer("[300, -5, 280, 500]", (128, 256)) == []          # clipped to zero width
    assert parse_text_answer("[30, 40, 1, 2]", (128, 256)) == [[1.0, 2.0, 30.0, 40.0]]  # corners in any order
    for garbage in ("", "[1, 2, 3]", "[a, b, c, d]", "[5, 5, 5, 5]", None, "]]][[[", "[1e999, 1, 2, 3]"):
        assert parse_text_answer(garbage, (128, 256)) == []
    assert parse_text_answer(boxes_to_text([[1.2, 2.6, 30.4, 40.5]]), (128, 256)) == [[1.0, 3.0, 30.0, 40.0]]


def test_codec_round_trip_within_a_pixel():
    rng = np.random.default_rng(0)
    for _ in range(200):
        w, h = rng.uniform(9, 70, 2)
        x1, y1 = rng.uniform(0, 256 - w), rng.uniform(0, 128 - h)
        box = [x1, y1, x1 + w, y1 + h]
        got = CODEC.decode(*CODEC.encode(box))
        assert max(abs(a - b) for a, b in zip(got, box, strict=True)) <= 1.1


# ------------------------------------------------------------------------------ metrics
def test_average_precision_and_exact_match():
    gt = [[[0, 0, 10, 10]], [[20, 20, 30, 30], [40, 40, 50, 50]]]
    perfect = [([[0, 0, 10, 10]], [0.9]), ([[20, 20, 30, 30], [40, 40, 50, 50]], [0.8, 0.7])]
    assert average_precision(perfect, gt, 0.5) == 1.0 and exact_match([p[0] for p in perfect], gt) == 1.0
    half = [([[0, 0, 10, 10]], [0.9]), ([[20, 20, 30, 30]], [0.8])]  # one box missed: recall 2/3
    assert abs(average_precision(half, gt, 0.5) - 67 / 101) < 1e-9  # precision 1 up to recall 2/3: 67 of 101 points
    assert exact_match([p[0] for p in half], gt) == 0.5
    shifted = [([[3, 3, 13, 13]], [0.9]), ([], [])]  # IoU 0.32: counts at 0.3, not at 0.5
    m = detection_metrics(shifted, gt)
    assert m["mAP@0.3"] > 0 and m["mAP@0.5"] == 0 and m["queries"] == 2


def test_tokenizer_has_location_tokens_and_minilm_vocab():
    tok = build_tokenizer("wordpiece", extra_tokens=location_tokens((8, 16), 16, 64))
    assert len(tok) == 30522 + 128 + 32 + 128
    text = CODEC.to_text([[10, 20, 30, 44]])
    ids = tok(text, add_special_tokens=False)["input_ids"]
    assert len(ids) == 5 and tok.decode(ids).split() == text.split()
    assert tok.tokenize("the leftmost bowl") == ["the", "left", "##most", "bowl"]


# ------------------------------------------------------------------------------ wiring
def test_lora_only_on_q_and_v_and_the_tower_frozen():
    m = tiny_model()
    assert not any(p.requires_grad for p in m.vision.parameters())   # frozen from the start
    apply_lora(m)
    names = trainable_names(m)
    lm = [n for n in names if n.startswith("lm.")]
    assert lm and all(("lora_A" in n or "lora_B" in n) for n in lm)
    assert {n.split(".lora_")[0].rsplit(".", 1)[-1] for n in lm} == {"q", "v"}
    # LoRA reaches the encoder's and decoder's self-attention and the cross-attention
    assert any("encoder" in n and "SelfAttention.q" in n for n in lm)
    assert any("EncDecAttention.v" in n for n in lm)
    assert not any(n.startswith("vision.") for n in names)
    assert any(n.startswith("projector.") for n in names)
    assert all(r.r["default"] == 8 for r in [mod for _, mod in m.lm.named_modules() if hasattr(mod, "lora_A")])


def test_loss_backward_reaches_only_trainable_parameters():
    m = tiny_model()
    apply_lora(m, train_modules=("projector",))
    loss, logs = m.loss(_batch(m))
    loss.backward()
    assert torch.isfinite(loss) and {"loss_answer", "loss_aux"} <= set(logs)
    for n, p in m.named_parameters():
        assert (p.grad is not None) == p.requires_grad or (p.requires_grad and "lora_A" in n), n


def test_adapter_saves_apart_and_reloads_to_identical_outputs(tmp_path):
    m = tiny_model()
    apply_lora(m)
    with torch.no_grad():  # LoRA's B starts at zero: make the adapter matter
        for n, p in m.named_parameters():
            if "lora_B" in n:
                p.normal_(0, 0.5)
    m.eval()
    b = _batch(m)
    ref_loss = m.loss(b)[0]
    ref_pred = m.predict(b["images"], ["the red block", "all blue objects"])
    m.save_pretrained(tmp_path / "g")
    files = {p.name for p in (tmp_path / "g").iterdir()}
    assert {"config.json", "model.safetensors", "tokenizer", "adapter"} <= files
    assert {"adapter_config.json", "adapter_model.safetensors"} <= {p.name for p in (tmp_path / "g/adapter").iterdir()}
    from safetensors.torch import load_file

    base = load_file(str(tmp_path / "g/model.safetensors"))
    assert not any("lora_" in k for k in base) and "lm.shared.weight" in base
    adapter = load_file(str(tmp_path / "g/adapter/adapter_model.safetensors"))
    assert adapter and all("lora_" in k for k in adapter)
    again = GCMP.from_pretrained(tmp_path / "g")
    assert torch.allclose(again.loss(b)[0], ref_loss, atol=1e-6)
    pred = again.predict(b["images"], ["the red block", "all blue objects"])
    assert [p.text for p in pred] == [p.text for p in ref_pred]
    assert [p.boxes for p in pred] == [p.boxes for p in ref_pred]


def test_generate_is_well_formed_and_slot_masked():
    m = tiny_model().eval()
    preds = m.predict(torch.rand(3, 3, 128, 256), ["the red block", "all blue objects", "zzz unknown words"])
    for p in preds:
        toks = p.text.split()
        assert 5 <= len(toks) <= 5 * m.config.max_boxes and len(toks) % 5 == 0
        assert [t.split("_")[0] for t in toks[:5]] == ["<cell", "<dx", "<dy", "<w", "<h"]
        assert len(p.boxes) == len(toks) // 5 == len(p.scores)
        assert all(0 <= s <= 1 for s in p.scores)


def test_text_answer_format_trains_and_generates():
    m = tiny_model("text")
    loss, _ = m.loss(_batch(m))
    assert torch.isfinite(loss)
    m.eval()
    preds = m.predict(torch.rand(1, 3, 128, 256), ["the red block"])
    assert isinstance(preds[0].text, str) and isinstance(preds[0].boxes, list)


def test_pretrained_t5_by_local_path(tmp_path):
    """The paper profile loads its language model by path or hub id: here a tiny T5 saved locally."""
    from transformers import T5Config, T5ForConditionalGeneration

    base = tiny_model()
    T5ForConditionalGeneration(T5Config(vocab_size=len(base.tokenizer), **TINY_LM)).save_pretrained(tmp_path / "t5")
    cfg = GCMPConfig(vision_source="scratch", vision=TINY_VISION, lm_source=str(tmp_path / "t5"), tokenizer="corpus",
                     init_embeddings="random")
    m = GCMP(cfg, base.tokenizer)
    assert m.d_model == 32 and torch.isfinite(m.loss(_batch(m))[0])


# ------------------------------------------------------------------------------ the stage
def test_train_gcmp_stage_few_steps_on_rendered_scenes(tiny_vision):
    from pipelines import train_gcmp

    tmp, cfg, _ = tiny_vision
    metrics = train_gcmp.run(cfg)
    out = tmp / "gcmp"
    files = {p.name for p in out.iterdir()}
    assert {"config.json", "model.safetensors", "adapter", "tokenizer", "metrics.json"} <= files
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["phases"]["base"]["steps"] == 3 and saved["phases"]["adapt"]["steps"] == 3
    t7 = saved["table7"]
    assert set(t7) == {"gcmp", "classical", "ground_truth"}
    for row in t7.values():
        for split in ("test_simple_id", "test_complex_id", "test_simple_ood", "test_complex_ood"):
            assert set(row[split]) >= {"mAP@0.3", "mAP@0.5", "mAP@0.75", "acc@0.5", "queries"}
    assert t7["ground_truth"]["test_simple_id"]["mAP@0.5"] > 90   # names resolve exactly from metadata
    assert saved["latency"]["ms_per_query"] > 0 and "gcmp_test_simple_id_mAP@0.5" in metrics
    assert (tmp / "figures" / "gcmp_learning_curve.png").exists()
    # the perceptor serves the saved model
    from pipelines.perception.gcmp import GCMPPerceptor

    rows = train_gcmp.RefexpRows.load(tmp / "refexp", "test_simple_id", 1)
    dets = GCMPPerceptor(out).locate(rows.images[0], rows.queries[0])
    assert all(len(d.box) == 4 and 0 <= d.score <= 1 for d in dets)
    # a second run resumes the finished phases instead of training again
    again = train_gcmp.run(cfg)
    assert again["phases"]["base"]["stopped_by"] == "max_steps" and again["phases"]["base"]["resumed"]


def test_published_style_vision_tower_by_local_path(tmp_path):
    """The paper profile's tower comes by hub id or path (``hf:...``): here a tiny CLIP saved locally."""
    from transformers import CLIPVisionConfig, CLIPVisionModel

    CLIPVisionModel(CLIPVisionConfig(image_size=32, patch_size=8, hidden_size=16, intermediate_size=32,
                                     num_hidden_layers=1, num_attention_heads=2)).save_pretrained(tmp_path / "clip")
    base = tiny_model()
    cfg = GCMPConfig(vision_source=f"hf:{tmp_path / 'clip'}", save_vision=False, merge=1, lm=TINY_LM,
                     tokenizer="corpus", init_embeddings="random", answer_format="text")
    m = GCMP(cfg, base.tokenizer)
    assert m.grid == (4, 4) and not any(p.requires_grad for p in m.vision.parameters())
    assert torch.isfinite(m.loss(_batch(m))[0])
    m.save_pretrained(tmp_path / "g")
    from safetensors.torch import load_file

    assert not any(k.startswith("vision.") for k in load_file(str(tmp_path / "g/model.safetensors")))
    again = GCMP.from_pretrained(tmp_path / "g")  # the tower is reloaded from its source
    m.eval()
    assert torch.allclose(again.loss(_batch(again))[0], m.loss(_batch(m))[0], atol=1e-5)


def test_tag_anchors_put_the_towers_class_names_on_image_tokens():
    from pipelines.models.vision import VisionConfig, VisionEncoder

    classes = {"texture": ["background", "red_swirl"], "colour": ["background", "red", "blue"],
               "shape": ["background", "block", "l_shaped_block"]}
    torch.manual_seed(0)
    tower = VisionEncoder(VisionConfig(classes=classes, **{**TINY_VISION, "stem_channels": (4, 8)}))
    cfg = GCMPConfig(vision_source="scratch", lm=TINY_LM, tokenizer="corpus", init_embeddings="random")
    corpus = [cfg.prompt.format(query=q) for q in ("the red swirl block", "the blue l shaped block")]
    tok = build_tokenizer("corpus", corpus=corpus, extra_tokens=location_tokens((8, 16), 16, 64))
    m = GCMP(cfg, tok, vision=tower)
    assert m.tag_heads == ["texture", "colour", "shape"]
    names = [tok.decode([i for i, k in zip(r, msk, strict=True) if k]) for r, msk in
             zip(m.tag_ids.tolist(), m.tag_mask.tolist(), strict=True)]
    assert names == ["red swirl", "red", "blue", "block", "l shaped block"]
    cells = m.encode_image(torch.rand(2, 3, 128, 256))
    assert m.tag_embeddings(cells).shape == (2, 128, 32)
    assert m.tag_gate.requires_grad
    apply_lora(m)
    assert not m.tag_gate.requires_grad  # frozen with the LM in the LoRA phase
    assert torch.isfinite(m.loss({**_batch(m), "images": torch.rand(2, 3, 128, 256)})[0])


def test_aux_pointer_adds_the_referent_logit_to_every_pointer_slot():
    """With ``aux_pointer`` the pointer logits move by exactly the aux head's per-cell logit."""
    plain, voted = tiny_model(), tiny_model(aux_pointer=True)
    voted.load_state_dict(plain.state_dict())
    b = _batch(plain)
    cells = plain.encode_image(b["images"])
    enc, _, raw = plain.encode(cells, b["input_ids"], b["attention_mask"])
    n = plain.n_cells
    dec = torch.randn(2, 3, plain.d_model, generator=torch.Generator().manual_seed(1))
    lp = plain.answer_logits(dec, enc[:, :n])
    lv = voted.answer_logits(dec, enc[:, :n])
    aux = plain.aux(enc[:, :n]).squeeze(-1)                      # (B, N)
    ptr = slice(1, 1 + n)
    assert torch.allclose(lv[..., ptr] - lp[..., ptr], aux[:, None, :].expand(-1, 3, -1), atol=1e-5)
    assert torch.equal(lv[..., :1], lp[..., :1]) and torch.equal(lv[..., 1 + n:], lp[..., 1 + n:])
    loss, _ = voted.loss(b)
    loss.backward()
    assert voted.aux.weight.grad is not None and torch.isfinite(loss)


def test_replay_repeats_the_rows_of_a_kind_and_rejects_bad_specs():
    import pytest
    from omegaconf import OmegaConf

    from pipelines import train_gcmp

    assert train_gcmp.replay_factors(OmegaConf.create({"name": 3, "spatial": 1}), ["name", "spatial"], "w") == \
        {"name": 3}
    for bad, msg in (({"colour": 2}, "not among"), ({"name": 0}, ">= 1"), ({"name": 1.5}, ">= 1"),
                     ({"name": True}, ">= 1"), ([2], "mapping")):
        with pytest.raises(ValueError, match=msg):
            train_gcmp.replay_factors(bad, ["name", "spatial"], "gcmp.adapt.replay")
    rows = train_gcmp.RefexpRows.from_records(
        [{"image": b"", "scene_id": "s", "ref_exp": q, "coordinates": [[1, 2, 3, 4]], "kind": k,
          "complexity": "simple", "level": "L1", "distribution": "id", "target_indices": [0]}
         for q, k in (("the red block", "name"), ("the leftmost block", "spatial"))])
    cfg = OmegaConf.create({"gcmp": {"adapt": {"kinds": ["name", "spatial"], "replay": {"name": 3},
                                               "train": {"max_steps": 2, "batch_size": 2}}}})
    phase = train_gcmp._phase(cfg, "adapt", rows, None)
    assert sorted(phase.batch_fn.rows.queries) == ["the leftmost block"] + ["the red block"] * 3
    assert phase.fingerprint["replay"] == {"name": 3}
