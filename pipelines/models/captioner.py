"""MultiReAct's video captioner: a demonstration video -> its numbered list of sub-instructions.

Architecture: GIT (transformers' :class:`~transformers.GitForCausalLM`) over ``frames`` frames
of the video, with GIT's learned temporal (frame-index) embedding, generating
``"1. put the red block into the blue bowl 2. rotate the ..."``; peft LoRA on the text
decoder's attention (``query``, ``value``).

- ``paper`` profile (``git_source`` = a published GIT checkpoint by hub id or local path, e.g.
  ``microsoft/git-base-vatex``, ``vision_source: git``): GIT's own CLIP image encoder and
  tokenizer; frames are resized to its input size and normalised with CLIP's statistics; the
  checkpoint is frozen and LoRA + the visual projection + the temporal embeddings are trained.
- default profile (``git_source: config``): a small GIT built from ``git`` (no weights exist
  offline). GIT's image encoder cannot take our pretrained tower (a CLIP ViT module is
  expected), so :class:`TowerFrameEncoder` replaces ``git.image_encoder``: the frozen tower
  from ``models/vision`` (pretrained on dense per-cell simulator labels: that is where the
  dense auxiliary loss of the from-scratch experiments lives) turns each frame into 16 x 32
  cell features; with ``frame_deltas`` each cell also carries its change since the previous
  frame (what moved); cells are averaged over ``pool`` x ``pool`` blocks and the
  ``select_cells`` blocks most likely to show an object now or in the previous frame (the
  tower's foreground head) become the frame's image tokens, through one shared projector plus
  a row / column embedding (``select_cells: 0`` instead concatenates ``merge`` neighbouring
  cells per token). With ``tags`` (OSCAR-style object tags) each token also carries the
  tower's texture / shape class probabilities, which :class:`TagProjection` (in place of GIT's
  visual projection) turns into the word embeddings of the class names ("red swirl", "letter
  A"), shared with GIT's output layer (``tie_embeddings``), so naming an object is copying its
  tags. GIT adds its temporal embedding to every frame's tokens, as for its CLIP features.
  The tower is frozen, so the stage computes its features once per frame and feeds them
  instead of pixels (``pixel_values`` may be images (B, K, 3, H, W) or feature maps
  (B, K, C, gh, gw): the encoder tells them apart by the channel count); a video may have
  fewer than ``frames`` frames (the image-token count follows). Training: the whole small GIT
  (phase ``base``), then LoRA on its attention with the image side (projector, visual
  projection, temporal embeddings) (phase ``lora``) - the paper's recipe in miniature.

Object slots (``slots``, the default profile): naming the object that moved is what a caption
most often gets wrong, so each frame also gets two *slot* tokens built from what changed since
the previous key frame (:func:`slot_evidence`): the *moved* object (the changed cells of the
previous frame that are empty now: the object alone, before it was picked) and its *base* (what
the changed cells that are occupied now showed before: the bowl it went into), each with the
tower's texture / shape probabilities pooled over those cells, mean features, colour and
position. The decoder writes the pointer words ``[TEX]`` / ``[SHP]`` where a name goes and a
pointer head (query: the text position, key: a slot token, both at GIT's last layer) picks the
slot; :class:`SlotCaption` replaces each pointer word by the words of that slot's tag (its
argmax class), so a name is copied, never guessed from the scene. Training targets come from
the labels (:func:`pipelines.models.demo_clips.slot_caption_targets`). The pixels' change is
measured on a cached 12-channel colour signature per cell (:func:`pixel_signature`), not on the
tower's contextual features. Where the moved object went is copied the same way: ``[POS]`` (a peg,
relative to the span of the video's moves: :func:`place_index`) and ``[REG]`` (the 3 x 3 table region
of "the top left of the table", from the slot's absolute place in the top image: :func:`region_index`).
A rotation's angle is read from the pixels as well: the decoder writes a number before "degrees" (the angle is
not a name any tag holds), and given the key frames themselves (:meth:`Captioner.decode_slots` ``frames``,
:meth:`Captioner.caption`) the number is replaced by the turn between the two key frames of the transition the
sentence's object slot is on (:func:`pipelines.models.demo_clips.estimate_rotation`, snapped to the angles the
vocabulary says: :attr:`Captioner.angle_words`); ``SlotCaption.text(angles=False)`` keeps the decoder's.

Which frames: :func:`keyframe_indices` finds, from the pixels alone, the frames at which the
scene rests between actions (the tool returns out of view after every pick-and-place: runs of
near-identical frames), plus the first and the last frame; :func:`select_frames` keeps
``frames`` of them (evenly, first and last included) or pads by repeating the last (the scene
stays as it ends). Sweeps, whose spatula never leaves the view between pushes, give fewer key
frames than actions.

Saved (:meth:`Captioner.save_pretrained`): ``config.json``, ``tokenizer/``, ``model.safetensors``
(every non-LoRA weight, the tower's included, under the un-wrapped names) and ``adapter/``
(peft's ``save_pretrained``: the LoRA weights alone).

The MultiReAct tool: :func:`video_captioning` (frames array in, list of sub-instructions out).

Example:
    >>> format_caption(["put the red block into the blue bowl", "rotate the L-shaped block 90 degrees"])
    '1. put the red block into the blue bowl 2. rotate the L-shaped block 90 degrees'
    >>> parse_caption("1. put the red block into the blue bowl 2 . rotate it 3.")
    ['put the red block into the blue bowl', 'rotate it']
    >>> m = caption_metrics([["a b c", "d e"]], [["a b c", "d f"]])
    >>> m["exact_match"], m["sub_instruction_accuracy"], round(m["token_f1"], 3)
    (0.0, 0.5, 0.857)
    >>> select_frames([0, 20, 41], 5), select_frames(list(range(0, 80, 10)), 4)
    ([0, 20, 41, 41, 41], [0, 20, 50, 70])
"""

from __future__ import annotations

import json
import math
import re
from collections import Counter
from contextlib import contextmanager
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"
ADAPTER_DIR = "adapter"
TOKENIZER_DIR = "tokenizer"
PAD, UNK, BOS, EOS = "[PAD]", "[UNK]", "[CLS]", "[SEP]"
CLIP_MEAN, CLIP_STD = (0.48145466, 0.4578275, 0.40821073), (0.26862954, 0.26130258, 0.27577711)


# ------------------------------------------------------------------------------ captions as text
def format_caption(sub_instructions: Sequence[str]) -> str:
    """The numbered list the captioner is trained to write: ``"1. a 2. b"``."""
    return " ".join(f"{k}. {s.strip()}" for k, s in enumerate(sub_instructions, 1))


_ITEM = re.compile(r"(?:^|\s)\d+\s?\.(?=\s|$)")
_NUMBER = re.compile(r"\d+\.")    # a list item's number as the word tokenizer keeps it ("3.")


def parse_caption(text: Any) -> list[str]:
    """Sub-instructions of a generated numbered list (never raises; empty items are dropped)."""
    try:
        parts = _ITEM.split(" " + str(text))
        return [re.sub(r"\s+", " ", p).strip() for p in parts if p.strip()]
    except Exception:  # noqa: BLE001 - a tool must not crash the agent
        return []


def normalize_text(text: str) -> str:
    """Lower case, single spaces, ``l - shaped`` -> ``l-shaped`` (BERT-style decoders split hyphens)."""
    t = re.sub(r"\s*-\s*", "-", str(text).lower())
    return re.sub(r"\s+", " ", t).strip()


def build_word_tokenizer(corpus: Sequence[str]):
    """A case-preserving word-level tokenizer (whitespace split) over ``corpus`` + the list numbers.

    Special tokens: ``[PAD]`` 0, ``[UNK]`` 1, ``[CLS]`` 2 (begin), ``[SEP]`` 3 (end); decoding joins
    words with single spaces, so a caption round-trips exactly.

    >>> tok = build_word_tokenizer(["put the red block"])
    >>> tok.decode(tok("1. put the red cube")["input_ids"])
    '1. put the red [UNK]'
    """
    from tokenizers import Tokenizer, models, pre_tokenizers
    from transformers import PreTrainedTokenizerFast

    words: dict[str, None] = {}
    for text in list(corpus) + [f"{k}." for k in range(1, 21)]:
        words.update(dict.fromkeys(str(text).split()))
    vocab = {t: i for i, t in enumerate([PAD, UNK, BOS, EOS, *sorted(words)])}
    t = Tokenizer(models.WordLevel(vocab=vocab, unk_token=UNK))
    t.pre_tokenizer = pre_tokenizers.WhitespaceSplit()
    return PreTrainedTokenizerFast(tokenizer_object=t, unk_token=UNK, pad_token=PAD, bos_token=BOS,
                                   eos_token=EOS, cls_token=BOS, sep_token=EOS)


def _bos(tok) -> int:
    return tok.bos_token_id if tok.bos_token_id is not None else tok.cls_token_id


def _eos(tok) -> int:
    return tok.eos_token_id if tok.eos_token_id is not None else tok.sep_token_id


# ------------------------------------------------------------------------------ metrics
def token_f1(pred: str, ref: str) -> float:
    """Bag-of-words F1 of two texts (normalised)."""
    p, r = normalize_text(pred).split(), normalize_text(ref).split()
    if not p and not r:
        return 1.0
    common = sum((Counter(p) & Counter(r)).values())
    if common == 0:
        return 0.0
    prec, rec = common / len(p), common / len(r)
    return 2 * prec * rec / (prec + rec)


def corpus_bleu(preds: Sequence[str], refs: Sequence[str], max_n: int = 4) -> float:
    """Corpus BLEU-``max_n`` (Papineni et al.: clipped n-gram precisions, geometric mean, brevity
    penalty), one reference per prediction, on normalised words; 0 when an order has no match."""
    matches, totals = [0] * max_n, [0] * max_n
    plen = rlen = 0
    for p, r in zip(preds, refs, strict=True):
        pw, rw = normalize_text(p).split(), normalize_text(r).split()
        plen, rlen = plen + len(pw), rlen + len(rw)
        for n in range(1, max_n + 1):
            pc = Counter(tuple(pw[i:i + n]) for i in range(len(pw) - n + 1))
            rc = Counter(tuple(rw[i:i + n]) for i in range(len(rw) - n + 1))
            matches[n - 1] += sum((pc & rc).values())
            totals[n - 1] += max(len(pw) - n + 1, 0)
    if plen == 0 or min(matches) == 0:
        return 0.0
    log_p = sum(math.log(m / t) for m, t in zip(matches, totals, strict=True)) / max_n
    bp = 1.0 if plen > rlen else math.exp(1 - rlen / plen)
    return bp * math.exp(log_p)


_SLOTS = [  # (kind, pattern): the sub-instruction templates of pipelines.datasets.subgoals
    ("put_back", re.compile(r"^put the (?P<obj>.+) back where it was$")),
    ("put_in", re.compile(r"^put the (?P<obj>.+?) into the (?P<target>.+)$")),
    ("put_on", re.compile(r"^put the (?P<obj>.+?) on the (?P<target>.+)$")),
    ("rotate", re.compile(r"^rotate the (?P<obj>.+?) (?P<target>-?\d+ degrees.*)$")),
    ("sweep_into", re.compile(r"^sweep the (?P<obj>.+?) into the (?P<target>.+)$")),
    ("push_onto", re.compile(r"^push the (?P<obj>.+?) onto the (?P<target>.+)$")),
    ("push_to", re.compile(r"^push the (?P<obj>.+?) to (?P<target>.+)$")),
    ("move_to", re.compile(r"^move the (?P<obj>.+?) to (?P<target>.+)$")),
]


def sub_instruction_slots(text: str) -> tuple[str, str, str]:
    """(kind, moved object, target) of a sub-instruction ("", "", "" when no template fits).

    >>> sub_instruction_slots("put the red swirl block into the blue bowl")
    ('put_in', 'red swirl block', 'blue bowl')
    """
    t = normalize_text(text)
    for kind, pat in _SLOTS:
        m = pat.match(t)
        if m:
            return kind, m.group("obj"), m.groupdict().get("target") or ""
    return "", "", ""


def caption_metrics(preds: Sequence[Sequence[str]], refs: Sequence[Sequence[str]]) -> dict[str, float]:
    """Exact match of the whole list, per-sub-instruction accuracy (position-wise, over the
    reference items), count accuracy, mean token F1 of the joined lists and corpus BLEU-4; plus,
    position-wise, how often each slot of the template is right (kind of move, moved object,
    target: :func:`sub_instruction_slots`) - where the captions go wrong.

    Texts are compared normalised (:func:`normalize_text`).
    """
    if len(preds) != len(refs):
        raise ValueError(f"caption_metrics: {len(preds)} predictions for {len(refs)} references")
    n = len(refs)
    if n == 0:
        return {"episodes": 0}
    exact = items = hits = count = 0
    slots = np.zeros(3)
    f1s = []
    for p, r in zip(preds, refs, strict=True):
        pn, rn = [normalize_text(x) for x in p], [normalize_text(x) for x in r]
        exact += pn == rn
        count += len(pn) == len(rn)
        items += len(rn)
        hits += sum(a == b for a, b in zip(pn, rn, strict=False))
        for a, b in zip(pn, rn, strict=False):
            slots += [x == y and y != "" for x, y in zip(sub_instruction_slots(a), sub_instruction_slots(b),
                                                          strict=True)]
        f1s.append(token_f1(format_caption(p), format_caption(r)))
    k = max(items, 1)
    return {"episodes": n, "sub_instructions": items, "exact_match": exact / n,
            "sub_instruction_accuracy": hits / k, "count_accuracy": count / n,
            "kind_accuracy": float(slots[0] / k), "object_accuracy": float(slots[1] / k),
            "target_accuracy": float(slots[2] / k),
            "token_f1": float(np.mean(f1s)),
            "bleu4": corpus_bleu([format_caption(p) for p in preds], [format_caption(r) for r in refs])}


