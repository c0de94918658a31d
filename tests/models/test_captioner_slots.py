"""Captioner object slots: what moved between two key frames and what it now rests on (with the tower's
tags), pointer words that copy the tags' names into the caption, the training targets built from the
labels (delexicalised sub-instructions, key-frame transitions), and the stage on tiny real demos of two
suites (metrics per suite, the tags' naming accuracy, captions with the labels' names)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from torch import nn

from pipelines.models.captioner import (
    PLACE_POINTER,
    POINTER_WORDS,
    Captioner,
    CaptionerConfig,
    SlotCaption,
    apply_lora,
    build_word_tokenizer,
    format_caption,
    pixel_signature,
    place_index,
    relative_buckets,
    slot_evidence,
    split_move,
    trainable_names,
    video_span,
)
from pipelines.models.demo_clips import (
    DemoEpisode,
    delexicalize,
    oracle_slot_names,
    place_word,
    slot_caption_targets,
    subgoal_transitions,
)
from tests.models.multireact_fixtures import (  # noqa: F401
    IMAGE,
    TAGS,
    TINY_GIT,
    TINY_VISION,
    tiny_demos,
    tiny_stage_cfg,
)

CLASSES = {"kind": ["background", "base", "dragged"], "texture": ["background", "red", "blue_swirl"],
           "shape": ["background", "block", "bowl"]}


class OneHotTower(nn.Module):
    """A stand-in tower whose features are [foreground, red, blue swirl, block, bowl] and whose dense heads
    read them off exactly (so the slots' arithmetic is checked, not a learned tower)."""

    dim = 5
    grid = (4, 6)

    def __init__(self):
        super().__init__()
        self.dense = nn.ModuleDict({h: nn.Linear(5, len(n)) for h, n in CLASSES.items()})
        with torch.no_grad():
            for lin in self.dense.values():
                lin.weight.zero_()
                lin.bias.zero_()
            k = self.dense["kind"]
            k.weight[0, 0], k.bias[0] = -20.0, 10.0          # background unless foreground
            k.weight[1, 0] = 0.0
            for h, cols in (("texture", (1, 2)), ("shape", (3, 4))):
                for c, j in enumerate(cols, 1):
                    self.dense[h].weight[c, j] = 20.0


def _cell(tex: int, shp: int) -> torch.Tensor:
    v = torch.zeros(5)
    v[0], v[tex], v[2 + shp] = 1.0, 1.0, 1.0
    return v


def _frame_input(fa: torch.Tensor, fb: torch.Tensor, changed: list[tuple[int, int]]) -> torch.Tensor:
    """(1, 2 dim + 25, gh, gw): features of b, their change since a, pixel change, signature, its change."""
    gh, gw = OneHotTower.grid
    change = torch.zeros(1, 1, gh, gw)
    for r, c in changed:
        change[0, 0, r, c] = 0.5
    sig = torch.zeros(1, 12, gh, gw)
    return torch.cat([fb[None], (fb - fa)[None], change, sig, sig], 1)


def test_slot_evidence_names_the_object_that_left_and_what_it_now_covers():
    tower = OneHotTower()
    gh, gw = tower.grid
    a = torch.zeros(5, gh, gw)
    a[:, 1, 1] = _cell(1, 1)                                  # a red block
    a[:, 3, 3] = a[:, 3, 4] = _cell(2, 2)                     # a blue swirl bowl
    b = a.clone()
    b[:, 1, 1] = 0.0                                          # the block left ...
    b[:, 3, 3] = _cell(1, 1)                                  # ... into the bowl (which the tower now calls block)
    ev = slot_evidence(tower, _frame_input(a, b, [(1, 1), (3, 3)]), ["texture", "shape"], 0.1)
    tex, shp = ev["probs"]["texture"][0].argmax(-1).tolist(), ev["probs"]["shape"][0].argmax(-1).tolist()
    assert (tex[0], shp[0]) == (1, 1)                         # moved: the red block, seen before it left
    assert (tex[1], shp[1]) == (2, 2)                         # base: the blue swirl bowl it now covers
    assert ev["mass"][0].tolist() == pytest.approx([1.0, 1.0], abs=1e-3)
    assert ev["features"].shape == (1, 2, 2 * 5 + 12)
    # a rotation in place: nothing is left behind, so the moved object is what the changed cells show now
    r = a.clone()
    r[:, 1, 2] = _cell(1, 1)
    ev = slot_evidence(tower, _frame_input(a, r, [(1, 2)]), ["texture", "shape"], 0.1)
    assert ev["probs"]["texture"][0, 0].argmax().item() == 1 and ev["probs"]["shape"][0, 0].argmax().item() == 1
    # nothing changed: no evidence, no valid slot
    ev = slot_evidence(tower, _frame_input(a, a, []), ["texture", "shape"], 0.1)
    assert ev["mass"].abs().max() < 1e-6 and ev["probs"]["texture"].abs().max() < 1e-6


def _coloured_input(fa: torch.Tensor, fb: torch.Tensor, ca: dict, cb: dict, changed: list[tuple[int, int]]
                    ) -> torch.Tensor:
    """As _frame_input, with each cell's colour (RGB, 0-1) before (``ca``) and after (``cb``) in its pixel
    signature (channels: 4 sub-blocks of R, then of G, then of B)."""
    x = _frame_input(fa, fb, changed)
    gh, gw = OneHotTower.grid
    sig_a, sig_b = torch.zeros(12, gh, gw), torch.zeros(12, gh, gw)
    for sig, cols in ((sig_a, ca), (sig_b, cb)):
        for (r, c), rgb in cols.items():
            for k in range(3):
                sig[4 * k:4 * k + 4, r, c] = rgb[k]
    d = 2 * 5 + 1
    x[0, d:d + 12], x[0, d + 12:d + 24] = sig_b, sig_b - sig_a
    return x


def test_split_move_tells_where_an_object_left_from_where_it_went_when_both_stay_occupied():
    """A disk lifted off a stack onto a bare peg: both places are foreground before and after, so without
    the split the moved slot pools both into one centroid between them; with it the moved slot is the disk
    where it was (a) and where it is (b), named by the disk's tags, and the base is the peg it now covers."""
    tower = OneHotTower()
    gh, gw = tower.grid
    red, blue, wood = (1.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.6, 0.4, 0.2)
    a = torch.zeros(5, gh, gw)
    a[:, 1, 1] = _cell(1, 1)                                  # the red disk on top of the stack
    a[:, 1, 4] = _cell(2, 2)                                  # the bare peg (a fixture: foreground)
    b = a.clone()
    b[:, 1, 1] = _cell(2, 1)                                  # the disk below shows now
    b[:, 1, 4] = _cell(1, 1)                                  # the red disk on the other peg
    x = _coloured_input(a, b, {(1, 1): red, (1, 4): wood}, {(1, 1): blue, (1, 4): red}, [(1, 1), (1, 4)])
    pooled = slot_evidence(tower, x, ["texture", "shape"], 0.1)
    assert pooled["point_mass"][0, 0, 0] < 1e-6                 # no source found: both pooled into b
    assert pooled["points"][0, 0, 1, 1] == pytest.approx(0.5, abs=1e-3)   # column between 1 and 4 (of 0..5)
    ev = slot_evidence(tower, x, ["texture", "shape"], 0.1, split=True, min_split=2.0)
    (ra, ca_), (rb, cb_) = ev["points"][0, 0].tolist()
    assert (ra * 3, ca_ * 5) == pytest.approx((1, 1), abs=1e-3) and (rb * 3, cb_ * 5) == pytest.approx((1, 4), abs=1e-3)
    assert ev["probs"]["texture"][0, 0].argmax().item() == 1   # moved: the red disk
    assert ev["probs"]["texture"][0, 1].argmax().item() == 2   # base: the peg it now covers, not the stack
    assert ev["points"][0, 1, 1, 1] * 5 == pytest.approx(4, abs=1e-3)
    # the same move the other way round: source and destination swap with it
    back = _coloured_input(b, a, {(1, 1): blue, (1, 4): red}, {(1, 1): red, (1, 4): wood}, [(1, 1), (1, 4)])
    ev = slot_evidence(tower, back, ["texture", "shape"], 0.1, split=True)
    assert ev["points"][0, 0, 0, 1] * 5 == pytest.approx(4, abs=1e-3) and ev["points"][0, 0, 1, 1] * 5 == pytest.approx(1, abs=1e-3)
    # two neighbouring cells (a rotation in place) stay one blob: nothing is split
    r = a.clone()
    r[:, 1, 2] = _cell(1, 1)
    x = _coloured_input(a, r, {(1, 1): red}, {(1, 1): blue, (1, 2): red}, [(1, 1), (1, 2)])
    assert torch.equal(slot_evidence(tower, x, ["texture", "shape"], 0.1, split=True)["features"],
                       slot_evidence(tower, x, ["texture", "shape"], 0.1)["features"])
    # split_move alone: the group whose colour before arrives at the other is the source
    w = torch.zeros(2, 6)
    w[:, [0, 5]] = 1.0
    col_a, col_b = torch.zeros(2, 6, 3), torch.zeros(2, 6, 3)
    col_a[0, 0, 0] = col_b[0, 5, 0] = col_b[0, 0, 2] = 1.0     # video 0: red goes 0 -> 5, uncovering blue
    col_a[1, 5, 1] = col_b[1, 0, 1] = col_b[1, 5, 2] = 1.0     # video 1: green goes 5 -> 0
    src, dst, sep = split_move(w, (1, 6), col_a, col_b)
    assert src.argmax(-1).tolist() == [0, 5] and dst.argmax(-1).tolist() == [5, 0] and sep.tolist() == [5.0, 5.0]


def test_split_move_breaks_the_bare_peg_tie_by_what_looks_like_the_surroundings_afterwards():
    """A lone disk from one bare peg to another: source and destination both swap disk and bare peg, so the
    colour test ties; the place that came to look like the unchanged table is where the disk left.
    Both directions, so an arbitrary tie-break (always one side) cannot pass."""
    table, disk = torch.tensor([0.5, 0.5, 0.45]), torch.tensor([0.9, 0.1, 0.1])
    w = torch.zeros(2, 10)
    w[:, [2, 7]] = 1.0
    col_a, col_b = table.repeat(2, 10, 1), table.repeat(2, 10, 1)   # a bare peg looks like the table
    col_a[0, 2] = col_b[0, 7] = disk                                 # video 0: the disk goes 2 -> 7
    col_a[1, 7] = col_b[1, 2] = disk                                 # video 1: 7 -> 2
    src, dst, _ = split_move(w, (1, 10), col_a, col_b)
    assert src.argmax(-1).tolist() == [2, 7] and dst.argmax(-1).tolist() == [7, 2]
    # nothing unchanged to compare with: the colour test alone decides (here still a tie: no crash, no NaN)
    src, dst, _ = split_move(torch.ones(2, 10), (1, 10), col_a, col_b)
    assert torch.isfinite(src).all() and torch.isfinite(dst).all()


def test_relative_positions_name_places_by_the_span_of_the_video_not_the_table():
    """Three pegs visited anywhere on the table fall in the buckets of -1, 0 and +1 of their video's span."""
    for shift in (0.0, 0.3):
        pts = torch.tensor([[[0.5, 0.1 + shift], [0.5, 0.2 + shift], [0.5, 0.3 + shift], [0.9, 0.9]]])
        span = video_span(pts, torch.tensor([[True, True, True, False]]), (11, 21))
        idx = relative_buckets(pts[:, :3], span, (11, 21))
        assert idx[0, :, 1].tolist() == [2, 6, 10] and idx[0, :, 0].tolist() == [6, 6, 6]
    assert video_span(pts, torch.zeros(1, 4, dtype=torch.bool), (11, 21)).tolist() == [[0.0, 0.0, 1.0]]


def test_a_slot_captioner_with_split_moves_and_relative_positions_trains_saves_and_decodes(tmp_path):
    cfg = CaptionerConfig(frames=3, image_size=IMAGE, vision_source="scratch",
                          vision={**TINY_VISION, "classes": CLASSES}, select_cells=4, pool=1, cell_dim=8,
                          git=TINY_GIT, max_new_tokens=10, tags=TAGS, slots=True, split_moves=True,
                          relative_positions=True, align_sentences=True)
    torch.manual_seed(0)
    tok = build_word_tokenizer(["1. put the [TEX] [SHP] into the [TEX] [SHP]"] + TAGS["texture"] + TAGS["shape"]
                               + list(POINTER_WORDS))
    m = Captioner(cfg, tok)
    enc = m.frame_encoder
    assert enc.split_moves and enc.relative_positions and "reduce_slot_rel" in dict(enc.named_children())
    b = _slot_batch(m)
    import pipelines.models.captioner as cap_module

    calls = []
    real = cap_module.slot_evidence
    cap_module.slot_evidence = lambda *a, **k: calls.append(1) or real(*a, **k)
    try:
        loss, _ = m.loss(b)
    finally:
        cap_module.slot_evidence = real
    assert len(calls) == 3                 # once per frame: GIT's encoder, the span and the pointer share it
    loss.backward()
    assert enc.reduce_slot_rel["col_b"].grad is not None and enc.span is None      # the span is set per forward only
    assert m.sentence_align.weight.grad is not None and m.sentence_align.weight.grad.abs().sum() > 0
    ids = m.number_ids.tolist()
    assert m.tokenizer.convert_tokens_to_ids("1.") in ids and m.tokenizer.convert_tokens_to_ids("put") not in ids
    with pytest.raises(RuntimeError, match="span"):
        enc(b["pixel_values"][:, 2])
    m.eval()
    text = m.generate(b["pixel_values"])
    m.save_pretrained(tmp_path / "rel")
    back = Captioner.from_pretrained(tmp_path / "rel")
    assert back.config.relative_positions and back.config.split_moves
    assert back.generate(b["pixel_values"]) == text
    # without slots both switches are off (nothing to split or place)
    plain = CaptionerConfig(frames=2, image_size=IMAGE, vision_source="scratch", vision=TINY_VISION, select_cells=4,
                            pool=1, cell_dim=8, git=TINY_GIT, split_moves=True, relative_positions=True)
    enc = Captioner(plain, build_word_tokenizer(["a b"])).frame_encoder
    assert not enc.split_moves and not enc.relative_positions


def test_pixel_signature_is_the_mean_colour_of_sub_blocks():
    img = torch.zeros(1, 3, 16, 32)
    img[0, 0, :4, :4] = 1.0                                   # the top-left 4 x 4 pixels red
    sig = pixel_signature(img, (2, 4))                        # 8 x 8 cells, 2 x 2 sub-blocks of 4 x 4
    assert sig.shape == (1, 12, 2, 4)
    assert sig[0, 0, 0, 0] == 1.0 and sig[0, 1:, 0, 0].abs().sum() == 0 and sig[0, :, 1:, :].abs().sum() == 0


def test_transitions_delexicalisation_and_oracle_names_follow_the_labels():
    objs = [{"description": "red block", "shape": "block", "texture": "red"},
            {"description": "blue swirl bowl", "shape": "bowl", "texture": "blue_swirl"},
            {"description": "red disk", "shape": "disk", "texture": "red"}]
    subs = [{"text": "put the red block into the blue swirl bowl", "objects": ["red block", "blue swirl bowl"],
             "end": 21},
            {"text": "move the small red disk to the left peg", "objects": ["red disk"], "end": 40}]
    ep = DemoEpisode(0, "t", "L1", 0, 41, subs, [0, 20, 40], objects=objs)
    known = {"texture": {"red": "red", "blue_swirl": "blue swirl"}, "shape": {"block": "block", "bowl": "bowl"}}
    assert subgoal_transitions(ep.keyframes, [20, 39]) == [1, 2]
    texts, ptrs = slot_caption_targets(ep, [0, 1], ep.keyframes, known)
    assert texts == ["put the [TEX] [SHP] into the [TEX] [SHP]", "move the small [TEX] disk to the left peg"]
    assert ptrs == [2, 2, 3, 3, 4]                            # slot 2 t + role
    names = oracle_slot_names(ep, ep.keyframes, known)
    assert names[2] == ("red", "block", "", "") and names[3] == ("blue swirl", "bowl", "", "") \
        and names[4] == ("red", "", "", "")
    words = format_caption(texts).split()
    cap = SlotCaption(words, [None] * len(words), names)
    it = iter(ptrs)
    cap.slots = [next(it) if w in POINTER_WORDS else None for w in words]
    assert cap.text() == format_caption(ep.texts)             # the labels' names give the reference back
    # a name the text does not contain stays untouched; two objects of one texture keep their own slots
    assert delexicalize("put the red block on the red bowl", [("red", "block"), ("red", "bowl")], [6, 7]) == (
        "put the [TEX] [SHP] on the [TEX] [SHP]", [6, 6, 7, 7])
    assert delexicalize("rotate it", [("red", "block"), None], [2, 3]) == ("rotate it", [])


def test_a_name_beyond_the_moved_object_and_base_points_at_the_move_that_put_it_there():
    """Pyramid: "put the brown block on the red and cyan blocks" names two blocks put down before; each
    points at the moved slot of the transition that moved it (its latest one), not at a guess."""
    objs = [{"description": f"{c} block", "shape": "block", "texture": c} for c in ("red", "cyan", "brown")]
    subs = [{"text": "put the red block on the left of the stand", "objects": ["red block"], "end": 11},
            {"text": "put the cyan block in the middle of the stand", "objects": ["cyan block"], "end": 21},
            {"text": "put the brown block on the red and cyan blocks", "objects": ["brown block"], "end": 31}]
    ep = DemoEpisode(0, "t", "L1", 0, 32, subs, [0, 10, 20, 30], objects=objs)
    known = {"texture": {"red": "red", "cyan": "cyan", "brown": "brown"}, "shape": {}}
    texts, ptrs = slot_caption_targets(ep, [0, 1, 2], ep.keyframes, known)
    assert texts[2] == "put the [TEX] block on the [TEX] and [TEX] blocks"
    assert ptrs == [2, 4, 6, 2, 4]                            # brown: this move's slot; red, cyan: their moves'
    # moved again later: the latest move it was in is the one pointed at
    subs2 = [*subs[:2], {"text": "put the red block on the cyan block", "objects": ["red block"], "end": 31},
             {"text": "put the brown block on the red block", "objects": ["brown block"], "end": 41}]
    ep2 = DemoEpisode(0, "t", "L1", 0, 42, subs2, [0, 10, 20, 30, 40], objects=objs)
    _, ptrs2 = slot_caption_targets(ep2, [0, 1, 2, 3], ep2.keyframes, known)
    assert ptrs2 == [2, 4, 6, 4, 8, 6]


def _overfit(m: Captioner, batch: dict, steps: int) -> tuple[dict, dict]:
    """AdamW (lr 3e-3) on one batch for ``steps`` steps: (the first step's loss parts, the last one's)."""
    opt = torch.optim.AdamW([p for p in m.parameters() if p.requires_grad], lr=3e-3)
    first = parts = None
    for _ in range(steps):
        loss, parts = m.loss(batch)
        first = first or parts
        opt.zero_grad()
        loss.backward()
        opt.step()
    return first, parts


def _slot_model(frames: int = 3, **extra) -> Captioner:
    cfg = CaptionerConfig(frames=frames, image_size=IMAGE, vision_source="scratch",
                          vision={**TINY_VISION, "classes": CLASSES}, select_cells=4, pool=1, cell_dim=8,
                          git=TINY_GIT, max_new_tokens=10, tags=TAGS, slots=True, **extra)
    torch.manual_seed(0)
    tok = build_word_tokenizer(["1. put the [TEX] [SHP] into the [TEX] [SHP]"] + TAGS["texture"] + TAGS["shape"]
                               + list(POINTER_WORDS))
    return Captioner(cfg, tok)


def _slot_batch(m: Captioner):
    imgs = torch.rand(2, 3, 3, *IMAGE, generator=torch.Generator().manual_seed(0))
    imgs[:, 2, :, 8:24, 16:40] = 1.0                          # something changes before the last frame
    pv = m.pixel_values(imgs)
    enc = m.encode_texts(["1. put the [TEX] [SHP] into the [TEX] [SHP]"] * 2)
    is_ptr = torch.isin(enc["input_ids"], torch.tensor(m.pointer_ids))
    labels = torch.full_like(enc["input_ids"], -100)
    labels[is_ptr] = torch.tensor([4, 4, 5, 5] * 2)
    return {"pixel_values": pv, "pointer_labels": labels, **enc}


def test_slot_captioner_learns_the_pointer_and_decodes_tag_words(tmp_path):
    m = _slot_model()
    enc = m.frame_encoder
    assert m.tokens_per_frame == 4 + 2 and m.image_tokens == 6 * 3          # cell tokens + moved / base slots
    b = _slot_batch(m)
    assert b["pixel_values"].shape[2] == 2 * enc.tower.dim + 25
    table = m.slot_table(b["pixel_values"])
    assert not table["valid"][:, :2].any()                                  # the first frame shows no change
    first, parts = _overfit(m, b, 40)                                       # overfit one batch
    assert m.pointer["query"].weight.grad is not None
    assert parts["pointer"] < 0.3 * first["pointer"] and parts["lm"] < 0.3 * first["lm"]
    m.eval()
    out = m.decode_slots(b["pixel_values"])
    assert out[0].words[:4] == ["1.", "put", "the", "[TEX]"] and out[0].slots[3] == 4
    names = out[0].names
    text = m.generate(b["pixel_values"])[0]
    assert text.startswith(f"1. put the {' '.join(x for x in names[4] if x)}".strip())
    assert "[TEX]" not in text and "[SHP]" not in text
    # saved and reloaded (with LoRA: the pointer trains beside it) -> the same captions
    apply_lora(m, train_modules=("image_encoder.reduce", "image_encoder.role", "visual_projection", "pointer"))
    names_trained = trainable_names(m)
    assert any("pointer" in n for n in names_trained) and any("reduce_slot" in n for n in names_trained)
    m.save_pretrained(tmp_path / "slots")
    back = Captioner.from_pretrained(tmp_path / "slots")
    assert back.generate(b["pixel_values"]) == m.generate(b["pixel_values"])


def test_cached_decoding_steps_equal_the_full_forward_at_every_position():
    """decode_slots feeds one token a step through GIT's key / value cache; the last position's hidden state
    and the slots must be those of the full forward over the frames and the whole text, with LoRA too."""
    m = _slot_model(align_sentences=True, split_moves=True, relative_positions=True)   # the default profile's
    torch.nn.init.normal_(m.sentence_align.weight, std=0.5)   # make the sentence alignment count
    b = _slot_batch(m)
    pv, ids = b["pixel_values"], b["input_ids"]
    ev = m.frame_encoder.video_evidence(pv)
    m.eval()
    for lora in (False, True):
        if lora:
            apply_lora(m, train_modules=("pointer",))
            m.eval()
        cache = h_slots = None
        for t in range(1, ids.shape[1] + 1):
            h_step, h_slots, cache = m._slot_step(ids[:, :t], pv, ev, h_slots, cache)
            h_full, slots_full = m._slot_forward(ids[:, :t], torch.ones_like(ids[:, :t]), pv, ev)
            assert torch.allclose(h_step[:, -1], h_full[:, -1], atol=1e-5), (lora, t)
            assert torch.allclose(h_slots, slots_full, atol=1e-5)
    assert cache.get_seq_length() == m.image_tokens + ids.shape[1]


def test_counted_sentences_end_the_list_at_the_number_of_moves_the_key_frames_show():
    """count_sentences=keyframes: a model that learned to write two sentences writes one for a video whose
    key frames show one move (its wish to start sentence 2 ends the list), and may not end a video with two
    moves after one; free decoding keeps what the model writes."""
    two = "1. put the [TEX] [SHP] into the [TEX] [SHP] 2. put the [TEX] [SHP] into the [TEX] [SHP]"
    m = _slot_model()
    m.config.max_new_tokens = 24
    imgs = torch.rand(2, 1, 3, *IMAGE, generator=torch.Generator().manual_seed(0)).repeat(1, 3, 1, 1, 1)
    imgs[:, 2, :, 8:24, 16:40] = 1.0                 # frames a a b: one move (the last transition)
    b = {"pixel_values": m.pixel_values(imgs)}
    assert m.slot_table(b["pixel_values"])["valid"].reshape(2, 3, 2).any(-1).tolist() == [[False, False, True]] * 2
    enc = m.encode_texts([two] * 2)
    is_ptr = torch.isin(enc["input_ids"], torch.tensor(m.pointer_ids))
    labels = torch.full_like(enc["input_ids"], -100)
    labels[is_ptr] = torch.tensor([4, 4, 5, 5] * 4)
    _overfit(m, {"pixel_values": b["pixel_values"], "pointer_labels": labels, **enc}, 60)
    m.eval()
    free = m.decode_slots(b["pixel_values"])
    assert [w for w in free[0].words if w.endswith(".")] == ["1.", "2."]          # what it learned
    m.config.count_sentences = "keyframes"
    counted = m.decode_slots(b["pixel_values"])
    assert [w for w in counted[0].words if w.endswith(".")] == ["1."]
    assert counted[0].words == free[0].words[:len(counted[0].words)]            # the same first sentence, then the end
    with pytest.raises(ValueError, match="count_sentences"):
        CaptionerConfig(count_sentences="exact")


def test_slots_need_the_tower_and_its_tags():
    with pytest.raises(ValueError):
        CaptionerConfig(slots=True, git_source="microsoft/git-base", vision_source="git")
    with pytest.raises(ValueError):   # no tags: nothing to copy
        Captioner(CaptionerConfig(frames=2, image_size=IMAGE, vision_source="scratch", vision=TINY_VISION,
                                  select_cells=4, pool=1, cell_dim=8, git=TINY_GIT, slots=True),
                  build_word_tokenizer(["a"] + list(POINTER_WORDS)))


def test_train_captioner_stage_with_slots_on_two_suites(tiny_demos, tmp_path):  # noqa: F811
    """A tower with named classes (those of the tiny demos' objects) -> tags, pointer targets, per-suite sets."""
    from pipelines import train_captioner
    from pipelines.models.demo_clips import read_sidecar
    from pipelines.models.vision import VisionConfig, VisionEncoder

    objs = [o for line in read_sidecar(tiny_demos) for o in line["objects"]]
    classes = {"kind": ["background", "base", "dragged"],
               "texture": ["background", *sorted({o["texture"] for o in objs})],
               "shape": ["background", *sorted({o["shape"] for o in objs})]}
    torch.manual_seed(0)
    VisionEncoder(VisionConfig(**{**TINY_VISION, "image_size": IMAGE, "classes": classes})).save_pretrained(
        tmp_path / "tower")
    cfg = tiny_stage_cfg("captioner", tiny_demos, tmp_path, {
        "ravens_dir": str(tiny_demos), "ravens_repo_id": "local/vima_demos", "samples": 1,
        "heldout_dir": str(tiny_demos),
        "model": {"vision_source": str(tmp_path / "tower"), "slots": True, "select_cells": 6, "pool": 2,
                  "cell_dim": 8, "git": TINY_GIT, "max_new_tokens": 12, "frames": 4}})
    m = train_captioner.run(cfg)
    assert m["train"]["episodes"] == 6                                          # both suites trained on
    t = m["test_L1"]                                                            # (one episode per task: no test split)
    assert "slot_naming" in t and "oracle_names" in t
    assert 0.0 <= t["oracle_names"]["sub_instruction_accuracy"] <= 1.0
    assert any(k.startswith("moved_") for k in t["slot_naming"])
    meta = json.loads((tmp_path / "captioner" / "config.json").read_text())
    assert meta["captioner"]["slots"] and set(meta["captioner"]["tags"]) == {"texture", "shape"}
    back = Captioner.from_pretrained(tmp_path / "captioner")
    assert "[TEX]" in back.tokenizer.get_vocab() and hasattr(back, "pointer")
    # the default profile's place pointer travels with the saved model
    assert back.config.place_words == ["left", "middle", "right"] and PLACE_POINTER in back.tokenizer.get_vocab()
    assert back.config.region_words and "[REG]" in back.tokenizer.get_vocab()   # region_bounds: auto (the default)
    assert len(back.pointer_ids) == 4                                           # [TEX] [SHP] [POS] [REG]
    assert back.config.palette["red"] == [220, 40, 40] and "red swirl" not in back.config.palette  # palette: plain


def test_copy_suites_name_the_parts_copied_per_suite():
    from pipelines.train_captioner import copy_parts

    assert copy_parts(None) == {} and copy_parts(["vima", "ravens"]) == {"vima": ("texture", "shape"),
                                                                          "ravens": ("texture", "shape")}
    assert copy_parts({"vima": ["texture", "shape"], "ravens": ["texture"]})["ravens"] == ("texture",)
    with pytest.raises(ValueError, match="copy_suites.ravens"):
        copy_parts({"ravens": ["colour"]})
    with pytest.raises(ValueError, match="list of suites"):
        copy_parts("vima")


def test_constrained_naming_picks_the_likeliest_allowed_name_and_bans_words():
    """Lexically constrained decoding: a slot is named by the likeliest class ``names`` allows, the decoder
    never writes a banned word, and an impossible constraint leaves the caption as it was."""
    m = _slot_model()
    b = _slot_batch(m)
    _overfit(m, b, 40)
    m.eval()
    pv = b["pixel_values"]
    free = m.decode_slots(pv)[0]
    texture = free.names[4][0]
    other = next(t for t in TAGS["texture"] if t and t != texture)
    constrained = m.decode_slots(pv, names={"texture": [other]})[0]
    assert constrained.words == free.words and constrained.slots == free.slots   # the words are the decoder's
    assert all(n[0] == other for n in constrained.names)                        # every slot now says `other`
    assert m.generate(pv, names={"texture": [other]})[0] == constrained.text()
    assert m.generate(pv, names={"texture": ["no such colour"]}) == m.generate(pv)  # impossible: unconstrained
    assert "into" in free.words
    banned = m.decode_slots(pv, names={"banned_words": ["into", "not a word"]})[0]
    assert "into" not in banned.words and banned.words[:3] == free.words[:3]
    unwritable = m.decode_slots(pv, names={"banned_words": ["into"], "needed_words": ["hexagon"]})[0]
    assert unwritable.words == free.words                         # it could not write the allowed name anyway


PLACES = ["left", "middle", "right"]


def test_place_words_become_a_pointer_on_the_moved_slot_and_the_labels_give_the_reference_back():
    objs = [{"description": "red disk", "shape": "disk", "texture": "red"},
            {"description": "blue disk", "shape": "disk", "texture": "blue"}]
    subs = [{"text": "move the small red disk to the right peg", "objects": ["red disk"], "end": 11},
            {"text": "move the large blue disk to the middle peg", "objects": ["blue disk"], "end": 21}]
    ep = DemoEpisode(0, "towers_of_hanoi", "seen", 0, 22, subs, [0, 10, 20], objects=objs)
    known = {"texture": {"red": "red", "blue": "blue"}, "shape": {}}
    texts, ptrs = slot_caption_targets(ep, [0, 1], ep.keyframes, known, PLACES, ["peg"])
    assert texts == ["move the small [TEX] disk to the [POS] peg", "move the large [TEX] disk to the [POS] peg"]
    assert ptrs == [2, 2, 4, 4]                               # the place points at the moved object's slot
    names = oracle_slot_names(ep, ep.keyframes, known, PLACES, ["peg"])
    assert names[2] == ("red", "", "right", "") and names[4] == ("blue", "", "middle", "")
    words = format_caption(texts).split()
    it = iter(ptrs)
    cap = SlotCaption(words, [next(it) if w in (*POINTER_WORDS, PLACE_POINTER) else None for w in words], names)
    assert cap.text() == format_caption(ep.texts)
    # only a place word before a place noun: "left of", "the right side", other nouns stay words
    assert place_word("put the block left of the peg", PLACES, ["peg"]) is None
    assert delexicalize("sweep the dice into the left zone", [None, None], [2, 3], PLACES, ["peg"]) == (
        "sweep the dice into the left zone", [])
    # without place words nothing changes; a model without [POS] renders it as nothing, never crashes
    assert slot_caption_targets(ep, [0], ep.keyframes, known)[0] == ["move the small [TEX] disk to the right peg"]
    assert SlotCaption(["to", "the", PLACE_POINTER, "peg"], [None, None, 2, None], [("", "")] * 3).text() == \
        "to the peg"


def test_place_index_reads_the_place_relative_to_the_span_of_the_videos_moves():
    """The same three pegs anywhere on the table (and a stand twice as wide) give left, middle, right."""
    grid = (11, 21)
    for cols in ((0.1, 0.2, 0.3), (0.6, 0.7, 0.8), (0.2, 0.4, 0.6)):
        pts = torch.tensor([[[0.5, c] for c in cols]])
        span = video_span(pts, torch.ones(1, 3, dtype=torch.bool), grid)
        assert place_index(pts, span, grid, 3).tolist() == [[0, 1, 2]]
        # a point a little off a peg keeps its word; one far outside the span is clipped to the end
        off = torch.tensor([[[0.5, cols[1] + 0.02], [0.5, 0.99]]])
        assert place_index(off, span, grid, 3)[0, 0].item() == 1
    assert place_index(torch.tensor([[[0.5, 0.95]]]), span, grid, 2).tolist() == [[1]]


def _moves_video(paths: list[list[int]]) -> torch.Tensor:
    """(B, K, 2 dim + 25, gh, gw) inputs of a one-hot red block (rows 1-2) moved to the columns of each path."""
    gh, gw = OneHotTower.grid
    videos = []
    for path in paths:
        frames, prev = [], None
        for col in path:
            f = torch.zeros(5, gh, gw)
            f[:, 1, col] = f[:, 2, col] = _cell(1, 1)
            frames.append(_frame_input(f, f, []) if prev is None else
                          _frame_input(prev[0], f, [(r, c) for r in (1, 2) for c in (prev[1], col)]))
            prev = (f, col)
        videos.append(torch.cat(frames))
    return torch.stack(videos)


def test_a_slot_captioner_copies_the_place_word_from_where_the_object_went():
    """Two videos, one caption template: the place word must come from each video's geometry, which a
    decoder writing words could only guess (it sees the same tokens for both)."""
    cfg = CaptionerConfig(frames=4, image_size=IMAGE, vision_source="scratch", select_cells=4, pool=1, cell_dim=8,
                          git=TINY_GIT, max_new_tokens=24, tags=TAGS, slots=True, split_moves=True,
                          place_words=PLACES, place_nouns=["peg"])
    caption = "1. move the [TEX] [SHP] to the [POS] peg 2. move it to the [POS] peg"
    tok = build_word_tokenizer([caption] + TAGS["texture"] + TAGS["shape"] + list(POINTER_WORDS) + [PLACE_POINTER])
    torch.manual_seed(0)
    m = Captioner(cfg, tok, tower=OneHotTower())
    assert m.pointer_words == (*POINTER_WORDS, PLACE_POINTER) and len(m.pointer_ids) == 3
    pv = _moves_video([[0, 5, 2, 0], [5, 1, 3, 5]])             # right, middle, left | left, middle, right
    place = m.slot_table(pv)["place"]
    assert place[:, [2, 4, 6]].tolist() == [[2, 1, 0], [0, 1, 2]]
    enc = m.encode_texts([caption] * 2)
    labels = torch.full_like(enc["input_ids"], -100)
    labels[torch.isin(enc["input_ids"], torch.tensor(m.pointer_ids))] = torch.tensor([2, 2, 2, 4] * 2)
    batch = {"pixel_values": pv, "pointer_labels": labels, **enc}
    _overfit(m, batch, 60)
    m.eval()
    got = m.generate(pv)
    assert got == ["1. move the red block to the right peg 2. move it to the middle peg",
                   "1. move the red block to the left peg 2. move it to the middle peg"], got
    back = CaptionerConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))     # as config.json keeps it
    assert back.place_words == PLACES and back.place_nouns == ["peg"]


def test_place_words_are_validated_and_need_their_pointer_in_the_vocabulary():
    assert CaptionerConfig(slots=False, place_words=["left"]).place_words == ["left"]   # inert without slots
    for bad in ({"place_words": ["left"]}, {"place_nouns": []}):
        kw = {"slots": True, "select_cells": 4, "place_words": PLACES, "place_nouns": ["peg"], **bad}
        with pytest.raises(ValueError, match="place_words"):
            CaptionerConfig(**kw)
    cfg = CaptionerConfig(frames=2, image_size=IMAGE, vision_source="scratch", select_cells=4, pool=1, cell_dim=8,
                          git=TINY_GIT, tags=TAGS, slots=True, place_words=PLACES, place_nouns=["peg"])
    with pytest.raises(ValueError, match=r"\[POS\]"):
        Captioner(cfg, build_word_tokenizer(["a"] + TAGS["texture"] + TAGS["shape"] + list(POINTER_WORDS)),
                  tower=OneHotTower())


def _turn_video() -> torch.Tensor:
    """(1, 3, 3, H, W) in [0, 1]: a red L on a grey table, still, then turned 90 degrees counter-clockwise."""
    table = np.full((*IMAGE, 3), 200, np.uint8)
    patch = np.zeros((20, 20), bool)
    patch[2:18, 7:12] = True
    patch[13:18, 7:18] = True                                 # a bar with a foot to the right: an L
    frames = []
    for p in (patch, patch, np.rot90(patch)):
        f = table.copy()
        f[20:40, 50:70][p] = (180, 20, 20)
        frames.append(f)
    return torch.from_numpy(np.stack(frames)).permute(0, 3, 1, 2).float().div(255.0)[None]