# ------------------------------------------------------------------------------ frames
def keyframe_indices(video: np.ndarray, rest_threshold: float = 0.1, min_rest: int = 3,
                     motion_threshold: float = 1.0, min_gap: int = 8, stride: int = 2) -> list[int]:
    """The frames at which the scene rests between actions, plus the first and the last.

    A rest is a run of more than ``min_rest`` consecutive frames whose mean absolute difference
    (0-255 scale, on every ``stride``-th pixel) stays below ``rest_threshold`` (the tool is out
    of view and nothing moves); runs before the first motion (a difference above
    ``motion_threshold``), within ``min_gap`` frames of the previous key frame, or touching the
    end are not counted. Works on decoded (lossy) video: compression noise is ~0.01-0.05.

    >>> v = np.zeros((40, 8, 8, 3), np.uint8); v[5:15, 0] = np.arange(10)[:, None, None] * 20
    >>> v[25:35, 1] = np.arange(10)[:, None, None] * 20; v[35:, 1] = 180
    >>> keyframe_indices(v, stride=1)
    [0, 15, 39]
    """
    v = np.asarray(video)
    if v.ndim != 4 or len(v) == 0:
        raise ValueError(f"keyframe_indices: expected (T, H, W, 3) frames, got shape {v.shape}")
    t = len(v)
    if t == 1:
        return [0]
    small = v[:, ::stride, ::stride].astype(np.int16)
    d = np.abs(np.diff(small, axis=0)).mean(axis=(1, 2, 3))
    moving = np.nonzero(d > motion_threshold)[0]
    k = int(moving[0]) if len(moving) else len(d)
    keys = [0]
    while k < len(d):
        if d[k] < rest_threshold:
            j = k
            while j < len(d) and d[j] < rest_threshold:
                j += 1
            if j - k >= min_rest and j < len(d) and k - keys[-1] > min_gap:
                keys.append(int(k))
            k = j
        else:
            k += 1
    if t - 1 - keys[-1] > min_gap or len(keys) == 1:
        keys.append(t - 1)
    else:
        keys[-1] = t - 1  # a rest just before the end is the final state
    return keys


def select_frames(keyframes: Sequence[int], k: int, pad: bool = True) -> list[int]:
    """``k`` of the key frames: evenly spaced ones (first and last kept), or all of them when there
    are fewer, padded by repeating the last (the scene stays as it ends) unless ``pad`` is False."""
    kf = list(keyframes)
    if not kf:
        raise ValueError("select_frames: no key frames")
    if len(kf) >= k:
        pos = np.linspace(0, len(kf) - 1, k).round().astype(int)
        return [kf[p] for p in pos]
    return kf + [kf[-1]] * (k - len(kf)) if pad else kf


# ------------------------------------------------------------------------------ configuration
@dataclass
class CaptionerConfig:
    """Everything needed to rebuild a captioner (saved as config.json; one knob per field)."""

    frames: int = 6                            # frames per video (GIT's num_image_with_embedding)
    image_size: tuple[int, int] = (128, 256)   # (H, W) of the demo frames
    vision_source: str = "models/vision"       # our VisionEncoder folder | "git" (the checkpoint's own) | "scratch"
    vision: dict[str, Any] = field(default_factory=dict)  # VisionConfig fields when vision_source == "scratch"
    select_cells: int = 20                     # object-centric tokens: the N most object-like pooled cells (0: merge)
    pool: int = 2                              # select_cells > 0: average tower cells over pool x pool blocks first
    merge: tuple[int, int] = (4, 8)            # select_cells 0: tower cells (rows, cols) concatenated into one token
    cell_dim: int = 128                        # per-cell projector width (the image token width when selecting)
    git_source: str = "config"                 # "config" (small GIT from `git`) | hub id / local path
    git: dict[str, Any] = field(default_factory=lambda: {
        "hidden_size": 192, "num_hidden_layers": 3, "num_attention_heads": 4, "intermediate_size": 576,
        "hidden_dropout_prob": 0.1, "attention_probs_dropout_prob": 0.1, "max_position_embeddings": 128})
    tokenizer: str = "words"                   # words (trained on the training captions) | a tokenizer path / hub id
    max_new_tokens: int = 80                   # generation limit (tokens)
    pad_frames: bool = False                   # pad videos with fewer key frames to `frames` (False: feed those)
    frame_deltas: bool = True                  # join each frame's tower features with their change since the last
    keyframes: dict[str, Any] = field(default_factory=dict)  # keyframe_indices options
    tags: dict[str, list[str]] = field(default_factory=dict)  # tower head -> class names as words (object tags)
    tie_embeddings: bool = True                # GIT's output layer shares the word embeddings (tags are copyable)
    slots: bool = False                        # object slots per key frame (moved / base) + a pointer that copies names
    change_threshold: float = 0.1              # slots: mean abs pixel change (0-1) at which a cell counts as changed
    split_moves: bool = False                  # slots only: tell a move off an occupied place from a rotation
    min_split: float = 2.0                     # split_moves: cells between the two groups at which it is a move
    relative_positions: bool = False           # slots only: also embed each slot's place relative to the video's span
    align_sentences: bool = False              # slots only: sentence k reads the slots of key-frame transition k
    count_sentences: str = "free"              # slots only: free (the decoder ends the list) | keyframes (one sentence
                                               # per key-frame transition: see sentence_budget)
    place_words: list[str] = field(default_factory=list)  # slots only (else inert): place words along the columns
    place_nouns: list[str] = field(default_factory=list)  # ("left", "middle", "right" + "peg"): copied, see PLACE_POINTER
    region_words: list[str] = field(default_factory=list)  # slots only: the 9 table regions, row-major (REGION_POINTER)
    region_bounds: list[float] = field(default_factory=list)  # (row 1/3, row 2/3, col 1/3, col 2/3) in image fractions
    palette: dict[str, list[int]] = field(default_factory=dict)  # slots only: plain colour name -> the RGB the frames
    # show it in; a video whose names are constrained to these colours gets them read from its pixels (slot_colours)

    def __post_init__(self) -> None:
        self.image_size = tuple(int(v) for v in self.image_size)  # type: ignore[assignment]
        self.merge = tuple(int(v) for v in self.merge)  # type: ignore[assignment]
        if self.frames < 1:
            raise ValueError(f"captioner.frames must be >= 1, got {self.frames}")
        if len(self.merge) != 2 or min(self.merge) < 1:
            raise ValueError(f"captioner.merge must be two positive integers, got {self.merge}")
        if self.vision_source == "git" and self.git_source == "config":
            raise ValueError("captioner: vision_source 'git' needs a published GIT checkpoint in git_source")
        if self.cell_dim < 1 or self.max_new_tokens < 1 or self.select_cells < 0:
            raise ValueError("captioner: cell_dim and max_new_tokens must be >= 1")
        if self.slots and (self.git_source != "config" or not self.select_cells or not self.frame_deltas):
            raise ValueError("captioner.slots need the tower (git_source config), select_cells > 0 and frame_deltas")
        if self.change_threshold <= 0:
            raise ValueError(f"captioner.change_threshold must be > 0, got {self.change_threshold}")
        if self.min_split <= 0:
            raise ValueError(f"captioner.min_split must be > 0 cells, got {self.min_split}")
        self.place_words, self.place_nouns = [str(w) for w in self.place_words], [str(w) for w in self.place_nouns]
        if self.slots and self.place_words and (len(self.place_words) < 2 or not self.place_nouns):
            raise ValueError("captioner.place_words need at least two words and place_nouns, got "
                             f"{self.place_words} / {self.place_nouns}")
        self.region_words = [str(w) for w in self.region_words]
        self.region_bounds = [float(v) for v in self.region_bounds]
        if bool(self.region_words) != bool(self.region_bounds):
            raise ValueError("captioner.region_words and region_bounds go together (both set or both empty), got "
                             f"{self.region_words} / {self.region_bounds}")
        if self.slots and self.region_words:   # inert without slots, as place_words
            b = self.region_bounds
            if len(self.region_words) != 9 or len(b) != 4 or not (0 < b[0] < b[1] < 1 and 0 < b[2] < b[3] < 1):
                raise ValueError("captioner.region_words need the 9 region names and region_bounds 4 image fractions "
                                 f"(row 1/3 < row 2/3, col 1/3 < col 2/3, each in (0, 1)), got {self.region_words} / "
                                 f"{self.region_bounds}")
        self.palette = {str(k): [int(c) for c in v] for k, v in dict(self.palette).items()}
        for k, v in self.palette.items():
            if len(v) != 3 or not all(0 <= c <= 255 for c in v):
                raise ValueError(f"captioner.palette[{k!r}] must be an RGB triple in 0..255, got {v}")
        if self.count_sentences not in ("free", "keyframes"):
            raise ValueError(f"captioner.count_sentences must be free or keyframes, got {self.count_sentences!r}")
        bad = sorted(set(self.keyframes) - {"rest_threshold", "min_rest", "motion_threshold", "min_gap", "stride"})
        if bad:
            raise ValueError(f"captioner.keyframes: unknown options {bad}")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["image_size"], d["merge"] = list(d["image_size"]), list(d["merge"])
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CaptionerConfig:
        valid = set(cls.__dataclass_fields__)
        bad = sorted(set(d) - valid)
        if bad:
            raise ValueError(f"captioner config: unknown keys {bad}; valid: {sorted(valid)}")
        return cls(**d)


# ------------------------------------------------------------------------------ the model
@torch.no_grad()
def objectness(tower: nn.Module, cells: torch.Tensor, deltas: bool = False) -> torch.Tensor:
    """(B, N) score of each cell showing an object: 1 - P(background) of the tower's first dense head
    ("kind" when present), with ``deltas`` the larger of now and the previous frame (features minus
    their change); a tower without dense heads scores the size of the change (or zero)."""
    dense = getattr(tower, "dense", None)
    dim = tower.dim
    if dense is not None and len(dense):
        head = dense["kind"] if "kind" in dense else next(iter(dense.values()))
        score = 1 - head(cells[..., :dim]).softmax(-1)[..., 0]
        if deltas:
            score = torch.maximum(score, 1 - head(cells[..., :dim] - cells[..., dim:2 * dim]).softmax(-1)[..., 0])
        return score
    if deltas:
        return cells[..., dim:2 * dim].norm(dim=-1)
    return torch.zeros(cells.shape[:2], device=cells.device)


def select_cells(tower: nn.Module, x: torch.Tensor, select: int, pool: int = 1, deltas: bool = False):
    """The ``select`` most object-like cells of feature maps ``x`` (B, C, gh, gw) after averaging over
    ``pool`` x ``pool`` blocks (a block scores its best cell): (cells (B, M, C), their indices (B, M)
    in raster order, the pooled grid (ph, pw)). ``select`` 0 keeps every pooled cell."""
    b, _, gh, gw = x.shape
    score = objectness(tower, x.flatten(2).transpose(1, 2), deltas).reshape(b, 1, gh, gw)
    if pool > 1:
        score, x = F.max_pool2d(score, pool), F.avg_pool2d(x, pool)
    ph, pw = x.shape[-2:]
    cells = x.flatten(2).transpose(1, 2)                                    # (B, ph * pw, C)
    if not select or select >= ph * pw:
        idx = torch.arange(ph * pw, device=x.device).expand(b, -1)
        return cells, idx, (ph, pw)
    idx = score.flatten(1).topk(select, dim=1).indices.sort(dim=1).values   # (B, M)
    return cells.gather(1, idx[..., None].expand(-1, -1, cells.shape[-1])), idx, (ph, pw)