def test_a_rotation_sentence_gets_the_angle_read_from_its_transitions_frames():
    text = "1. rotate the [TEX] [SHP] 30 degrees"
    cfg = CaptionerConfig(frames=3, image_size=IMAGE, vision_source="scratch",
                          vision={**TINY_VISION, "classes": CLASSES}, select_cells=4, pool=1, cell_dim=8,
                          git=TINY_GIT, max_new_tokens=10, tags=TAGS, slots=True)
    torch.manual_seed(0)
    tok = build_word_tokenizer([text, "rotate 30 60 90 120 150 degrees"] + TAGS["texture"] + TAGS["shape"]
                               + list(POINTER_WORDS))
    m = Captioner(cfg, tok)
    assert m.angle_words == (30, 60, 90, 120, 150)            # no "clockwise" in the vocabulary: no negatives
    imgs = _turn_video()
    pv = m.pixel_values(imgs)
    enc = m.encode_texts([text])
    labels = torch.full_like(enc["input_ids"], -100)
    labels[torch.isin(enc["input_ids"], torch.tensor(m.pointer_ids))] = 4   # frame 2's moved slot
    _overfit(m, {"pixel_values": pv, "pointer_labels": labels, **enc}, 60)
    m.eval()
    raw = [list((imgs[0].permute(0, 2, 3, 1) * 255).round().to(torch.uint8).numpy())]
    out = m.decode_slots(pv, frames=raw)[0]
    assert out.words[-2:] == ["30", "degrees"] and out.slots[3] == 4        # the decoder learnt the label's 30
    assert out.angles[2] is not None and abs(out.angles[2] - 90) <= 10      # the pixels say 90
    assert out.text().endswith("90 degrees") and out.text(angles=False).endswith("30 degrees")
    assert m.caption(imgs)[0][0].endswith("90 degrees")                     # the tool path reads its frames too
    assert m.decode_slots(pv)[0].text().endswith("30 degrees")              # without frames: the decoder's angle