def grid_embedding(idx: torch.Tensor, pw: int, row: torch.Tensor, col: torch.Tensor) -> torch.Tensor:
    """Row + column embedding (..., dim) of raster cell indices ``idx`` on a grid ``pw`` cells wide.

    Looked up with ``F.embedding``, not ``row[idx // pw]``: the backward of advanced indexing is
    ``index_put_(accumulate=True)``, which on the CPU with more than one thread adds repeated indices
    with atomic float adds in whatever order the threads run, so two processes of one config trained
    different weights (the reward, 2 threads); the embedding backward sums in a fixed order.

    >>> row, col = torch.zeros(2, 4), torch.ones(3, 4)
    >>> grid_embedding(torch.tensor([[0, 4]]), 3, row, col).shape
    torch.Size([1, 2, 4])
    """
    return F.embedding(idx // pw, row) + F.embedding(idx % pw, col)


# ------------------------------------------------------------------------------ object slots
#: slot roles per key frame: the object that moved since the previous key frame, what it now rests on
SLOT_ROLES = ("moved", "base")
#: pointer words of slot captions: a slot's texture words, its shape words (copied from the tower's tags)
POINTER_WORDS = ("[TEX]", "[SHP]")
#: the place pointer (``place_words``): the word of where a slot's object went, read from its column relative to the
#: span of the video's moves (:func:`place_index`), never generated: "move the small [TEX] disk to the [POS] peg"
PLACE_POINTER = "[POS]"
#: the region pointer (``region_words``): the table region a slot's object is in, read from its absolute position in
#: the top image (:func:`region_index`), never generated: "move the [TEX] [SHP] to the [REG] of the table"
REGION_POINTER = "[REG]"
#: the words after a rotation's angle ("rotate the [TEX] [SHP] 120 degrees[ clockwise]"): the decoder writes a
#: number there, and a slot caption with the video's frames replaces it by the turn read from the pixels between
#: the key frames of the transition its object slot is on (:func:`rotation_sentences`, :meth:`SlotCaption.text`)
DEGREES, CLOCKWISE = "degrees", "clockwise"


def rotation_sentences(words: Sequence[str], slots: Sequence[int | None]) -> list[tuple[int, int]]:
    """(index of the angle word, key frame of the sentence's first pointed slot) of every sentence of a slot
    caption that says "rotate ... <number> degrees" (a slot ``s`` is on the transition into key frame
    ``s // 2``: two slot roles per frame); sentences without a pointed slot are skipped.

    >>> rotation_sentences(["1.", "rotate", "the", "[TEX]", "[SHP]", "90", "degrees", "2.", "put", "the", "[SHP]"],
    ...                    [None, None, None, 5, 5, None, None, None, None, None, 3])
    [(5, 2)]
    """
    starts = [i for i, w in enumerate(words) if _NUMBER.fullmatch(w)]
    bounds = list(zip([0] + starts, starts + [len(words)], strict=True))
    out = []
    for a, b in bounds:
        if "rotate" not in words[a:b]:
            continue
        k = next((i for i in range(a, b - 1) if words[i].isdigit() and words[i + 1] == DEGREES), None)
        slot = next((s for s in slots[a:b] if s is not None), None)
        if k is not None and slot is not None:
            out.append((k, int(slot) // 2))
    return out
PIXEL_BLOCKS = 2   # pixel signature of a tower cell: mean colour of 2 x 2 sub-blocks (12 channels)
UNCHANGED = 0.02   # split_move: a cell whose change weight is below this is unchanged (the surroundings)


def pixel_signature(images: torch.Tensor, grid: tuple[int, int]) -> torch.Tensor:
    """(B, 12, gh, gw): each tower cell's mean colour over 2 x 2 sub-blocks of images (B, 3, H, W) in [0, 1]
    (cheap to cache; the change between two key frames is measured on it, not on the contextual features)."""
    gh, gw = grid
    x = F.adaptive_avg_pool2d(images, (PIXEL_BLOCKS * gh, PIXEL_BLOCKS * gw))
    return F.pixel_unshuffle(x, PIXEL_BLOCKS)


def split_move(w: torch.Tensor, grid: tuple[int, int], col_a: torch.Tensor, col_b: torch.Tensor, iters: int = 8
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Split the changed cells of a pick-and-place into where the object left and where it arrived.

    ``w`` (B, N) how much each cell of the (gh, gw) ``grid`` changed, ``col_a`` / ``col_b`` (B, N, 3) the
    cells' mean colour before and after. The changed cells are cut in two along their main axis (1-D
    two-means on the projection), and the group whose colour *before* matches the other group's colour
    *after* is the source: the object left it and now shows at the other. (Where the source is not
    empty afterwards - a disk lifted off a stack, a block off a fixture - the tower's foreground cannot
    tell the two places apart: both are occupied before and after.) A move between two places that look
    alike when empty (a lone disk from one bare peg to another) ties on that test, so a second one is
    added to it, in the same units: what is left behind looks like the surroundings. Each group's colour
    is compared with its nearest *unchanged* cell (``w`` below ``UNCHANGED``), and the source is the
    group that came closer to them (measured on 20 towers-of-hanoi demos: the large disk's bare-peg to
    bare-peg move was right in 8 of 20 on colour alone, 20 of 20 with both; all moves 91% -> 99%).
    Returns (source weights (B, N), destination weights (B, N), the distance between the two groups'
    centroids in cells (B,)); a rotation in place gives two halves of one blob, a small distance.

    >>> w = torch.zeros(1, 8); w[0, [1, 6]] = 1.0
    >>> ca, cb = torch.zeros(1, 8, 3), torch.zeros(1, 8, 3)
    >>> ca[0, 1, 0], cb[0, 6, 0], cb[0, 1, 1] = 1.0, 1.0, 1.0  # red at cell 1 before, at 6 after; green under it
    >>> src, dst, sep = split_move(w, (1, 8), ca, cb)
    >>> src[0].nonzero().tolist(), dst[0].nonzero().tolist(), round(float(sep[0]), 1)
    ([[1]], [[6]], 5.0)
    """
    gh, gw = grid
    rows = torch.arange(gh, device=w.device).repeat_interleave(gw).float()
    cols = torch.arange(gw, device=w.device).repeat(gh).float()
    pos = torch.stack([rows, cols], -1)                                     # (N, 2) in cells
    total = w.sum(-1, keepdim=True).clamp_min(1e-6)
    mean = (w[..., None] * pos).sum(1) / total                               # (B, 2)
    d = pos[None] - mean[:, None]                                            # (B, N, 2)
    cov = torch.einsum("bn,bni,bnj->bij", w, d, d) / total[..., None]
    cov = cov + 1e-6 * torch.eye(2, device=w.device)
    axis = torch.linalg.eigh(cov).eigenvectors[..., -1]                      # (B, 2) main axis
    proj = (d * axis[:, None]).sum(-1)                                       # (B, N)
    cut = torch.zeros(w.shape[0], device=w.device)
    for _ in range(iters):
        lo = (proj < cut[:, None]).float() * w
        hi = w - lo
        c_lo = (lo * proj).sum(-1) / lo.sum(-1).clamp_min(1e-6)
        c_hi = (hi * proj).sum(-1) / hi.sum(-1).clamp_min(1e-6)
        cut = (c_lo + c_hi) / 2

    def wmean(wt, f):
        return (wt[..., None] * f).sum(1) / wt.sum(-1, keepdim=True).clamp_min(1e-6)

    old_lo, new_lo, old_hi, new_hi = wmean(lo, col_a), wmean(lo, col_b), wmean(hi, col_a), wmean(hi, col_b)
    arrived = (old_hi - new_lo).abs().sum(-1) - (old_lo - new_hi).abs().sum(-1)  # > 0: lo's old colour is at hi
    still = w < UNCHANGED                                                    # (B, N) cells that did not change

    def to_surroundings(c):  # (B,) L1 distance of a colour (B, 3) to its nearest unchanged cell
        d = (c[:, None] - col_b).abs().sum(-1).masked_fill(~still, float("inf")).amin(-1)
        return torch.where(torch.isfinite(d), d, torch.zeros_like(d))

    left_behind = ((to_surroundings(old_lo) - to_surroundings(new_lo))
                   - (to_surroundings(old_hi) - to_surroundings(new_hi)))  # > 0: lo came to look like them
    lo_left = arrived + left_behind > 0
    src = torch.where(lo_left[:, None], lo, hi)
    dst = torch.where(lo_left[:, None], hi, lo)
    sep = (wmean(lo, pos) - wmean(hi, pos)).norm(dim=-1)
    return src, dst, sep


@torch.no_grad()
def slot_evidence(tower: nn.Module, x: torch.Tensor, tag_heads: Sequence[str], threshold: float,
                  split: bool = False, min_split: float = 2.0) -> dict[str, torch.Tensor]:
    """Where and what changed between the previous key frame (a) and this one (b), per slot role.

    ``x`` (B, 2 dim + 13, gh, gw): the frame's tower features, their change since frame a, the cells'
    pixel change and pixel signature (:meth:`Captioner.video_inputs`). A cell changed by ``w`` = pixel
    change / ``threshold`` (clipped to 1); with the tower's foreground probability in a and b
    (``kind`` head):

    - *moved*: what the changed cells showed in a where nothing is left in b - the object, alone, where
      it stood before it was picked (measured: in b it sits in or on its base, and the tower's tags of
      those cells name the base); when no such cell exists (a rotation in place), the changed cells of b;
    - *base*: what the changed cells showed in a where something is in b - what the object now covers
      (the bowl it was put into; the object itself for a rotation; nothing for a move to free table).

    With ``split``, a move whose source is occupied afterwards too (no cell left empty: a disk lifted
    off a stack) is told from a rotation in place by :func:`split_move`: when its two groups of changed
    cells lie ``min_split`` cells apart or more, *moved* is the source group in a and the destination
    group in b, and *base* only the destination's cells (without it both places pool into b and the
    centroid falls between them: where the object went is lost). With ``split`` the moved slot's
    centroid in b is also where the object is now (the changed cells occupied in b) when its source
    is left empty: its tags still pool the source alone.

    Returns (slots = 2 roles): ``probs`` {head: (B, 2, classes)} weighted mean of the tower's class
    probabilities (background removed, renormalised; zero when nothing changed), ``mass`` (B, 2)
    changed cells per role, ``features`` (B, 2, 2 dim + 12): mean features in a and b, mean colour in
    a and b, weighted centroids (row, col in [0, 1]) in a and b, log(1 + mass) in a and b;
    ``points`` (B, 2, 2, 2) those centroids (role, a / b, row / col in [0, 1]) and ``point_mass``
    (B, 2, 2) the weight behind each.
    """
    dim = tower.dim
    _, _, gh, gw = x.shape
    cells = x.flatten(2).transpose(1, 2)                                   # (B, N, C)
    fb = cells[..., :dim]
    fa = fb - cells[..., dim:2 * dim]
    w = (cells[..., 2 * dim] / threshold).clamp(0, 1)
    sig_b = cells[..., 2 * dim + 1:2 * dim + 13]
    sig_a = sig_b - cells[..., 2 * dim + 13:2 * dim + 25]
    col_a, col_b = (sig.reshape(*sig.shape[:2], 3, -1).mean(-1) for sig in (sig_a, sig_b))  # (B, N, 3)
    dense = tower.dense
    head = dense["kind"] if "kind" in dense else next(iter(dense.values()))
    fg_a, fg_b = 1 - head(fa).softmax(-1)[..., 0], 1 - head(fb).softmax(-1)[..., 0]
    source = w * fg_a * (1 - fg_b)
    in_place = (source.sum(-1, keepdim=True) < 1.0).float()                 # nothing left behind: use b
    moved_a, moved_b = source * (1 - in_place), w * fg_b * in_place
    base = w * fg_a * fg_b
    dest = w * fg_b                  # where the object is now (the changed cells occupied in b)
    if split:  # a move off an occupied place: source group in a, destination group in b
        src, dst, sep = split_move(w, (gh, gw), col_a, col_b)
        apart = in_place * (sep[:, None] >= min_split).float()
        moved_a = moved_a * (1 - apart) + src * fg_a * apart
        moved_b = moved_b * (1 - apart) + dst * fg_b * apart
        base = base * (1 - apart) + base * (dst > 0).float() * apart
        dest = dest * (1 - apart) + dst * fg_b * apart
    rows = torch.arange(gh, device=x.device).repeat_interleave(gw).float() / max(gh - 1, 1)
    cols = torch.arange(gw, device=x.device).repeat(gh).float() / max(gw - 1, 1)
    pa = {h: dense[h](fa).softmax(-1) for h in tag_heads}
    pb = {h: dense[h](fb).softmax(-1) for h in tag_heads}

    def wmean(weight, f):
        return (weight[..., None] * f).sum(1) / weight.sum(-1, keepdim=True).clamp_min(1e-6)

    feats, masses, probs = [], [], {h: [] for h in tag_heads}
    points, point_mass = [], []
    for w_a, w_b, w_at in ((moved_a, moved_b, dest if split else moved_b), (base, base, base)):
        m_a, m_b = w_a.sum(-1, keepdim=True), w_b.sum(-1, keepdim=True)
        rc = [torch.stack([(wt * rows).sum(-1), (wt * cols).sum(-1)], -1) / wt.sum(-1, keepdim=True).clamp_min(1e-6)
              for wt in (w_a, w_at)]
        points.append(torch.stack(rc, 1))
        point_mass.append(torch.cat([m_a, w_at.sum(-1, keepdim=True)], -1))
        feats.append(torch.cat([wmean(w_a, fa), wmean(w_b, fb), wmean(w_a, col_a), wmean(w_b, col_b), *rc,
                                torch.log1p(m_a), torch.log1p(m_b)], -1))
        if w_a is base:   # the base as it was before the object covered it
            masses.append(base.sum(-1))
            for h in tag_heads:
                probs[h].append((base[..., None] * pa[h]).sum(1))
        else:
            masses.append((m_a + m_b)[..., 0])
            for h in tag_heads:
                probs[h].append((moved_a[..., None] * pa[h]).sum(1) + (moved_b[..., None] * pb[h]).sum(1))
    out_probs = {}
    for h in tag_heads:
        p = torch.stack(probs[h], 1)
        p[..., 0] = 0.0
        out_probs[h] = p / p.sum(-1, keepdim=True).clamp_min(1e-6)
    return {"probs": out_probs, "mass": torch.stack(masses, 1), "features": torch.stack(feats, 1),
            "points": torch.stack(points, 1), "point_mass": torch.stack(point_mass, 1)}

#: relative slot positions: buckets of RELATIVE_STEP half-widths over [-RELATIVE_MAX, RELATIVE_MAX]
RELATIVE_STEP, RELATIVE_MAX = 0.25, 1.5
RELATIVE_BUCKETS = int(round(2 * RELATIVE_MAX / RELATIVE_STEP)) + 1


def video_span(points: torch.Tensor, valid: torch.Tensor, grid: tuple[int, int], min_half: float = 1.0
               ) -> torch.Tensor:
    """(B, 3): centre (row, col) and half-width in cells of the box around a video's ``points`` (B, P, 2) in
    [0, 1] of a (gh, gw) ``grid``, those with ``valid`` (B, P) only; one half-width for both axes (the
    larger, at least ``min_half``), so a row of pegs keeps its rows near zero. No valid point: (0, 0, 1).

    >>> video_span(torch.tensor([[[0.5, 0.0], [0.5, 1.0], [0.0, 0.0]]]), torch.tensor([[True, True, False]]),
    ...            (3, 9)).tolist()
    [[1.0, 4.0, 4.0]]
    """
    scale = torch.tensor([max(grid[0] - 1, 1), max(grid[1] - 1, 1)], dtype=points.dtype, device=points.device)
    p = points * scale
    big = torch.finfo(p.dtype).max
    lo = p.masked_fill(~valid[..., None], big).amin(1)
    hi = p.masked_fill(~valid[..., None], -big).amax(1)
    has = valid.any(1, keepdim=True)
    centre = torch.where(has, (lo + hi) / 2, torch.zeros_like(lo))
    half = torch.where(has[:, 0], ((hi - lo) / 2).amax(-1), torch.zeros_like(lo[:, 0])).clamp_min(min_half)
    return torch.cat([centre, half[:, None]], -1)


def relative_buckets(points: torch.Tensor, span: torch.Tensor, grid: tuple[int, int]) -> torch.Tensor:
    """Bucket index (long, same shape) of each (row, col) in ``points`` (B, ..., 2) in [0, 1], relative to the
    video's ``span`` (B, 3) (:func:`video_span`): (point - centre) / half-width, in RELATIVE_STEP steps,
    clipped to +-RELATIVE_MAX. Three pegs visited left to right fall in the buckets of -1, 0 and +1.

    >>> span = torch.tensor([[1.0, 4.0, 4.0]])
    >>> relative_buckets(torch.tensor([[[0.5, 0.0], [0.5, 0.5], [0.5, 1.0]]]), span, (3, 9))[0, :, 1].tolist()
    [2, 6, 10]
    """
    scale = torch.tensor([max(grid[0] - 1, 1), max(grid[1] - 1, 1)], dtype=points.dtype, device=points.device)
    shape = (span.shape[0],) + (1,) * (points.dim() - 2)
    rel = (points * scale - span[:, :2].reshape(*shape, 2)) / span[:, 2].reshape(*shape, 1)
    idx = ((rel.clamp(-RELATIVE_MAX, RELATIVE_MAX) + RELATIVE_MAX) / RELATIVE_STEP).round().long()
    return idx.clamp(0, RELATIVE_BUCKETS - 1)


def region_index(points: torch.Tensor, bounds: Sequence[float], grid: tuple[int, int]) -> torch.Tensor:
    """The table region (row-major index of the 3 x 3 grid) of each point of ``points`` (..., 2) (row, col in
    [0, 1] over the cell centres of ``grid``): the point's image fraction against ``bounds`` (row 1/3, row 2/3,
    col 1/3, col 2/3: where the table's thirds fall in the image, :func:`pipelines.train_captioner.region_bounds`).

    >>> region_index(torch.tensor([[0.0, 0.0], [0.5, 0.5], [1.0, 0.4]]), [0.3, 0.6, 0.3, 0.6], (4, 8)).tolist()
    [0, 4, 7]
    """
    gh, gw = grid
    v = (points[..., 0] * max(gh - 1, 1) + 0.5) / gh
    u = (points[..., 1] * max(gw - 1, 1) + 0.5) / gw
    row = (v >= bounds[0]).long() + (v >= bounds[1]).long()
    col = (u >= bounds[2]).long() + (u >= bounds[3]).long()
    return row * 3 + col


def place_index(points: torch.Tensor, span: torch.Tensor, grid: tuple[int, int], n: int) -> torch.Tensor:
    """Which of ``n`` places along the image's columns each point of ``points`` (B, S, 2) (row, col in [0, 1])
    is at, relative to the video's ``span`` (B, 3) (:func:`video_span`): the column's offset from the span's
    centre in half-widths, from -1 (place 0) to +1 (place n - 1), rounded to the nearest place. Three pegs
    visited by a tower of hanoi fall at -1, 0 and +1: left, middle, right. Measured on the slots of the
    towers-of-hanoi demos, this is the word the decoder had to learn from the relative-position embeddings
    (70% of moves right) and could not.

    >>> span = torch.tensor([[1.0, 4.0, 4.0]])
    >>> place_index(torch.tensor([[[0.5, 0.0], [0.5, 0.55], [0.5, 1.0], [0.5, 0.3]]]), span, (3, 9), 3).tolist()
    [[0, 1, 2, 1]]
    """
    scale = float(max(grid[1] - 1, 1))
    rel = (points[..., 1] * scale - span[:, 1:2]) / span[:, 2:3]
    return ((rel.clamp(-1, 1) + 1) / 2 * (n - 1)).round().long().clamp(0, n - 1)


class TowerFrameEncoder(nn.Module):
    """Stands in for GIT's image encoder: frozen tower cells -> image tokens, in one of two ways.

    - ``select`` > 0 (object-centric): cells are averaged over ``pool`` x ``pool`` blocks, and the
      ``select`` blocks most likely to show an object now or in the previous frame (the tower's
      own pretrained foreground head, maximum over the block; with ``deltas`` the previous
      frame's features are the current ones minus their change) become the tokens, in raster
      order, each mapped by one shared projector (what it learns about a red block holds anywhere
      on the table) plus a learned row / column embedding of its block;
    - ``select`` = 0: every cell reduced to ``cell_dim`` and ``merge`` = (rows, cols) neighbours
      concatenated into one token (position-specific weights).

    ``forward`` takes one frame per sample, as images (B, 3, H, W) in [0, 1] or as feature maps
    (B, dim or 2 dim, gh, gw) (features, then their change since the previous frame when
    ``deltas``), and returns ``last_hidden_state`` (B, tokens, out_dim).
    """

    def __init__(self, tower: nn.Module, cell_dim: int, merge: tuple[int, int], deltas: bool = False,
                 select: int = 0, pool: int = 1, tag_heads: Sequence[str] = (), slots: bool = False,
                 change_threshold: float = 0.1, split_moves: bool = False, min_split: float = 2.0,
                 relative_positions: bool = False):
        super().__init__()
        self.tower = tower
        self.deltas = deltas
        self.slots, self.change_threshold = bool(slots), float(change_threshold)
        self.split_moves, self.min_split = bool(split_moves) and self.slots, float(min_split)
        self.relative_positions = bool(relative_positions) and self.slots
        self.span: torch.Tensor | None = None  # (B, 3): the videos' slot span (video_span), set by reading()
        self.evidence: dict[tuple, dict[str, torch.Tensor]] | None = None  # per frame tensor, set by reading()
        self.select, self.pool = int(select), int(pool)
        dense = getattr(tower, "dense", {})
        missing = [h for h in tag_heads if h not in dense]
        if missing:
            raise ValueError(f"captioner.tags: the tower has no dense head {missing} (heads: {list(dense)})")
        if tag_heads and not self.select:
            raise ValueError("captioner.tags need object-centric tokens (select_cells > 0)")
        self.tag_heads = tuple(tag_heads)
        self.tag_sizes = tuple(dense[h].out_features for h in self.tag_heads)
        self.renaming: dict[str, torch.Tensor] | None = None  # head -> inverse class permutation (see Renamer)
        gh, gw = tower.grid
        mh, mw = merge
        if not self.select and (gh % mh or gw % mw):
            raise ValueError(f"captioner.merge {merge} must divide the tower's grid {gh}x{gw}")
        if self.select and (gh % self.pool or gw % self.pool):
            raise ValueError(f"captioner.pool {self.pool} must divide the tower's grid {gh}x{gw}")
        ph, pw = gh // self.pool, gw // self.pool
        if self.select > ph * pw:
            raise ValueError(f"captioner.select_cells {self.select} exceeds the {ph * pw} pooled cells")
        self.merge, self.grid = (mh, mw), (gh, gw)
        self.reduce = nn.Linear(tower.dim * (2 if deltas else 1) + (1 if self.slots else 0), cell_dim)
        if self.slots:  # slot tokens: their own projector (shared by both roles) + a role embedding
            self.reduce_slot = nn.Linear(2 * tower.dim + 12, cell_dim)
            self.role = nn.Parameter(torch.randn(len(SLOT_ROLES), cell_dim) * 0.02)
        if self.select:
            self.row = nn.Parameter(torch.randn(ph, cell_dim) * 0.02)
            self.col = nn.Parameter(torch.randn(pw, cell_dim) * 0.02)
        if self.slots:  # where the slot's object was (a) and is (b): row / column embeddings of the pooled grid
            self.reduce_slot_pos = nn.ParameterDict({k: nn.Parameter(torch.randn(n, cell_dim) * 0.02) for k, n in
                                                     (("row_a", ph), ("col_a", pw), ("row_b", ph), ("col_b", pw))})
        if self.relative_positions:  # where the slot was / is relative to the video's span (buckets of RELATIVE_STEP)
            self.reduce_slot_rel = nn.ParameterDict({k: nn.Parameter(torch.randn(RELATIVE_BUCKETS, cell_dim) * 0.02)
                                                     for k in ("row_a", "col_a", "row_b", "col_b")})
        for p in self.tower.parameters():
            p.requires_grad_(False)

    @property
    def tokens(self) -> int:
        if self.select:
            return self.select + (len(SLOT_ROLES) if self.slots else 0)
        return (self.grid[0] // self.merge[0]) * (self.grid[1] // self.merge[1])

    @property
    def out_dim(self) -> int:
        """Token width: the projector's, then (with tags) the class probabilities of every tag head."""
        return self.reduce.out_features * (1 if self.select else self.merge[0] * self.merge[1]) + sum(self.tag_sizes)

    @torch.no_grad()
    def features(self, images: torch.Tensor) -> torch.Tensor:
        """Tower feature maps (B, dim, gh, gw) of images (B, 3, H, W) in [0, 1]; with ``slots`` followed by
        each cell's pixel signature (:func:`pixel_signature`, 12 channels)."""
        self.tower.eval()
        cells = self.tower(images)
        f = cells.transpose(1, 2).reshape(cells.shape[0], -1, *self.grid)
        return torch.cat([f, pixel_signature(images, self.grid)], 1) if self.slots else f

    def slot_evidence(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """:func:`slot_evidence` of one frame's input (B, 2 dim + 25, gh, gw) (from :attr:`evidence` when the
        captioner computed it for this very frame tensor: it depends on the frozen tower alone)."""
        cached = (self.evidence or {}).get((x.data_ptr(), tuple(x.shape), tuple(x.stride())))
        if cached is not None:
            return cached
        return slot_evidence(self.tower, x, self.tag_heads, self.change_threshold, self.split_moves, self.min_split)

    def video_evidence(self, pixel_values: torch.Tensor) -> list[dict[str, torch.Tensor]]:
        """:meth:`slot_evidence` of every frame of a video batch (B, K, C, gh, gw)."""
        return [self.slot_evidence(pixel_values[:, k]) for k in range(pixel_values.shape[1])]

    @contextmanager
    def reading(self, pixel_values: torch.Tensor, evidence: list[dict[str, torch.Tensor]]):
        """While GIT encodes ``pixel_values`` frame by frame: each frame's slot evidence computed once
        (``evidence``, :meth:`video_evidence`) and, with ``relative_positions``, the videos' span."""
        self.evidence = {(pixel_values[:, k].data_ptr(), tuple(pixel_values[:, k].shape),
                          tuple(pixel_values[:, k].stride())): e for k, e in enumerate(evidence)}
        self.span = self.video_span(evidence) if self.relative_positions else None
        try:
            yield
        finally:
            self.evidence, self.span = None, None

    def video_span(self, evidence: list[dict[str, torch.Tensor]]) -> torch.Tensor:
        """(B, 3) per video, from its frames' :meth:`slot_evidence`: the centre (row, col) and half-width, in
        cells, of the places its objects were put (the moved slot's destination in every frame but the first;
        :func:`video_span`): the pegs a tower of hanoi visits, the pyramid's bottom row."""
        evs = evidence[1:]
        if not evs:
            return torch.zeros(evidence[0]["mass"].shape[0], 3, device=evidence[0]["mass"].device)
        pts = torch.stack([e["points"][:, 0, 1] for e in evs], 1)              # (B, K - 1, 2) where each went
        ok = torch.stack([e["point_mass"][:, 0, 1] for e in evs], 1) > 0.5       # (B, K - 1)
        return video_span(pts, ok, self.grid)

    def objectness(self, cells: torch.Tensor) -> torch.Tensor:
        """(B, N) score of each cell showing an object (see :func:`objectness`)."""
        return objectness(self.tower, cells, self.deltas)

    def forward(self, pixel_values: torch.Tensor, interpolate_pos_encoding: bool = False, **_: Any):
        from transformers.modeling_outputs import BaseModelOutput

        x = pixel_values
        if x.shape[1] == 3:  # images, not feature maps: a lone frame shows no motion
            x = self.features(x)[:, :self.tower.dim]
            if self.deltas:
                x = torch.cat([x, torch.zeros_like(x)], 1)
                if self.slots:  # no change; the pixel signature, and its (zero) change
                    sig = pixel_signature(pixel_values, self.grid)
                    x = torch.cat([x, x[:, :1] * 0, sig, torch.zeros_like(sig)], 1)
        b = x.shape[0]
        (gh, gw), (mh, mw) = self.grid, self.merge
        cells = x.flatten(2).transpose(1, 2)                                 # (B, gh * gw, C)
        if self.select:
            xs = x[:, :2 * self.tower.dim + 1] if self.slots else x   # cell tokens: features, change, pixel change
            chosen, idx, (_, pw) = select_cells(self.tower, xs, self.select, self.pool, self.deltas)
            tokens = self.reduce(chosen) + grid_embedding(idx, pw, self.row, self.col)
            if self.tag_heads:  # the tower's class probabilities of each chosen block (frozen heads)
                with torch.no_grad():
                    f = chosen[..., :self.tower.dim]
                    probs = [self.tower.dense[h](f).softmax(-1) for h in self.tag_heads]
                    for h, inverse in (self.renaming or {}).items():  # counterfactual names (training)
                        k = self.tag_heads.index(h)
                        probs[k] = probs[k].index_select(-1, inverse.to(probs[k].device))
                tokens = torch.cat([tokens, *probs], -1)
            if self.slots:  # the moved object and its base: pooled evidence + the tags' words
                ev = self.slot_evidence(x)
                st = self.reduce_slot(ev["features"]) + self.role
                pos, d = self.reduce_slot_pos, 2 * self.tower.dim + 6        # centroids (row, col) in a, then b
                for k, (r, c) in enumerate((("row_a", "col_a"), ("row_b", "col_b"))):
                    rc = ev["features"][..., d + 2 * k:d + 2 * k + 2]
                    ri = (rc[..., 0] * (len(pos[r]) - 1)).round().long().clamp(0, len(pos[r]) - 1)
                    ci = (rc[..., 1] * (len(pos[c]) - 1)).round().long().clamp(0, len(pos[c]) - 1)
                    st = st + pos[r][ri] + pos[c][ci]
                if self.relative_positions:
                    if self.span is None or self.span.shape[0] != b:
                        raise RuntimeError("TowerFrameEncoder: relative_positions need the videos' span "
                                           "(encode inside TowerFrameEncoder.reading)")
                    rel = relative_buckets(ev["points"], self.span, self.grid)     # (B, 2 roles, 2 (a, b), 2)
                    q = self.reduce_slot_rel
                    for k, (r, c) in enumerate((("row_a", "col_a"), ("row_b", "col_b"))):
                        st = st + q[r][rel[:, :, k, 0]] + q[c][rel[:, :, k, 1]]
                sp = [ev["probs"][h] for h in self.tag_heads]
                for h, inverse in (self.renaming or {}).items():
                    k = self.tag_heads.index(h)
                    sp[k] = sp[k].index_select(-1, inverse.to(sp[k].device))
                tokens = torch.cat([tokens, torch.cat([st, *sp], -1)], 1)
            return BaseModelOutput(last_hidden_state=tokens)
        r = self.reduce(cells)                                               # (B, gh * gw, c)
        r = r.reshape(b, gh // mh, mh, gw // mw, mw, -1).permute(0, 1, 3, 2, 4, 5)
        return BaseModelOutput(last_hidden_state=r.reshape(b, self.tokens, -1))


def sentence_budget(valid: torch.Tensor, frames: int) -> torch.Tensor:
    """(B,) how many sentences each video's caption must have: one per key-frame transition in which
    something changed (``valid`` (B, 2 K): the slot table's moved / base slots with change, frame k's at
    2 k and 2 k + 1; a padded frame repeats the last and changes nothing), at least 1; -1 (no budget: the
    decoder ends the list) where all ``frames`` frames are there and each shows a change, as a video with
    more key frames than ``frames`` is subsampled to them and its moves cannot be counted.

    >>> valid = torch.tensor([[0, 0, 1, 1, 1, 0, 0, 0],    # frames a b c c: two moves, then a pad
    ...                       [0, 0, 1, 0, 0, 1, 1, 1],    # four frames, three moves
    ...                       [0, 0, 0, 0, 0, 0, 0, 0]]).bool()
    >>> sentence_budget(valid, frames=4).tolist(), sentence_budget(valid, frames=8).tolist()
    ([2, -1, 1], [2, 3, 1])
    """
    if valid.ndim != 2 or valid.shape[1] % len(SLOT_ROLES):
        raise ValueError(f"sentence_budget: expected (B, 2 K) slot flags, got shape {tuple(valid.shape)}")
    k = valid.shape[1] // len(SLOT_ROLES)
    moves = valid.reshape(valid.shape[0], k, len(SLOT_ROLES)).any(-1)[:, 1:].sum(1)     # (B,)
    free = (moves == k - 1) & (k >= frames) & (k > 1)
    return torch.where(free, torch.full_like(moves, -1), moves.clamp(min=1))


def sentence_slots(input_ids: torch.Tensor, number_ids: torch.Tensor, h_slots: torch.Tensor) -> torch.Tensor:
    """(B, T, 2 H): at every text position, the hidden states of the two slots (moved, base) of key-frame
    transition k when the position is in sentence k of the numbered list (k = how many item numbers
    "1.", "2.", ... the text has up to there; 0 before the first: the first frame, which shows no change).
    Sentence k describes the k-th move, which the k-th transition shows (a video with fewer key frames than
    moves: the last transition; the model learns how much to trust it).

    >>> ids = torch.tensor([[0, 7, 5, 8, 5]])                # BOS "1." word "2." word
    >>> slots = torch.arange(6.0).reshape(1, 6, 1)          # 3 frames x (moved, base)
    >>> sentence_slots(ids, torch.tensor([7, 8]), slots)[0, :, 0].tolist()
    [0.0, 2.0, 2.0, 4.0, 4.0]
    """
    k = h_slots.shape[1] // len(SLOT_ROLES)
    sent = torch.isin(input_ids, number_ids.to(input_ids.device)).long().cumsum(1).clamp(max=k - 1)   # (B, T)
    b, t = sent.shape
    pair = h_slots.reshape(b, k, len(SLOT_ROLES) * h_slots.shape[-1])                                # (B, K, 2H)
    return pair.gather(1, sent[..., None].expand(b, t, pair.shape[-1]))


class Renamer:
    """Counterfactual names for training with object tags: permute the classes of a tag head (say
    texture; only ``classes`` when given) and rewrite the captions (or assertions) alike ("red
    swirl" -> "blue paisley" everywhere), while the tags' probabilities move with the permutation
    (:attr:`TowerFrameEncoder.renaming`, :attr:`pipelines.models.reward.TowerPooler.renaming`). The
    pixels still show the old texture, so the only way to name an object right is to copy its tag:
    what a model trained on a hundred demonstrations otherwise memorises scene by scene.

    >>> r = Renamer(["", "red", "red swirl", "blue"])
    >>> text, inverse = r.apply("put the red swirl block into the red bowl", np.array([0, 3, 1, 2]))
    >>> text, inverse.tolist()
    ('put the red block into the blue bowl', [0, 2, 3, 1])
    """

    def __init__(self, names: Sequence[str], classes: Sequence[int] | None = None):
        self.names = [str(n).split() for n in names]
        self.phrases = sorted(((tuple(w), c) for c, w in enumerate(self.names) if w), key=lambda x: -len(x[0]))
        allowed = set(range(len(self.names))) if classes is None else {int(c) for c in classes}
        self.named = np.array([c for c, w in enumerate(self.names) if w and c in allowed], dtype=np.int64)

    def permutation(self, rng: np.random.Generator) -> np.ndarray:
        """A random permutation of the named classes (class -> new class); unnamed ones stay."""
        perm = np.arange(len(self.names))
        perm[self.named] = rng.permutation(self.named)
        return perm

    def apply(self, text: str, perm: np.ndarray) -> tuple[str, torch.Tensor]:
        """(``text`` with every class phrase c replaced by phrase perm[c], longest phrases first; the
        inverse permutation, which maps the new class probabilities back: new = old[..., inverse])."""
        words, out, i = text.split(), [], 0
        while i < len(words):
            for phrase, c in self.phrases:
                if tuple(words[i:i + len(phrase)]) == phrase:
                    out += self.names[int(perm[c])]
                    i += len(phrase)
                    break
            else:
                out.append(words[i])
                i += 1
        inverse = np.empty_like(perm)
        inverse[perm] = np.arange(len(perm))
        return " ".join(out), torch.from_numpy(inverse).long()


class TagTable(nn.Module):
    """Word embeddings of class names: ``embed([probs per head])`` = sum over tag heads of the
    probability-weighted mean embedding of each class's words ("red swirl", "letter A"; none for
    background). The embeddings are read from ``embeddings`` (a reference to a model's word
    embedding, not a submodule: its weights stay the model's) at every call."""

    def __init__(self, tag_ids: Sequence[Sequence[Sequence[int]]], embeddings: nn.Embedding, pad_id: int):
        super().__init__()
        self._embeddings = [embeddings]
        self.sizes = [len(t) for t in tag_ids]
        for h, rows in enumerate(tag_ids):
            n = max([len(r) for r in rows] + [1])
            ids = torch.full((len(rows), n), pad_id, dtype=torch.long)
            mask = torch.zeros((len(rows), n))
            for c, r in enumerate(rows):
                ids[c, :len(r)] = torch.tensor(r, dtype=torch.long)
                mask[c, :len(r)] = 1.0
            self.register_buffer(f"ids_{h}", ids, persistent=False)
            self.register_buffer(f"mask_{h}", mask, persistent=False)

    @classmethod
    def from_names(cls, tags: dict[str, list[str]], tokenizer, embeddings: nn.Embedding,
                   sizes: Sequence[int] | None = None) -> TagTable:
        """From class names per head (tokenised with ``tokenizer``); ``sizes`` checks the class counts."""
        rows = [[tokenizer(t, add_special_tokens=False)["input_ids"] if t else [] for t in names]
                for names in tags.values()]
        for h, r, n in zip(tags, rows, sizes or [len(r) for r in rows], strict=True):
            if len(r) != n:
                raise ValueError(f"tags.{h}: {len(r)} class names for the tower's {n} classes")
        return cls(rows, embeddings, tokenizer.pad_token_id)

    def table(self, h: int) -> torch.Tensor:
        """(classes, width): mean word embedding of each class name of tag head ``h`` (zero for none)."""
        ids, mask = getattr(self, f"ids_{h}"), getattr(self, f"mask_{h}")
        e = self._embeddings[0](ids) * mask[..., None]
        return e.sum(1) / mask.sum(1, keepdim=True).clamp_min(1.0)

    def embed(self, probs: Sequence[torch.Tensor]) -> torch.Tensor:
        return sum(p @ self.table(h) for h, p in enumerate(probs))


class TagProjection(nn.Module):
    """GIT's visual projection for tokens that carry object tags (as OSCAR feeds detector tags).

    A token is [visual features (``split``) ; class probabilities of each tag head]. The visual part
    goes through a projection like GIT's own (Linear + LayerNorm); the tags become the word
    embeddings of the class names (:class:`TagTable` over GIT's word embeddings, tied to its output
    layer), so what the decoder learns to say about a word it can copy from any object showing it,
    including classes rarely seen in the captions.
    """

    def __init__(self, split: int, hidden: int, tags: TagTable, eps: float = 1e-5):
        super().__init__()
        self.split = int(split)
        self.projection = nn.Sequential(nn.Linear(self.split, hidden), nn.LayerNorm(hidden, eps=eps))  # as GIT's
        self.tags = tags
        self.scale = nn.Parameter(torch.ones(()))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.projection(x[..., :self.split])
        parts = torch.split(x[..., self.split:], self.tags.sizes, -1)
        return out + self.scale * self.tags.embed(parts)


def _build_tower(config: CaptionerConfig, root: Path | None) -> nn.Module:
    from pipelines.models.vision import VisionConfig, VisionEncoder

    if config.vision_source == "scratch":
        return VisionEncoder(VisionConfig.from_dict({**config.vision, "image_size": config.image_size}))
    p = Path(config.vision_source)
    if root is not None and not p.is_absolute():
        p = root / p
    return VisionEncoder.from_pretrained(p)


#: per tag head ("texture", "shape") the names a slot may be given (a head left out is unconstrained), and
#: under ``"banned_words"`` the words the decoder may not write itself (names it would otherwise guess), unless
#: a word of ``"needed_words"`` is outside its vocabulary
NameSet = Mapping[str, Iterable[str] | None]


def name_masks(tags: Mapping[str, Sequence[str]], names: NameSet | None) -> dict[str, torch.Tensor]:
    """Lexically constrained naming: per tag head, a boolean mask of the classes a slot may be named by.

    A slot is named by the most probable class its mask allows (:meth:`Captioner.slot_table`), so a
    caption can only say names from ``names`` (e.g. the colours the demonstration's suite can show): the
    tower's evidence still decides among them. Names are matched to class names case-insensitively,
    plurals as their singular ("blocks" -> "block"); a head that ``names`` leaves out (or None), or whose
    names match no class at all, allows every class: an impossible constraint never blanks a name.

    >>> m = name_masks({"texture": ["", "red", "red swirl", "blue"], "shape": ["", "block", "bowl"]},
    ...                {"texture": ["red", "Blue"], "shape": ["hexagon"]})
    >>> m["texture"].tolist(), m["shape"].tolist()
    ([False, True, False, True], [True, True, True])
    >>> name_masks({"shape": ["", "block", "bowl"]}, {"shape": ["blocks"]})["shape"].tolist()
    [False, True, False]
    """
    out = {}
    for head, classes in tags.items():
        if head in ("banned_words", "needed_words"):
            continue
        want = (names or {}).get(head)
        lower = [str(c).lower() for c in classes]
        if want is None:
            out[head] = torch.ones(len(classes), dtype=torch.bool)
            continue
        allowed = set()
        for w in want:
            w = str(w).lower().strip()
            allowed |= {w} if w in lower or not w.endswith("s") else {w, w[:-1]}
        mask = torch.tensor([c in allowed and c != "" for c in lower], dtype=torch.bool)
        out[head] = mask if bool(mask.any()) else torch.ones(len(classes), dtype=torch.bool)
    return out


@dataclass
class SlotCaption:
    """A slot captioner's output: ``words`` with pointer words ([TEX], [SHP], [POS]), ``slots`` (the slot
    index each pointer word points at, None for other words) and ``names`` (slot -> (texture words, shape
    words[, place word[, table region]]) from the tower's tags, the slot's place and its region). :meth:`text` renders it, with other
    names (e.g. the simulator's) if given.

    >>> SlotCaption(["1.", "put", "the", "[TEX]", "[SHP]", "to", "the", "[POS]", "peg"], [None] * 3 + [2, 2] + [None] * 2
    ...             + [2, None], [("", "", ""), ("", "", ""), ("red swirl", "letter A", "left")]).text()
    '1. put the red swirl letter A to the left peg'
    """

    words: list[str]
    slots: list[int | None]
    names: list[tuple[str, ...]]
    angles: list[int | None] = field(default_factory=list)  # per key frame: the turn since the one before (pixels)
    angle_words: tuple[int, ...] = ()  # the angles the captioner's vocabulary says (signed: < 0 is clockwise)

    def text(self, names: Sequence[tuple[str, ...]] | None = None, angles: bool = True) -> str:
        """The caption with every pointer word replaced by its slot's words (``names``: other names per slot)
        and, with ``angles`` and :attr:`angles` known, the angle of every rotation sentence replaced by the
        turn read from the frames of its transition (snapped to :attr:`angle_words`, "... clockwise" below 0).

        >>> SlotCaption(["1.", "rotate", "the", "[SHP]", "30", "degrees"], [None, None, None, 2, None, None],
        ...             [("", "")] * 2 + [("", "letter A")], angles=[None, -85], angle_words=(30, 90, -90)).text()
        '1. rotate the letter A 90 degrees clockwise'
        """
        from pipelines.models.demo_clips import snap_angle

        table = self.names if names is None else names
        parts = POINTER_WORDS + (PLACE_POINTER, REGION_POINTER)
        fill: dict[int, list[str]] = {}
        for k, frame in rotation_sentences(self.words, self.slots) if angles else ():
            turn = self.angles[frame] if 0 <= frame < len(self.angles) else None
            if turn is None:
                continue
            turn = snap_angle(turn, self.angle_words)
            fill[k] = [str(abs(turn)), DEGREES] + ([CLOCKWISE] if turn < 0 else [])
            fill[k + 1] = []
            if k + 2 < len(self.words) and self.words[k + 2] == CLOCKWISE:
                fill[k + 2] = []
        out = []
        for i, (w, s) in enumerate(zip(self.words, self.slots, strict=True)):
            if i in fill:
                out.extend(fill[i])
            elif w in parts:
                k = parts.index(w)
                ok = s is not None and 0 <= s < len(table) and k < len(table[s])
                out.append(table[s][k] if ok else "")
            else:
                out.append(w)
        return " ".join(x for x in out if x)


def suite_texture_names(suite: Any) -> list[str]:
    """The display names of every texture a suite's levels use (a :class:`pipelines.tasks.suite.Suite`),
    sorted: ravens' plain colours. What the MultiReAct captioner tool's ``names: constrained`` allows and what
    stage ``train_captioner`` evaluates ``test_ravens_constrained`` with (one definition for both).

    >>> from pipelines.tasks.suite import load_suite
    >>> suite_texture_names(load_suite("ravens"))[:3]
    ['blue', 'brown', 'cyan']
    """
    from pipelines.sim.textures import get_texture

    return sorted({get_texture(t).display for lv in suite.levels.values() for t in lv.textures})


def pixel_palette(config: CaptionerConfig, names: NameSet | None) -> dict[str, list[int]]:
    """The colours a slot's texture is read from the pixels by (:func:`~pipelines.models.demo_clips.slot_colours`):
    ``names``' texture names when every one is a colour of the model's ``palette`` (a demonstration of
    plain-coloured objects, as the ravens suite's), else none (free names, or a patterned texture among them: the
    tower's tags name those).

    >>> c = CaptionerConfig(palette={"red": [220, 40, 40], "blue": [40, 80, 220]})
    >>> pixel_palette(c, {"texture": ["red"]}), pixel_palette(c, {"texture": ["red", "red swirl"]})
    ({}, {})
    >>> c.slots = True
    >>> pixel_palette(c, {"texture": ["red"]}), pixel_palette(c, {"texture": ["red", "red swirl"]}), pixel_palette(c, None)
    ({'red': [220, 40, 40]}, {}, {})
    """
    want = (names or {}).get("texture")
    pal = config.palette
    if not config.slots or not want or not pal or any(str(w) not in pal for w in want):
        return {}
    return {str(w): pal[str(w)] for w in want}


class Captioner(nn.Module):
    """GIT over video frames (see the module docstring); ``self.git`` is the (peft-wrapped) GIT."""

    def __init__(self, config: CaptionerConfig, tokenizer, git: nn.Module | None = None,
                 tower: nn.Module | None = None, root: Path | None = None):
        super().__init__()
        from transformers import GitConfig, GitForCausalLM

        self.config = c = config
        self.tokenizer = tokenizer
        if c.git_source == "config":
            encoder = TowerFrameEncoder(tower if tower is not None else _build_tower(c, root), c.cell_dim, c.merge,
                                        c.frame_deltas, c.select_cells, c.pool, tag_heads=list(c.tags),
                                        slots=c.slots, change_threshold=c.change_threshold,
                                        split_moves=c.split_moves, min_split=c.min_split,
                                        relative_positions=c.relative_positions)
            if git is None:
                vocab = len(tokenizer)
                gc = GitConfig(vocab_size=vocab, pad_token_id=tokenizer.pad_token_id,
                               bos_token_id=tokenizer.bos_token_id, eos_token_id=tokenizer.eos_token_id,
                               num_image_with_embedding=c.frames, tie_word_embeddings=c.tie_embeddings,
                               # GIT builds a CLIP ViT from this; it is replaced at once (its width must match)
                               vision_config={"hidden_size": encoder.out_dim, "num_hidden_layers": 1,
                                              "num_attention_heads": 1, "intermediate_size": 4,
                                              "image_size": 8, "patch_size": 8},
                               **c.git)
                git = GitForCausalLM(gc)
            git.git.image_encoder = encoder
            if c.tags:
                table = TagTable.from_names(c.tags, tokenizer, git.git.embeddings.word_embeddings, encoder.tag_sizes)
                git.git.visual_projection = TagProjection(c.cell_dim, git.config.hidden_size, table)
            self.image_tokens = encoder.tokens * c.frames
        else:
            if git is None:
                gc = GitConfig.from_pretrained(c.git_source)
                gc.num_image_with_embedding = c.frames  # new temporal embeddings start at zero when absent
                git, info = GitForCausalLM.from_pretrained(c.git_source, config=gc, output_loading_info=True)
                if any("img_temporal_embedding" in k for k in info.get("missing_keys", [])):
                    with torch.no_grad():  # new temporal embeddings start at zero, as in GIT's own init
                        for prm in git.git.img_temporal_embedding:
                            prm.zero_()
            v = git.config.vision_config
            self.image_tokens = ((int(v.image_size) // int(v.patch_size)) ** 2 + 1) * c.frames
        self.tokens_per_frame = self.image_tokens // c.frames
        self.git = git
        self._set_frames(c.frames)
        if c.slots:  # pointer from the text position to a slot token (both at GIT's last layer)
            missing = [w for w in self.pointer_words if w not in tokenizer.get_vocab()]
            if missing:
                raise ValueError(f"captioner.slots: the tokenizer lacks the pointer words {missing}")
            if sorted(c.tags) != ["shape", "texture"]:
                raise ValueError(f"captioner.slots need the texture and shape tags, got {sorted(c.tags)}")
            h = git.config.hidden_size
            self.pointer = nn.ModuleDict({"query": nn.Linear(h, h), "key": nn.Linear(h, h)})
            self.pointer_ids = [tokenizer.convert_tokens_to_ids(w) for w in self.pointer_words]
            if c.align_sentences:  # text hidden += W [moved slot, base slot] of the transition its sentence is on
                self.sentence_align = nn.Linear(2 * h, h)
                nn.init.zeros_(self.sentence_align.weight)
                nn.init.zeros_(self.sentence_align.bias)
                numbers = sorted(i for w, i in tokenizer.get_vocab().items() if _NUMBER.fullmatch(w))
                self.register_buffer("number_ids", torch.tensor(numbers, dtype=torch.long), persistent=False)
        if c.vision_source == "git":
            self.register_buffer("mean", torch.tensor(CLIP_MEAN).view(1, 1, 3, 1, 1), persistent=False)
            self.register_buffer("std", torch.tensor(CLIP_STD).view(1, 1, 3, 1, 1), persistent=False)

    # -- pieces
    @property
    def pointer_words(self) -> tuple[str, ...]:
        """The pointer words this model writes: [TEX], [SHP], with ``place_words`` [POS], with ``region_words``
        [REG]."""
        return (POINTER_WORDS + ((PLACE_POINTER,) if self.places else ())
                + ((REGION_POINTER,) if self.regions else ()))

    @property
    def angle_words(self) -> tuple[int, ...]:
        """The rotation angles the vocabulary says: its number words that are multiples of 5 up to 180 (the
        sub-instructions round turns to 5 degrees), also negative (clockwise) when it knows "clockwise"."""
        vocab = self.tokenizer.get_vocab()
        pos = sorted(int(w) for w in vocab if w.isdigit() and 0 < int(w) <= 180 and int(w) % 5 == 0)
        return tuple(pos + ([-v for v in pos] if CLOCKWISE in vocab else []))

    def pixel_palette(self, names: NameSet | None) -> dict[str, list[int]]:
        """The colours a slot's texture is read from the pixels by (see :func:`pixel_palette`)."""
        return pixel_palette(self.config, names)

    @property
    def regions(self) -> list[str]:
        """The table regions a slot can be named by (``region_words``; none without slots)."""
        return list(self.config.region_words) if self.config.slots else []

    @property
    def places(self) -> list[str]:
        """The place words a slot can be named by (``place_words``; none without slots)."""
        return list(self.config.place_words) if self.config.slots else []

    def _set_frames(self, k: int) -> None:
        """GIT counts image tokens from its CLIP config (loss offset, cache mask): set ours for ``k`` frames."""
        if not 1 <= k <= self.config.frames:
            raise ValueError(f"captioner: {k} frames given, the model takes 1..{self.config.frames}")
        for layer in self.base.git.encoder.layer:
            layer.attention.self.image_patch_tokens = self.tokens_per_frame * k

    @property
    def base(self):
        """The GitForCausalLM (under the peft wrapper when LoRA is applied)."""
        return self.git.get_base_model() if hasattr(self.git, "get_base_model") else self.git

    @property
    def frame_encoder(self) -> nn.Module:
        return self.base.git.image_encoder

    @property
    def caches_features(self) -> bool:
        """Whether the (frozen) image encoder's features can be computed once and fed instead of pixels."""
        return isinstance(self.frame_encoder, TowerFrameEncoder)

    def frame_features(self, images: torch.Tensor) -> torch.Tensor:
        """Per-frame tower feature maps (B, K, dim, gh, gw) of images (B, K, 3, H, W) in [0, 1] (frozen: cacheable)."""
        b, k = images.shape[:2]
        f = self.frame_encoder.features(images.reshape(b * k, *images.shape[2:]))
        return f.reshape(b, k, *f.shape[1:])

    def video_inputs(self, features: torch.Tensor) -> torch.Tensor:
        """GIT's input from per-frame feature maps (B, K, dim, gh, gw): with ``frame_deltas`` each frame's
        features are joined by their change since the previous frame (zero for the first)."""
        if not self.config.frame_deltas:
            return features
        prev = torch.cat([features[:, :1], features[:, :-1]], 1)
        if self.config.slots:  # [features, their change, pixel change (mean abs, 0-1), pixel signature, its change]
            dim = self.frame_encoder.tower.dim
            d = features - prev
            change = d[:, :, dim:].abs().mean(2, keepdim=True)
            return torch.cat([features[:, :, :dim], d[:, :, :dim], change, features[:, :, dim:], d[:, :, dim:]], 2)
        return torch.cat([features, features - prev], 2)

    def pixel_values(self, images: torch.Tensor) -> torch.Tensor:
        """(B, K, 3, H, W) in [0, 1] -> GIT's input (tower feature maps, or resized normalised pixels)."""
        if self.caches_features:
            return self.video_inputs(self.frame_features(images))
        size = int(self.base.config.vision_config.image_size)
        b, k = images.shape[:2]
        x = torch.nn.functional.interpolate(images.reshape(b * k, *images.shape[2:]), size=(size, size),
                                            mode="bicubic", align_corners=False).reshape(b, k, 3, size, size)
        return (x - self.mean) / self.std

    def encode_texts(self, captions: Sequence[str]) -> dict[str, torch.Tensor]:
        """``[BOS] caption [EOS]`` ids and mask (padded)."""
        tok = self.tokenizer
        rows = [[_bos(tok)] + tok(t, add_special_tokens=False)["input_ids"]
                + [_eos(tok)] for t in captions]
        n = max(len(r) for r in rows)
        ids = torch.full((len(rows), n), tok.pad_token_id, dtype=torch.long)
        mask = torch.zeros((len(rows), n), dtype=torch.long)
        for i, r in enumerate(rows):
            ids[i, :len(r)] = torch.tensor(r)
            mask[i, :len(r)] = 1
        return {"input_ids": ids, "attention_mask": mask}

    # -- slots
    def name_masks(self, names: NameSet | None) -> dict[str, torch.Tensor]:
        """Per tag head the classes a slot may be named by (see :func:`name_masks`)."""
        return name_masks({h: self.config.tags[h] for h in ("texture", "shape")}, names)

    def banned_ids(self, names: NameSet | None) -> torch.Tensor:
        """Token ids of ``names["banned_words"]`` the tokenizer knows (the decoder never writes them); none
        when a word of ``names["needed_words"]`` (the allowed names) is not in the vocabulary: a decoder
        that cannot write the allowed name would only be pushed off its sentence by the ban."""
        vocab = self.tokenizer.get_vocab()
        if any(w not in vocab for w in (names or {}).get("needed_words") or ()):
            return torch.zeros(0, dtype=torch.long)
        words = sorted({w for w in (names or {}).get("banned_words") or () if w in vocab})
        return torch.tensor([vocab[w] for w in words], dtype=torch.long)

    def slot_table(self, pixel_values: torch.Tensor, names: NameSet | None = None,
                   evidence: list[dict[str, torch.Tensor]] | None = None) -> dict[str, torch.Tensor]:
        """Per video the 2 K slots (frame k's moved object, its base: index 2 k + role): ``mass`` (B, 2K),
        ``valid`` (B, 2K) (something changed there), ``texture`` / ``shape`` (B, 2K) argmax class, over
        the classes ``names`` allows (every class when None), with ``place_words`` ``place`` (B, 2K) the index
        of the place word of where the slot's object is now (:func:`place_index`), with ``region_words``
        ``region`` (B, 2K) its table region (:func:`region_index`); ``evidence``: the frames'
        slot evidence when already computed."""
        ev = evidence if evidence is not None else self.frame_encoder.video_evidence(pixel_values)
        mass = torch.stack([e["mass"] for e in ev], 1).flatten(1)
        out = {"mass": mass, "valid": mass > 0.5}
        if self.places or self.regions:  # where each slot's object is now: among the place words, the table regions
            enc = self.frame_encoder
            pts = torch.stack([e["points"][:, :, 1] for e in ev], 1).flatten(1, 2)            # (B, 2K, 2)
            if self.places:
                out["place"] = place_index(pts, enc.video_span(ev), enc.grid, len(self.places))
            if self.regions:
                out["region"] = region_index(pts, self.config.region_bounds, enc.grid)
        masks = self.name_masks(names)
        for h in ("texture", "shape"):
            probs = torch.stack([e["probs"][h] for e in ev], 1).flatten(1, 2)
            out[h] = probs.masked_fill(~masks[h].to(probs.device), -1.0).argmax(-1)
        return out

    def _slot_forward(self, input_ids, attention_mask, pixel_values, evidence=None):
        """GIT's last hidden states split: (text hidden (B, T, H), slot hidden (B, 2K, H)); ``evidence``: the
        frames' slot evidence (:meth:`TowerFrameEncoder.video_evidence`, computed when None)."""
        k = pixel_values.shape[1]
        enc = self.frame_encoder
        if evidence is None:
            evidence = enc.video_evidence(pixel_values)
        with enc.reading(pixel_values, evidence):
            hidden = self.base.git(input_ids=input_ids, attention_mask=attention_mask,
                                   pixel_values=pixel_values).last_hidden_state
        n_img = self.tokens_per_frame * k
        img = hidden[:, :n_img].reshape(hidden.shape[0], k, self.tokens_per_frame, -1)
        h_text, h_slots = hidden[:, n_img:], img[:, :, -len(SLOT_ROLES):].flatten(1, 2)
        if self.config.align_sentences:
            h_text = h_text + self.sentence_align(sentence_slots(input_ids, self.number_ids, h_slots))
        return h_text, h_slots

    def _slot_step(self, ids, pixel_values, evidence, h_slots=None, cache=None):
        """One step of greedy decoding: (the text's last hidden state (B, 1, H), h_slots, GIT's key / value cache),
        equal to the last position of :meth:`_slot_forward` (ids, pixel_values). GIT's image tokens attend only to
        each other, so their hidden states (the slots) do not change as the text grows: the first call (``cache``
        None) runs the frames and the text and keeps the cache; every later call feeds the newest token alone,
        at its position in the text. Measured on 15 demos of 5 ravens tasks (one thread): decoding 0.98 -> 0.20 s a
        caption (the frame encoder ran again at each of up to 80 tokens), the same words and pointers in 15 of
        15, hidden states within 6e-6."""
        from transformers import DynamicCache

        if cache is None:
            cache = DynamicCache(config=self.base.config)
            enc = self.frame_encoder
            with enc.reading(pixel_values, evidence):
                hidden = self.base.git(input_ids=ids, attention_mask=torch.ones_like(ids), pixel_values=pixel_values,
                                       cache=cache, use_cache=True).last_hidden_state
            k = pixel_values.shape[1]
            n_img = self.tokens_per_frame * k
            img = hidden[:, :n_img].reshape(hidden.shape[0], k, self.tokens_per_frame, -1)
            h_slots, h_last = img[:, :, -len(SLOT_ROLES):].flatten(1, 2), hidden[:, -1:]
        else:
            pos = torch.full((ids.shape[0], 1), ids.shape[1] - 1, dtype=torch.long, device=ids.device)
            h_last = self.base.git(input_ids=ids[:, -1:], position_ids=pos, cache=cache,
                                   use_cache=True).last_hidden_state
        if self.config.align_sentences:
            h_last = h_last + self.sentence_align(sentence_slots(ids, self.number_ids, h_slots)[:, -1:])
        return h_last, h_slots, cache

    def _pointer_logits(self, h_text, h_slots, valid):
        q, kk = self.pointer["query"](h_text), self.pointer["key"](h_slots)
        logits = q @ kk.transpose(1, 2) / math.sqrt(q.shape[-1])            # (B, T, 2K)
        return logits.masked_fill(~valid[:, None, :], -1e4)

    # -- training
    def loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
        """Next-token cross-entropy on the caption (GIT's own loss; padding ignored); with ``slots`` plus
        the pointer's cross-entropy at every pointer word (``pointer_labels``: slot index, -100 elsewhere)."""
        labels = batch["input_ids"].masked_fill(batch["attention_mask"] == 0, -100)
        self._set_frames(batch["pixel_values"].shape[1])
        enc = self.frame_encoder
        if batch.get("renaming"):  # the captions were rewritten: move the tags' probabilities alike
            enc.renaming = batch["renaming"]
        try:
            if self.config.slots:
                evidence = enc.video_evidence(batch["pixel_values"])
                h_text, h_slots = self._slot_forward(batch["input_ids"], batch["attention_mask"],
                                                     batch["pixel_values"], evidence)
                logits = self.base.output(h_text[:, :-1])
                lm = F.cross_entropy(logits.reshape(-1, logits.shape[-1]), labels[:, 1:].reshape(-1),
                                     ignore_index=-100)
                plabels = batch["pointer_labels"][:, 1:]
                if (plabels >= 0).any():
                    valid = self.slot_table(batch["pixel_values"], evidence=evidence)["valid"]
                    pl = self._pointer_logits(h_text[:, :-1], h_slots, valid)
                    ptr = F.cross_entropy(pl.reshape(-1, pl.shape[-1]), plabels.reshape(-1), ignore_index=-100)
                else:
                    ptr = lm * 0
                return lm + ptr, {"lm": float(lm.detach()), "pointer": float(ptr.detach())}
            out = self.git(input_ids=batch["input_ids"], attention_mask=batch["attention_mask"],
                           pixel_values=batch["pixel_values"], labels=labels)
        finally:
            if hasattr(enc, "renaming"):
                enc.renaming = None
        return out.loss, {}

    def forward(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
        return self.loss(batch)

    # -- inference
    @torch.no_grad()
    def decode_slots(self, pixel_values: torch.Tensor, max_new_tokens: int | None = None,
                     names: NameSet | None = None, frames: Sequence[Sequence[np.ndarray]] | None = None
                     ) -> list[SlotCaption]:
        """Greedy slot captions of a batch of GIT inputs: words (pointer words kept), the slot each pointer
        word points at, and the tower's name of every slot (``slots`` models only), among ``names``. With
        ``frames`` (per video its K key frames, (H, W, 3) uint8, as ``pixel_values`` holds them) each
        rotation sentence also gets the turn between the key frames of its transition
        (:func:`~pipelines.models.demo_clips.estimate_rotation`, read only where a sentence needs it), and when
        ``names`` allows plain colours of the model's palette only (:func:`pixel_palette`) every slot's colour is
        read from its transition's pixels (:func:`~pipelines.models.demo_clips.slot_colours`; the tower's tag
        where none is found)."""
        from pipelines.models.demo_clips import estimate_rotation, slot_colours

        tok = self.tokenizer
        b, k = pixel_values.shape[:2]
        was_training = self.training
        self.eval()
        self._set_frames(k)
        evidence = self.frame_encoder.video_evidence(pixel_values)   # once: every step reads the same frames
        table = self.slot_table(pixel_values, names, evidence)
        banned = self.banned_ids(names)
        budget = (sentence_budget(table["valid"], self.config.frames) if self.config.count_sentences == "keyframes"
                  else None)
        numbers = torch.tensor(sorted(i for w, i in tok.get_vocab().items() if _NUMBER.fullmatch(w)), dtype=torch.long)
        ids = torch.full((b, 1), _bos(tok), dtype=torch.long, device=pixel_values.device)
        done = torch.zeros(b, dtype=torch.bool)
        pointers = torch.full((b, 0), -1, dtype=torch.long)
        ptr_ids = torch.tensor(self.pointer_ids)
        cache, h_slots = None, None
        for _ in range(max_new_tokens or self.config.max_new_tokens):
            h_last, h_slots, cache = self._slot_step(ids, pixel_values, evidence, h_slots, cache)
            logits = self.base.output(h_last[:, -1])
            if banned.numel():
                logits[:, banned] = -math.inf
            over = None
            if budget is not None:   # one sentence per move: no end before the last; a new item after it ends the list
                said = torch.isin(ids, numbers).sum(1)
                logits[(budget >= 0) & (said < budget), _eos(tok)] = -math.inf
                over = (budget >= 0) & (said >= budget)
            nxt = logits.argmax(-1)
            if over is not None:
                nxt = torch.where(over & torch.isin(nxt, numbers), torch.full_like(nxt, _eos(tok)), nxt)
            slot = self._pointer_logits(h_last, h_slots, table["valid"])[:, 0].argmax(-1)
            nxt = nxt.masked_fill(done, tok.pad_token_id)
            pointers = torch.cat([pointers, torch.where(torch.isin(nxt, ptr_ids), slot, -1)[:, None]], 1)
            ids = torch.cat([ids, nxt[:, None]], 1)
            done |= nxt == _eos(tok)
            if bool(done.all()):
                break
        self.train(was_training)
        tex, shp = self.config.tags["texture"], self.config.tags["shape"]
        places, regions, angle_words = self.places, self.regions, self.angle_words   # once per call, not per caption
        palette = self.pixel_palette(names) if frames is not None else {}
        out = []
        for i in range(b):
            words, slots = [], []
            for t, p in zip(ids[i, 1:].tolist(), pointers[i].tolist(), strict=True):
                if t in (_eos(tok), tok.pad_token_id):
                    break
                words.append(tok.convert_ids_to_tokens(t))
                slots.append(p if p >= 0 else None)
            names = [(tex[int(a)], shp[int(c)], places[int(table["place"][i, j])] if places else "",
                      regions[int(table["region"][i, j])] if regions else "")
                     for j, (a, c) in enumerate(zip(table["texture"][i], table["shape"][i], strict=True))]
            if palette:   # plain colours: read from the pixels of each transition (moved object, its base)
                video = frames[i]
                for f in range(1, min(len(video), len(names) // 2)):
                    got = slot_colours(np.asarray(video[f - 1]), np.asarray(video[f]), palette)
                    for r, colour in enumerate((got.moved, got.base) if got is not None else ()):
                        if colour is not None:
                            names[2 * f + r] = (colour, *names[2 * f + r][1:])
            cap = SlotCaption(words, slots, names, angle_words=angle_words)
            if frames is not None:
                video = frames[i]
                cap.angles = [None] * len(video)
                for _, f in rotation_sentences(words, slots):
                    if 1 <= f < len(video) and cap.angles[f] is None:
                        est = estimate_rotation(np.asarray(video[f - 1]), np.asarray(video[f]))
                        cap.angles[f] = None if est is None else est.degrees
            out.append(cap)
        return out

    @torch.no_grad()
    def generate(self, pixel_values: torch.Tensor, max_new_tokens: int | None = None,
                 names: NameSet | None = None, frames: Sequence[Sequence[np.ndarray]] | None = None) -> list[str]:
        """Greedy captions (raw text) of a batch of GIT inputs (see :meth:`pixel_values`); with ``slots``
        the pointer words are replaced by the words of the tags of the slots they point at, the most
        probable of the names ``names`` allows (:func:`name_masks`; a model without slots ignores it), and
        with ``frames`` (the key frames themselves) the rotations' angles by the turns read from them
        (:meth:`decode_slots`)."""
        if self.config.slots:
            return [c.text() for c in self.decode_slots(pixel_values, max_new_tokens, names, frames)]
        tok = self.tokenizer
        b = pixel_values.shape[0]
        start = torch.full((b, 1), _bos(tok), dtype=torch.long,
                           device=pixel_values.device)
        was_training = self.training
        self.eval()
        self._set_frames(pixel_values.shape[1])
        banned = self.banned_ids(names).tolist()
        out = self.base.generate(pixel_values=pixel_values, input_ids=start, attention_mask=torch.ones_like(start),
                                 max_new_tokens=max_new_tokens or self.config.max_new_tokens, do_sample=False,
                                 num_beams=1, eos_token_id=_eos(tok), pad_token_id=tok.pad_token_id,
                                 bad_words_ids=[[t] for t in banned] or None)
        self.train(was_training)
        return tok.batch_decode(out[:, 1:], skip_special_tokens=True)

    @torch.no_grad()
    def caption(self, images: torch.Tensor, names: NameSet | None = None) -> list[list[str]]:
        """Sub-instructions of each video: images (B, K, 3, H, W) in [0, 1]; ``names``: see :func:`name_masks`.
        A slot model reads the rotations' angles from these frames (:meth:`decode_slots`)."""
        frames = None
        if self.config.slots:
            frames = list((images.detach().float().clamp(0, 1) * 255).round().to(torch.uint8)
                          .permute(0, 1, 3, 4, 2).cpu().numpy())
        return [parse_caption(t) for t in self.generate(self.pixel_values(images), names=names, frames=frames)]

    # -- persistence
    def base_state_dict(self) -> dict[str, torch.Tensor]:
        """Every non-LoRA weight under its original name (peft prefixes removed), shared tensors once."""
        return base_state_dict(self, "git")

    def save_pretrained(self, path: str | Path) -> Path:
        """config.json + tokenizer/ + model.safetensors (+ adapter/ when LoRA is applied)."""
        from safetensors.torch import save_file

        p = Path(path)
        p.mkdir(parents=True, exist_ok=True)
        meta: dict[str, Any] = {"captioner": self.config.to_dict(), "lora": hasattr(self.git, "peft_config"),
                                "image_tokens": self.image_tokens}
        if self.caches_features:
            meta["git_config"] = self.base.config.to_dict()
            meta["vision_config"] = self.frame_encoder.tower.config.to_dict()
        (p / CONFIG_FILE).write_text(json.dumps(meta, indent=1, default=str) + "\n")
        self.tokenizer.save_pretrained(str(p / TOKENIZER_DIR))
        save_file(self.base_state_dict(), str(p / WEIGHTS_FILE), metadata={"format": "pt"})
        if hasattr(self.git, "peft_config"):
            self.git.save_pretrained(str(p / ADAPTER_DIR))
        return p

    @classmethod
    def from_pretrained(cls, path: str | Path) -> Captioner:
        """Rebuild a saved captioner (base weights, then the adapter when there is one)."""
        from safetensors.torch import load_file
        from transformers import AutoTokenizer, GitConfig, GitForCausalLM

        from pipelines.models.vision import VisionConfig, VisionEncoder

        p = Path(path)
        if not (p / CONFIG_FILE).exists():
            raise FileNotFoundError(f"{p / CONFIG_FILE} does not exist: train the captioner first "
                                    f"(python -m pipelines.train_captioner)")
        meta = json.loads((p / CONFIG_FILE).read_text())
        config = CaptionerConfig.from_dict(meta["captioner"])
        tok = AutoTokenizer.from_pretrained(str(p / TOKENIZER_DIR))
        git = tower = None
        if "git_config" in meta:
            git = GitForCausalLM(GitConfig.from_dict(meta["git_config"]))
            tower = VisionEncoder(VisionConfig.from_dict(meta["vision_config"]))
        model = cls(config, tok, git=git, tower=tower)
        missing, unexpected = model.load_state_dict(load_file(str(p / WEIGHTS_FILE)), strict=False)
        tied = {"git.output.weight", "git.git.embeddings.word_embeddings.weight"}
        missing = [k for k in missing if not (k in tied and model.base.config.tie_word_embeddings)]
        if missing or unexpected:
            raise ValueError(f"{p / WEIGHTS_FILE} does not fit {p / CONFIG_FILE}: missing {missing[:5]}, "
                             f"unexpected {unexpected[:5]}")
        if (p / ADAPTER_DIR).exists():
            from peft import PeftModel

            model.git = PeftModel.from_pretrained(model.git, str(p / ADAPTER_DIR))
        model.eval()
        return model


# ------------------------------------------------------------------------------ LoRA
def base_state_dict(model: nn.Module, wrapped: str) -> dict[str, torch.Tensor]:
    """``model``'s weights without LoRA, under the names they have without the peft wrapper around
    ``model.<wrapped>`` (so they load into an un-wrapped model); tensors shared by several names once."""
    out: dict[str, torch.Tensor] = {}
    seen: set[int] = set()
    for k, v in model.state_dict().items():
        if "lora_" in k:
            continue
        name = k.replace(f"{wrapped}.base_model.model.", f"{wrapped}.").replace(".base_layer.", ".")
        if v.numel() and v.data_ptr() in seen:
            continue
        seen.add(v.data_ptr())
        out[name] = v.detach().contiguous()
    return out


def lora_wrap(module: nn.Module, r: int, alpha: int, dropout: float, target_modules: Sequence[str]):
    """``module`` wrapped by peft LoRA on ``target_modules`` (every parameter frozen first)."""
    from peft import LoraConfig, get_peft_model

    for prm in module.parameters():
        prm.requires_grad_(False)
    cfg = LoraConfig(r=r, lora_alpha=alpha, lora_dropout=dropout, target_modules=list(target_modules), bias="none")
    return get_peft_model(module, cfg)


def unfreeze(model: nn.Module, train_modules: Sequence[str], field_name: str, skip: Sequence[str] = ()) -> None:
    """Train the parameters whose names contain one of ``train_modules`` (LoRA's and ``skip``'s excepted)."""
    found = set()
    for name, prm in model.named_parameters():
        if "lora_" in name or any(x in name for x in skip):
            continue
        for t in train_modules:
            if t in name:
                prm.requires_grad_(True)
                found.add(t)
    missing = [t for t in train_modules if t not in found]
    if missing:
        raise ValueError(f"{field_name}: no parameter matches {missing}")


#: modules trained next to the LoRA weights: the image side between the frozen tower and the decoder
LORA_TRAIN_MODULES = ("image_encoder.reduce", "visual_projection", "img_temporal_embedding")
#: modules only a ``slots`` model has (dropped from ``train_modules`` of a model without slots)
SLOT_MODULES = ("image_encoder.role", "pointer", "sentence_align")


def apply_lora(model: Captioner, r: int = 8, alpha: int = 16, dropout: float = 0.05,
               target_modules: Sequence[str] = ("query", "value"),
               train_modules: Sequence[str] = LORA_TRAIN_MODULES) -> Captioner:
    """Wrap ``model.git`` with peft LoRA on the text decoder's ``target_modules``; freeze everything
    but the LoRA weights and the parameters whose names contain one of ``train_modules``.

    Only GIT's text layers (``git.encoder.layer.*.attention.self``) have ``query`` / ``value``
    modules (the tower's attention is fused, GIT's CLIP encoder calls them ``q_proj`` / ``v_proj``).
    """
    if hasattr(model.git, "peft_config"):
        raise ValueError("apply_lora: the captioner already has a LoRA adapter")
    for prm in model.parameters():
        prm.requires_grad_(False)
    model.git = lora_wrap(model.git, r, alpha, dropout, target_modules)
    unfreeze(model, train_modules, "captioner.lora.train_modules", skip=(".tower.",))
    return model


def trainable_names(model: nn.Module) -> list[str]:
    """Names of the parameters that would be trained."""
    return [n for n, p in model.named_parameters() if p.requires_grad]


# ------------------------------------------------------------------------------ the MultiReAct tool
def video_tensor(frames: np.ndarray | Sequence[np.ndarray]) -> torch.Tensor:
    """(K, H, W, 3) uint8 -> (K, 3, H, W) float in [0, 1]."""
    arr = np.stack(frames) if not isinstance(frames, np.ndarray) else frames
    return torch.from_numpy(np.ascontiguousarray(arr)).permute(0, 3, 1, 2).float().div_(255.0)


class VideoCaptioner:
    """``VideoCaptioner(model)(video) -> [sub-instruction, ...]`` for a (T, H, W, 3) uint8 video."""

    def __init__(self, model: Captioner):
        self.model = model.eval()

    def frames_of(self, video: np.ndarray) -> list[int]:
        """Which frames of ``video`` the model reads (key frames, see :func:`select_frames`)."""
        c = self.model.config
        return select_frames(keyframe_indices(np.asarray(video), **c.keyframes), c.frames, pad=c.pad_frames)

    def __call__(self, video: np.ndarray | Sequence[np.ndarray], names: NameSet | None = None) -> list[str]:
        v = np.asarray(video)
        if v.ndim != 4 or v.shape[-1] != 3:
            raise ValueError(f"video_captioning: expected frames (T, H, W, 3), got shape {v.shape}")
        if v.dtype != np.uint8:
            v = np.clip(v * (255.0 if v.max() <= 1.0 else 1.0), 0, 255).astype(np.uint8)
        images = video_tensor(v[self.frames_of(v)])[None]
        return self.model.caption(images, names)[0]


_TOOLS: dict[str, VideoCaptioner] = {}


def video_captioning(video: np.ndarray | Sequence[np.ndarray], model: str | Path | Captioner = "models/captioner",
                     names: NameSet | None = None) -> list[str]:
    """MultiReAct's ``video_captioning`` tool: the sub-instructions a demonstration video shows.

    ``model``: a trained :class:`Captioner` or its folder (loaded once, then cached). ``names``: the
    colour / shape names an object may be given (:func:`name_masks`; None: any the tower knows).
    """
    if isinstance(model, Captioner):
        return VideoCaptioner(model)(video, names)
    key = str(Path(model).resolve())
    if key not in _TOOLS:
        _TOOLS[key] = VideoCaptioner(Captioner.from_pretrained(model))
    return _TOOLS[key](video, names)