def _put_video() -> torch.Tensor:
    """(1, 3, 3, H, W) in [0, 1]: a red block beside a yellow bowl, still, then put into the bowl."""
    frames = []
    for inside in (False, False, True):
        f = np.full((*IMAGE, 3), (198, 184, 159), np.uint8)
        f[16:40, 70:100] = (240, 210, 40)                          # the bowl
        r, c = (22, 79) if inside else (20, 20)
        f[r:r + 10, c:c + 10] = (220, 40, 40)                      # the block
        frames.append(f)
    return torch.from_numpy(np.stack(frames)).permute(0, 3, 1, 2).float().div(255.0)[None]


def test_plain_colours_are_read_from_the_pixels_when_the_names_are_the_palettes():
    """With the names constrained to colours of the model's palette, both slots' colours come from the frames (the
    tags know no "yellow"); free names or a patterned texture among the allowed keep the tower's tags."""
    text = "1. put the [TEX] block in the [TEX] bowl"
    palette = {"red": [220, 40, 40], "yellow": [240, 210, 40], "blue": [40, 80, 220]}
    cfg = CaptionerConfig(frames=3, image_size=IMAGE, vision_source="scratch",
                          vision={**TINY_VISION, "classes": CLASSES}, select_cells=4, pool=1, cell_dim=8,
                          git=TINY_GIT, max_new_tokens=12, tags=TAGS, slots=True, palette=palette)
    torch.manual_seed(0)
    tok = build_word_tokenizer([text, "put in yellow"] + TAGS["texture"] + TAGS["shape"] + list(POINTER_WORDS))
    m = Captioner(cfg, tok)
    imgs = _put_video()
    pv = m.pixel_values(imgs)
    enc = m.encode_texts([text])
    labels = torch.full_like(enc["input_ids"], -100)
    ptr = torch.isin(enc["input_ids"], torch.tensor(m.pointer_ids))
    labels[ptr] = torch.tensor([4, 5])                         # frame 2's moved slot, then its base
    _overfit(m, {"pixel_values": pv, "pointer_labels": labels, **enc}, 60)
    m.eval()
    raw = [list((imgs[0].permute(0, 2, 3, 1) * 255).round().to(torch.uint8).numpy())]
    colours = {"texture": ["red", "yellow", "blue"]}
    out = m.decode_slots(pv, names=colours, frames=raw)[0]
    assert out.slots[3] == 4 and out.slots[7] == 5, out
    assert out.text() == "1. put the red block in the yellow bowl"
    assert m.caption(imgs, names=colours)[0] == ["put the red block in the yellow bowl"]   # the tool path too
    for names in (None, {"texture": ["red", "blue swirl"]}):   # free, or a patterned name allowed: the tags
        assert "yellow" not in m.decode_slots(pv, names=names, frames=raw)[0].text()
    assert "yellow" not in m.decode_slots(pv, names=colours)[0].text()                    # no frames: the tags
    with pytest.raises(ValueError, match=r"palette\['red'\]"):
        CaptionerConfig(palette={"red": [220, 40]})
