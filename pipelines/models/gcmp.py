"""GCMP, RoboMP²'s goal-conditioned multimodal perceptor: image + referring expression -> boxes.

Architecture (as published, in miniature for the default profile):

    image -> vision tower (frozen) -> cell features (gh x gw)
          -> projector: merges ``merge`` x ``merge`` neighbouring cells (concatenated) and maps them
             into the language model's width (linear or MLP), plus learned 2-D position embeddings
    prompt "Given the image, please answer the coordinate of {query}" -> token embeddings
    T5 encoder over [projected cells ; prompt tokens] -> T5 decoder generates the answer.

Answer formats (``answer_format``):

- ``location`` (default): per box five tokens ``<cell_k> <dx_i> <dy_j> <w_m> <h_n>``: the cell
  of the box centre is chosen by pointing (its logit is the decoder state's dot product with
  that cell's encoder output, as in pointer networks / Kosmos-2-style location tokens), then
  the sub-cell offset and the size come from small token vocabularies; boxes follow left to right,
  then end-of-sequence. Logits are masked by slot (pointer-or-end, dx, dy, w, h) in training and
  decoding. Each image token also carries the word embeddings of the classes the pretrained tower
  predicts under it (texture, colour, shape names, weighted by probability: "object tags as
  anchor points", as in Oscar), so query words and image tokens meet in one embedding space from
  the first step. The offset and size logits add a readout of the pointed cell's tower features (a
  copy path, as in pointer-generator networks: the tower's dense box knowledge reaches the answer
  without a detour through the decoder). A per-cell auxiliary loss on the encoder output (is this
  cell inside a referent's box?) helps the model start reading the query early.
- ``text`` (the paper's published format): the coordinates spelled as text, ``[x1, y1, x2, y2]``
  per box joined by ``;``, with T5's own LM head.

Either way the model emits a token sequence and :func:`parse_answer` turns it into pixel boxes;
malformed sequences give fewer boxes or none, never an exception.

Training: :func:`apply_lora` wraps the language model with peft LoRA (r = 8 on the attention's
``q`` and ``v`` by default) and freezes everything else but the modules named in
``train_modules`` (the projector by default). Saving (:meth:`GCMP.save_pretrained`) writes
``config.json``, ``tokenizer/``, ``model.safetensors`` (every non-LoRA weight, with the original
parameter names) and ``adapter/`` (peft's ``save_pretrained``: the LoRA weights alone).

Example:
    >>> codec = BoxCodec(image_size=(128, 256), grid=(8, 16), offset_bins=16, size_bins=64,
    ...                  size_min=8.0, size_max=72.0)
    >>> text = codec.to_text([[10.0, 20.0, 30.0, 44.0], [100.0, 50.0, 120.0, 70.0]])
    >>> text
    '<cell_33> <dx_4> <dy_0> <w_12> <h_16> <cell_54> <dx_14> <dy_12> <w_12> <h_12>'
    >>> [[round(v) for v in b] for b in parse_answer(text, codec)]
    [[10, 20, 31, 45], [100, 50, 121, 71]]
    >>> parse_answer("<cell_9999> <dx_1> garbage", codec), parse_text_answer("[1, 2, 30, 40]; [5, x]", (128, 256))
    ([], [[1.0, 2.0, 30.0, 40.0]])
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

PROMPT = "Given the image, please answer the coordinate of {query}"
CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"
ADAPTER_DIR = "adapter"
TOKENIZER_DIR = "tokenizer"
SLOTS = ("pointer", "dx", "dy", "w", "h")
Box = list[float]


# ------------------------------------------------------------------------------ configuration
@dataclass
class GCMPConfig:
    """Everything needed to rebuild a GCMP (saved as config.json; one knob per field)."""

    image_size: tuple[int, int] = (128, 256)   # (H, W) of the images boxes refer to
    # vision tower
    vision_source: str = "models/vision"       # our VisionEncoder folder | "hf:<hub id or path>" | "scratch"
    vision: dict[str, Any] = field(default_factory=dict)  # VisionConfig fields when vision_source == "scratch"
    freeze_vision: bool = True                 # the tower is not trained (as published)
    save_vision: bool = True                   # include the tower's weights in model.safetensors
    hf_trust_remote_code: bool = False         # for hub towers that need it (EVA-CLIP)
    # projector
    merge: int = 2                             # merge x merge tower cells -> one LM token (2: 16x32 -> 8x16)
    projector: str = "mlp"                     # linear | mlp
    # language model
    lm_source: str = "config"                  # "config" (T5 built from `lm`) | hub id or local path (flan-t5)
    lm: dict[str, Any] = field(default_factory=lambda: {
        "d_model": 128, "d_kv": 32, "d_ff": 384, "num_layers": 3, "num_decoder_layers": 2, "num_heads": 4,
        "dropout_rate": 0.1, "feed_forward_proj": "gated-gelu"})
    init_embeddings: str = "minilm"            # minilm (PCA of all-MiniLM-L6-v2's word embeddings) | random
    tokenizer: str = "wordpiece"               # wordpiece | corpus | a tokenizer path / hub id
    prompt: str = PROMPT
    max_prompt_tokens: int = 48                # prompts are truncated to this many tokens
    # answers
    answer_format: str = "location"            # location | text
    offset_bins: int = 16                      # sub-cell offset bins per axis
    size_bins: int = 64                        # box width / height bins
    size_min: float = 8.0                      # px: smallest box side the bins cover
    size_max: float = 72.0                     # px: largest
    max_boxes: int = 6                         # at most this many boxes per answer
    aux_weight: float = 0.5                    # weight of the per-cell referent loss (location format)
    aux_pointer: bool = False                  # add the per-cell referent logit to every pointer slot's logits
    #   (the grounding the aux loss trains then votes in the pointer directly, as GLIP's alignment scores do)
    max_text_tokens: int = 64                  # generation limit for the text format
    box_readout: str = "features"              # offset / size readout from the pointed cell's tower "features"
    #   or from the tower's dense "box_head" predictions (needs our tower)
    tag_heads: tuple[str, ...] = ("texture", "colour", "shape")  # tower heads whose predicted class names
    #   are added to each image token as word embeddings (Oscar-style anchors); () = off; needs our tower

    def __post_init__(self) -> None:
        self.image_size = tuple(int(v) for v in self.image_size)  # type: ignore[assignment]
        self.tag_heads = tuple(self.tag_heads)
        if self.answer_format not in ("location", "text"):
            raise ValueError(f"gcmp.answer_format must be 'location' or 'text', got {self.answer_format!r}")
        if self.projector not in ("linear", "mlp"):
            raise ValueError(f"gcmp.projector must be 'linear' or 'mlp', got {self.projector!r}")
        if self.merge < 1:
            raise ValueError(f"gcmp.merge must be >= 1, got {self.merge}")
        if not 0 < self.size_min < self.size_max:
            raise ValueError(f"gcmp: need 0 < size_min < size_max, got {self.size_min}, {self.size_max}")
        if self.offset_bins < 1 or self.size_bins < 2 or self.max_boxes < 1:
            raise ValueError("gcmp: offset_bins >= 1, size_bins >= 2 and max_boxes >= 1 are required")
        if self.box_readout not in ("features", "box_head"):
            raise ValueError(f"gcmp.box_readout must be 'features' or 'box_head', got {self.box_readout!r}")
        if self.init_embeddings not in ("minilm", "random"):
            raise ValueError(f"gcmp.init_embeddings must be 'minilm' or 'random', got {self.init_embeddings!r}")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["image_size"] = list(d["image_size"])
        d["tag_heads"] = list(d["tag_heads"])
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> GCMPConfig:
        valid = set(cls.__dataclass_fields__)
        bad = sorted(set(d) - valid)
        if bad:
            raise ValueError(f"gcmp config: unknown keys {bad}; valid: {sorted(valid)}")
        return cls(**d)


# ------------------------------------------------------------------------------ answers <-> boxes
@dataclass(frozen=True)
class BoxCodec:
    """Boxes <-> (cell, dx, dy, w, h) bins over a ``grid`` of cells covering the image."""

    image_size: tuple[int, int]   # (H, W)
    grid: tuple[int, int]         # (rows, cols)
    offset_bins: int
    size_bins: int
    size_min: float
    size_max: float

    @property
    def cells(self) -> int:
        return self.grid[0] * self.grid[1]

    @property
    def cell_size(self) -> tuple[float, float]:
        """(height, width) of one cell in pixels."""
        return self.image_size[0] / self.grid[0], self.image_size[1] / self.grid[1]

    def _size_bin(self, s: float) -> int:
        t = (s - self.size_min) / (self.size_max - self.size_min)
        return int(np.clip(round(t * (self.size_bins - 1)), 0, self.size_bins - 1))

    def _size(self, b: int) -> float:
        return self.size_min + b * (self.size_max - self.size_min) / (self.size_bins - 1)

    def encode(self, box: Sequence[float]) -> tuple[int, int, int, int, int]:
        x1, y1, x2, y2 = (float(v) for v in box)
        ch, cw = self.cell_size
        cx = float(np.clip((x1 + x2) / 2, 0, self.image_size[1] - 1e-3))
        cy = float(np.clip((y1 + y2) / 2, 0, self.image_size[0] - 1e-3))
        r, c = int(cy // ch), int(cx // cw)
        dx = int(np.clip((cx - c * cw) / cw * self.offset_bins, 0, self.offset_bins - 1))
        dy = int(np.clip((cy - r * ch) / ch * self.offset_bins, 0, self.offset_bins - 1))
        return r * self.grid[1] + c, dx, dy, self._size_bin(x2 - x1), self._size_bin(y2 - y1)

    def decode(self, cell: int, dx: int, dy: int, w: int, h: int) -> Box:
        ch, cw = self.cell_size
        r, c = divmod(int(cell), self.grid[1])
        cx = c * cw + (dx + 0.5) / self.offset_bins * cw
        cy = r * ch + (dy + 0.5) / self.offset_bins * ch
        bw, bh = self._size(w), self._size(h)
        H, W = self.image_size
        return [float(np.clip(cx - bw / 2, 0, W)), float(np.clip(cy - bh / 2, 0, H)),
                float(np.clip(cx + bw / 2, 0, W)), float(np.clip(cy + bh / 2, 0, H))]

    def to_text(self, boxes: Sequence[Sequence[float]]) -> str:
        """The location-token answer for ``boxes`` (what the model is trained to emit)."""
        return " ".join("<cell_{}> <dx_{}> <dy_{}> <w_{}> <h_{}>".format(*self.encode(b)) for b in boxes)


_LOC = re.compile(r"<cell_(\d+)>\s*<dx_(\d+)>\s*<dy_(\d+)>\s*<w_(\d+)>\s*<h_(\d+)>")
_NUM = r"\s*(-?\d+(?:\.\d+)?)\s*"
_TXT = re.compile(r"\[" + ",".join([_NUM] * 4) + r"\]")


def parse_answer(text: Any, codec: BoxCodec) -> list[Box]:
    """Boxes of a location-token answer; malformed or out-of-range groups are skipped (never raises)."""
    try:
        out = []
        for m in _LOC.finditer(str(text)):
            cell, dx, dy, w, h = (int(g) for g in m.groups())
            if cell < codec.cells and dx < codec.offset_bins and dy < codec.offset_bins \
                    and w < codec.size_bins and h < codec.size_bins:
                out.append(codec.decode(cell, dx, dy, w, h))
        return out
    except Exception:  # noqa: BLE001 - parsing must never crash the perceptor
        return []


def parse_text_answer(text: Any, image_size: tuple[int, int]) -> list[Box]:
    """Boxes of a text answer ``[x1, y1, x2, y2]; ...`` clipped to the image; invalid ones skipped."""
    try:
        H, W = image_size
        out = []
        for m in _TXT.finditer(str(text)):
            x1, y1, x2, y2 = (float(g) for g in m.groups())
            if not all(math.isfinite(v) for v in (x1, y1, x2, y2)):
                continue
            x1, x2 = sorted((min(max(x1, 0.0), W), min(max(x2, 0.0), W)))
            y1, y2 = sorted((min(max(y1, 0.0), H), min(max(y2, 0.0), H)))
            if x2 - x1 >= 1 and y2 - y1 >= 1:
                out.append([x1, y1, x2, y2])
        return out
    except Exception:  # noqa: BLE001
        return []


def boxes_to_text(boxes: Sequence[Sequence[float]]) -> str:
    """The text-format answer for ``boxes`` (integers, as the published model writes them)."""
    return " ; ".join("[{}, {}, {}, {}]".format(*(int(round(float(v))) for v in b)) for b in boxes)


# ------------------------------------------------------------------------------ vision towers
class HFVisionTower(nn.Module):
    """A published vision tower (CLIP / EVA-CLIP / SigLIP ...) by hub id or local path.

    Outputs its patch features (CLS dropped) as a square grid; images are resized to the
    tower's input size and normalised with its processor's mean / std.
    """

    def __init__(self, name_or_path: str, trust_remote_code: bool = False):
        super().__init__()
        from transformers import AutoConfig, AutoModel

        cfg = AutoConfig.from_pretrained(name_or_path, trust_remote_code=trust_remote_code)
        model = AutoModel.from_pretrained(name_or_path, trust_remote_code=trust_remote_code)
        self.model = getattr(model, "vision_model", model)
        vcfg = getattr(cfg, "vision_config", cfg)
        self.size = int(vcfg.image_size)
        self.patch = int(vcfg.patch_size)
        self._dim = int(vcfg.hidden_size)
        mean, std = [0.48145466, 0.4578275, 0.40821073], [0.26862954, 0.26130258, 0.27577711]
        try:
            from transformers import AutoImageProcessor

            proc = AutoImageProcessor.from_pretrained(name_or_path, trust_remote_code=trust_remote_code)
            mean, std = list(proc.image_mean), list(proc.image_std)
        except Exception:  # noqa: BLE001 - no processor config: CLIP's statistics
            pass
        self.register_buffer("mean", torch.tensor(mean).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(std).view(1, 3, 1, 1), persistent=False)

    @property
    def grid(self) -> tuple[int, int]:
        n = self.size // self.patch
        return n, n

    @property
    def dim(self) -> int:
        return self._dim

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        x = F.interpolate(images, size=(self.size, self.size), mode="bicubic", align_corners=False)
        h = self.model(pixel_values=(x - self.mean) / self.std).last_hidden_state
        n = self.grid[0] * self.grid[1]
        return h[:, -n:]


def build_vision(config: GCMPConfig, root: Path | None = None) -> nn.Module:
    """The tower named by ``config.vision_source`` (paths relative to ``root``)."""
    from pipelines.models.vision import VisionConfig, VisionEncoder

    src = config.vision_source
    if src == "scratch":
        return VisionEncoder(VisionConfig.from_dict({**config.vision, "image_size": config.image_size}))
    if src.startswith("hf:"):
        return HFVisionTower(src[3:], config.hf_trust_remote_code)
    p = Path(src)
    if root is not None and not p.is_absolute():
        p = root / p
    return VisionEncoder.from_pretrained(p)


# ------------------------------------------------------------------------------ the model
class Projector(nn.Module):
    """Merged tower cells -> LM width, plus learned row / column position embeddings."""

    def __init__(self, dim_in: int, dim_out: int, grid: tuple[int, int], kind: str):
        super().__init__()
        self.net = (nn.Linear(dim_in, dim_out) if kind == "linear" else
                    nn.Sequential(nn.LayerNorm(dim_in), nn.Linear(dim_in, dim_out), nn.GELU(),
                                  nn.Linear(dim_out, dim_out)))
        self.row = nn.Parameter(torch.randn(grid[0], dim_out) * 0.02)
        self.col = nn.Parameter(torch.randn(grid[1], dim_out) * 0.02)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        pos = (self.row[:, None] + self.col[None]).reshape(1, -1, self.row.shape[-1])
        return self.net(x) + pos


@dataclass
class Prediction:
    """One answer: the generated text, its boxes (parsed from the text) and a score per box."""

    text: str
    boxes: list[Box]
    scores: list[float]


class GCMP(nn.Module):
    """Vision tower + projector + T5 encoder-decoder (see the module docstring)."""

    def __init__(self, config: GCMPConfig, tokenizer, vision: nn.Module | None = None, root: Path | None = None,
                 lm: nn.Module | None = None):
        super().__init__()
        from transformers import T5Config, T5ForConditionalGeneration

        from pipelines.models.tokenizer import location_tokens

        self.config = c = config
        self.tokenizer = tokenizer
        self.vision = vision if vision is not None else build_vision(c, root)
        gh, gw = self.vision.grid
        if gh % c.merge or gw % c.merge:
            raise ValueError(f"gcmp.merge {c.merge} must divide the tower's grid {gh}x{gw}")
        self.grid = (gh // c.merge, gw // c.merge)
        self.codec = BoxCodec(c.image_size, self.grid, c.offset_bins, c.size_bins, c.size_min, c.size_max)
        missing = [t for t in location_tokens(self.grid, c.offset_bins, c.size_bins)
                   if tokenizer.convert_tokens_to_ids(t) in (None, tokenizer.unk_token_id)]
        if c.answer_format == "location" and missing:
            raise ValueError(f"the tokenizer lacks {len(missing)} location tokens (e.g. {missing[0]}); build it with "
                             f"location_tokens({self.grid}, {c.offset_bins}, {c.size_bins})")
        if lm is None:
            if c.lm_source == "config":
                t5 = T5Config(vocab_size=len(tokenizer), pad_token_id=tokenizer.pad_token_id,
                              eos_token_id=tokenizer.eos_token_id, decoder_start_token_id=tokenizer.pad_token_id,
                              tie_word_embeddings=True, **c.lm)
                lm = T5ForConditionalGeneration(t5)
                if c.init_embeddings == "minilm" and c.tokenizer == "wordpiece":
                    from pipelines.models.tokenizer import minilm_word_embeddings

                    with torch.no_grad():
                        lm.shared.weight.copy_(minilm_word_embeddings(t5.d_model, len(tokenizer)))
            else:
                lm = T5ForConditionalGeneration.from_pretrained(c.lm_source)
                if lm.get_input_embeddings().weight.shape[0] < len(tokenizer):
                    lm.resize_token_embeddings(len(tokenizer))
        self.lm = lm
        d = self.d_model
        self.projector = Projector(self.vision.dim * c.merge ** 2, d, self.grid, c.projector)
        self._init_tags()
        self.pointer_q = nn.Linear(d, d, bias=False)
        self.pointer_k = nn.Linear(d, d, bias=False)
        self.aux = nn.Linear(d, 1)
        # offset / size logits read from the pointed cell (a copy path beside the LM head): from the tower's
        # dense box predictions for its sub-cells when the tower has them (few numbers: generalises), else from
        # its features
        has_box = getattr(self.vision, "box", None) is not None and bool(self.tag_heads)
        self.box_source = "box_head" if c.box_readout == "box_head" and has_box else "features"
        dm = 5 * c.merge ** 2 if self.box_source == "box_head" else self.vision.dim * c.merge ** 2
        self.box_readout = nn.Sequential(nn.LayerNorm(dm), nn.Linear(dm, d), nn.GELU(),
                                         nn.Linear(d, 2 * c.offset_bins + 2 * c.size_bins))
        # answer vocabulary (location format): [eos, cell_0.., dx_0.., dy_0.., w_0.., h_0..]
        n, ob, sb = self.codec.cells, c.offset_bins, c.size_bins
        names = location_tokens(self.grid, ob, sb) if c.answer_format == "location" else []
        ids = [tokenizer.eos_token_id] + [tokenizer.convert_tokens_to_ids(t) for t in names]
        self.register_buffer("answer_ids", torch.tensor(ids, dtype=torch.long), persistent=False)
        self.n_cells, self.n_other = n, 2 * ob + 2 * sb
        starts = {"pointer": 1, "dx": 1 + n, "dy": 1 + n + ob, "w": 1 + n + 2 * ob, "h": 1 + n + 2 * ob + sb}
        sizes = {"pointer": n, "dx": ob, "dy": ob, "w": sb, "h": sb}
        self.slot_start = starts
        a = 1 + n + self.n_other
        length = 5 * c.max_boxes + 1
        mask = torch.zeros(length, a, dtype=torch.bool)
        for p in range(length):
            if p >= 5 * c.max_boxes:
                mask[p, 0] = True
                continue
            s = SLOTS[p % 5]
            mask[p, starts[s]:starts[s] + sizes[s]] = True
            if s == "pointer":
                mask[p, 0] = True
        if c.answer_format == "location":
            mask[0, 0] = False  # at least one box: every reference names something
        self.register_buffer("slot_mask", mask, persistent=False)
        if c.freeze_vision:
            for p in self.vision.parameters():
                p.requires_grad_(False)

    def _init_tags(self) -> None:
        """Token ids of the tower's class names for the tag anchors (none when the tower has no dense heads)."""
        classes = getattr(getattr(self.vision, "config", None), "classes", None) or {}
        heads = [h for h in self.config.tag_heads if h in classes and hasattr(self.vision, "dense")]
        if self.config.tag_heads and not heads:
            heads = []  # a published tower: no dense heads, no anchors
        self.tag_heads = heads
        rows: list[list[int]] = []
        for h in heads:
            for name in classes[h][1:]:  # class 0 is background: no words
                ids = self.tokenizer(name.replace("_", " "), add_special_tokens=False)["input_ids"]
                rows.append(list(ids) or [self.tokenizer.unk_token_id])
        width = max((len(r) for r in rows), default=1)
        ids = torch.tensor([r + [0] * (width - len(r)) for r in rows] or [[0]], dtype=torch.long)
        mask = torch.tensor([[1.0] * len(r) + [0.0] * (width - len(r)) for r in rows] or [[0.0]])
        self.register_buffer("tag_ids", ids, persistent=False)
        self.register_buffer("tag_mask", mask, persistent=False)
        self.tag_gate = nn.Parameter(torch.tensor(1.0)) if heads else None

    def tower_boxes(self, cells: torch.Tensor) -> torch.Tensor:
        """(B, cells, 5): the tower's box prediction under each cell (centre offset, log size) and P(object)."""
        with torch.no_grad():
            logits = self.vision.dense_logits(cells)
            fg = 1 - logits[self.tag_heads[0]].softmax(-1)[..., :1]
            return torch.cat([logits["box"] * fg, fg], -1)

    def tag_embeddings(self, cells: torch.Tensor) -> torch.Tensor | None:
        """(B, N, d): per image token, the expected word embedding of the tower's predicted classes."""
        if not self.tag_heads:
            return None
        with torch.no_grad():
            logits = self.vision.dense_logits(cells)
            probs = torch.cat([logits[h].softmax(-1)[..., 1:] for h in self.tag_heads], -1)  # (B, cells, tags)
        words = self.t5.shared(self.tag_ids)                                               # (tags, L, d)
        names = (words * self.tag_mask[..., None]).sum(1) / self.tag_mask.sum(1, keepdim=True).clamp_min(1)
        tags = probs @ names                                                               # (B, cells, d)
        m = self.config.merge
        b, _, dd = tags.shape
        gh, gw = self.vision.grid
        tags = tags.reshape(b, gh // m, m, gw // m, m, dd).mean((2, 4)).reshape(b, -1, dd)
        return self.tag_gate * tags

    @property
    def d_model(self) -> int:
        return int(self.lm.config.d_model)

    @property
    def t5(self):
        """The underlying T5 (through a peft wrapper when LoRA is applied)."""
        lm = self.lm
        return lm.get_base_model() if hasattr(lm, "get_base_model") else lm

    # -- inputs
    def tokenize(self, queries: Sequence[str]) -> dict[str, torch.Tensor]:
        prompts = [self.config.prompt.format(query=q) for q in queries]
        enc = self.tokenizer(prompts, padding=True, truncation=True, max_length=self.config.max_prompt_tokens,
                             return_tensors="pt")
        return {"input_ids": enc["input_ids"], "attention_mask": enc["attention_mask"]}

    @property
    def device(self) -> torch.device:
        return self.answer_ids.device

    def encode_image(self, images: torch.Tensor) -> torch.Tensor:
        """Tower cell features (B, gh * gw, dim) of images (B, 3, H, W) in [0, 1]."""
        images = images.to(self.device)
        if self.config.freeze_vision:
            self.vision.eval()
            with torch.no_grad():
                return self.vision(images)
        return self.vision(images)

    def merge_cells(self, cells: torch.Tensor) -> torch.Tensor:
        """Tower cells (B, gh * gw, dim) -> (B, N, merge * merge * dim): neighbours concatenated."""
        m = self.config.merge
        b, _, dv = cells.shape
        gh, gw = self.vision.grid
        return cells.reshape(b, gh // m, m, gw // m, m, dv).permute(0, 1, 3, 2, 4, 5).reshape(b, -1, m * m * dv)

    def project(self, cells: torch.Tensor) -> torch.Tensor:
        """Tower cells (B, gh * gw, dim) -> LM tokens (B, N, d), merging ``merge`` x ``merge`` cells."""
        return self.projector(self.merge_cells(cells))

    def encode(self, cells: torch.Tensor, input_ids: torch.Tensor, attention_mask: torch.Tensor):
        """T5 encoder over [projected cells ; prompt]: (hidden (B, N + T, d), mask (B, N + T), box-readout
        inputs per image token (B, N, .))."""
        raw = self.merge_cells(cells)
        vis = self.projector(raw)
        tags = self.tag_embeddings(cells)
        if tags is not None:
            vis = vis + tags
        if self.box_source == "box_head":
            raw = self.merge_cells(self.tower_boxes(cells))
        txt = self.t5.shared(input_ids)
        x = torch.cat([vis, txt], 1)
        mask = torch.cat([torch.ones(vis.shape[:2], dtype=attention_mask.dtype, device=x.device), attention_mask], 1)
        h = self.lm.encoder(inputs_embeds=x, attention_mask=mask).last_hidden_state
        return h, mask, raw

    # -- location-format heads
    def answer_logits(self, dec: torch.Tensor, enc_cells: torch.Tensor, pointed: torch.Tensor | None = None
                      ) -> torch.Tensor:
        """(B, L, d) decoder states -> (B, L, A) logits over [eos, cells, dx, dy, w, h].

        ``pointed`` (B, L, merged dim): the merged tower features of the cell pointed at last, whose
        box readout is added to the offset / size logits.
        """
        d = self.d_model
        emb = self.t5.shared.weight[self.answer_ids]                          # (A, d)
        other = (dec * d ** -0.5) @ emb[[0, *range(1 + self.n_cells, emb.shape[0])]].T   # (B, L, 1 + n_other)
        ptr = self.pointer_q(dec) @ self.pointer_k(enc_cells).transpose(1, 2) / math.sqrt(d)  # (B, L, N)
        if self.config.aux_pointer:
            ptr = ptr + self.aux(enc_cells).transpose(1, 2)                           # (B, 1, N): every slot
        box = other[..., 1:]
        if pointed is not None:
            box = box + self.box_readout(pointed)
        return torch.cat([other[..., :1], ptr, box], -1)

    def pointed_features(self, answer: torch.Tensor, raw: torch.Tensor) -> torch.Tensor:
        """(B, L) answer indices -> (B, L, merged dim): for each position, the last pointed cell's features."""
        b, length = answer.shape
        a = answer.clamp_min(0)
        is_cell = (a >= 1) & (a <= self.n_cells)
        pos = torch.arange(length, device=a.device).expand(b, -1)
        last = torch.where(is_cell, pos, torch.full_like(pos, -1)).cummax(1).values  # last pointer position so far
        cell = torch.gather(a, 1, last.clamp_min(0)) - 1
        cell = torch.where(last >= 0, cell, torch.zeros_like(cell)).clamp(0, self.n_cells - 1)
        return torch.gather(raw, 1, cell[..., None].expand(-1, -1, raw.shape[-1]))

    def decoder_embeds(self, answer: torch.Tensor, enc_cells: torch.Tensor) -> torch.Tensor:
        """Embeddings of answer indices (B, L) (padding -100 -> eos); a cell token also carries its cell's feature."""
        a = answer.clamp_min(0)
        emb = self.t5.shared(self.answer_ids[a])
        is_cell = (a >= 1) & (a <= self.n_cells)
        idx = (a - 1).clamp(0, self.n_cells - 1)
        cell_feat = torch.gather(enc_cells, 1, idx[..., None].expand(-1, -1, enc_cells.shape[-1]))
        return emb + cell_feat * is_cell[..., None]

    def _decoder(self, dec_in: torch.Tensor, enc: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        return self.lm.decoder(inputs_embeds=dec_in, encoder_hidden_states=enc,
                               encoder_attention_mask=mask).last_hidden_state

    def _start(self, b: int) -> torch.Tensor:
        cfg = self.t5.config
        sid = getattr(cfg, "decoder_start_token_id", None)
        sid = sid if sid is not None else getattr(cfg, "pad_token_id", None)
        sid = sid if sid is not None else self.tokenizer.pad_token_id
        start = torch.full((b, 1), int(sid), dtype=torch.long, device=self.answer_ids.device)
        return self.t5.shared(start)

    # -- training
    def answer_targets(self, boxes: Sequence[Sequence[Sequence[float]]]) -> torch.Tensor:
        """(B, L) answer indices of box lists (-100 padding): five per box then eos."""
        seqs = []
        st = self.slot_start
        for bx in boxes:
            s: list[int] = []
            for b in list(bx)[: self.config.max_boxes]:
                cell, dx, dy, w, h = self.codec.encode(b)
                s += [st["pointer"] + cell, st["dx"] + dx, st["dy"] + dy, st["w"] + w, st["h"] + h]
            seqs.append(s + [0])
        length = max(len(s) for s in seqs)
        return torch.tensor([s + [-100] * (length - len(s)) for s in seqs], dtype=torch.long)

    def aux_targets(self, boxes: Sequence[Sequence[Sequence[float]]]) -> torch.Tensor:
        """(B, N) 1 where the cell centre lies inside a referent's box."""
        ch, cw = self.codec.cell_size
        gh, gw = self.grid
        cy = (torch.arange(gh, dtype=torch.float32)[:, None] + 0.5).expand(gh, gw).reshape(-1) * ch
        cx = (torch.arange(gw, dtype=torch.float32)[None, :] + 0.5).expand(gh, gw).reshape(-1) * cw
        out = torch.zeros(len(boxes), gh * gw, device=self.device)
        cx, cy = cx.to(self.device), cy.to(self.device)
        for i, bx in enumerate(boxes):
            for x1, y1, x2, y2 in bx:
                out[i] = torch.maximum(out[i], ((cx >= x1) & (cx <= x2) & (cy >= y1) & (cy <= y2)).float())
        return out

    def loss(self, batch: dict[str, Any]) -> tuple[torch.Tensor, dict[str, float]]:
        """Training loss of a batch {"images" or "cells", "input_ids", "attention_mask", "boxes"}."""
        cells = batch["cells"] if "cells" in batch else self.encode_image(batch["images"])
        enc, mask, raw = self.encode(cells, batch["input_ids"], batch["attention_mask"])
        n = self.n_cells
        if self.config.answer_format == "text":
            labels = self.text_labels(batch["boxes"]).to(enc.device)
            from transformers.modeling_outputs import BaseModelOutput

            out = self.lm(encoder_outputs=BaseModelOutput(last_hidden_state=enc), attention_mask=mask, labels=labels)
            return out.loss, {"loss_answer": float(out.loss.detach())}
        tgt = batch.get("targets")
        tgt = self.answer_targets(batch["boxes"]).to(enc.device) if tgt is None else tgt
        enc_cells = enc[:, :n]
        dec_in = torch.cat([self._start(len(tgt)), self.decoder_embeds(tgt[:, :-1], enc_cells)], 1)
        # position p predicts token p; its box readout uses the cell pointed at among tokens < p
        prev = torch.cat([torch.full_like(tgt[:, :1], -100), tgt[:, :-1]], 1)
        logits = self.answer_logits(self._decoder(dec_in, enc, mask), enc_cells, self.pointed_features(prev, raw))
        logits = logits.masked_fill(~self.slot_mask[: logits.shape[1]][None], -1e4)
        loss_ans = F.cross_entropy(logits.reshape(-1, logits.shape[-1]), tgt.reshape(-1), ignore_index=-100)
        total, logs = loss_ans, {"loss_answer": float(loss_ans.detach())}
        if self.config.aux_weight > 0:
            aux_t = batch.get("aux")
            aux_t = self.aux_targets(batch["boxes"]).to(enc.device) if aux_t is None else aux_t
            loss_aux = F.binary_cross_entropy_with_logits(self.aux(enc_cells).squeeze(-1), aux_t)
            total = total + self.config.aux_weight * loss_aux
            logs["loss_aux"] = float(loss_aux.detach())
        return total, logs

    def forward(self, batch: dict[str, Any]) -> tuple[torch.Tensor, dict[str, float]]:
        return self.loss(batch)

    def text_labels(self, boxes: Sequence[Sequence[Sequence[float]]]) -> torch.Tensor:
        texts = [boxes_to_text(list(b)[: self.config.max_boxes]) for b in boxes]
        enc = self.tokenizer(texts, padding=True, truncation=True, max_length=self.config.max_text_tokens,
                             return_tensors="pt")
        labels = enc["input_ids"].clone()
        labels[enc["attention_mask"] == 0] = -100
        return labels

    # -- inference
    @torch.no_grad()
    def generate(self, cells: torch.Tensor, input_ids: torch.Tensor, attention_mask: torch.Tensor) -> list[Prediction]:
        """Greedy, slot-masked answers for a batch (cells from :meth:`encode_image`)."""
        enc, mask, raw = self.encode(cells, input_ids, attention_mask)
        if self.config.answer_format == "text":
            return self._generate_text(enc, mask)
        b, n = enc.shape[0], self.n_cells
        enc_cells = enc[:, :n]
        dec_in = self._start(b)
        seq = torch.zeros(b, 0, dtype=torch.long, device=enc.device)
        probs = torch.zeros(b, 0, device=enc.device)
        done = torch.zeros(b, dtype=torch.bool, device=enc.device)
        used = torch.zeros(b, n, dtype=torch.bool, device=enc.device)
        pointed = raw[:, :1]
        for p in range(self.slot_mask.shape[0]):
            logits = self.answer_logits(self._decoder(dec_in, enc, mask)[:, -1:], enc_cells, pointed)[:, 0]
            allowed = self.slot_mask[p][None].expand(b, -1).clone()
            if p % 5 == 0:
                allowed[:, 1:1 + n] &= ~used  # never the same cell twice
            logits = logits.masked_fill(~allowed, -1e4)
            pr = logits.softmax(-1)
            nxt = pr.argmax(-1)
            nxt = torch.where(done, torch.zeros_like(nxt), nxt)
            seq = torch.cat([seq, nxt[:, None]], 1)
            probs = torch.cat([probs, pr.gather(1, nxt[:, None])], 1)
            if p % 5 == 0:
                is_cell = (nxt >= 1) & (nxt <= n)
                used[is_cell, (nxt[is_cell] - 1)] = True
                done |= nxt == 0
                cell = (nxt - 1).clamp(0, n - 1)
                pointed = torch.gather(raw, 1, cell[:, None, None].expand(-1, 1, raw.shape[-1]))
            if bool(done.all()):
                break
            dec_in = torch.cat([dec_in, self.decoder_embeds(nxt[:, None], enc_cells)], 1)
        out = []
        for i in range(b):
            toks, scores = [], []
            for k, a in enumerate(seq[i].tolist()):
                if a == 0:
                    break
                toks.append(self.tokenizer.convert_ids_to_tokens(int(self.answer_ids[a])))
                if k % 5 == 0:
                    scores.append(float(probs[i, k]))
            text = " ".join(toks)
            boxes = parse_answer(text, self.codec)
            out.append(Prediction(text, boxes, scores[: len(boxes)] + [0.0] * (len(boxes) - len(scores))))
        return out

    def _generate_text(self, enc: torch.Tensor, mask: torch.Tensor) -> list[Prediction]:
        from transformers.modeling_outputs import BaseModelOutput

        gen = self.lm.generate(encoder_outputs=BaseModelOutput(last_hidden_state=enc), attention_mask=mask,
                               max_new_tokens=self.config.max_text_tokens, do_sample=False, num_beams=1,
                               output_scores=True, return_dict_in_generate=True)
        trans = self.t5.compute_transition_scores(gen.sequences, gen.scores, normalize_logits=True)
        out = []
        for i, s in enumerate(gen.sequences):
            text = self.tokenizer.decode(s, skip_special_tokens=True)
            boxes = parse_text_answer(text, self.config.image_size)
            score = float(trans[i][torch.isfinite(trans[i])].mean().exp()) if len(trans[i]) else 0.0
            out.append(Prediction(text, boxes, [score] * len(boxes)))
        return out

    @torch.no_grad()
    def predict(self, images: torch.Tensor | None, queries: Sequence[str], cells: torch.Tensor | None = None
                ) -> list[Prediction]:
        """Answers for queries over images (B, 3, H, W) in [0, 1] (or precomputed tower ``cells``)."""
        self.eval()
        cells = self.encode_image(images) if cells is None else cells.to(self.device)
        tok = self.tokenize(queries)
        return self.generate(cells, tok["input_ids"].to(self.device), tok["attention_mask"].to(self.device))

    # -- persistence
    def base_state_dict(self) -> dict[str, torch.Tensor]:
        """Every non-LoRA weight under its original name (peft prefixes removed); tied copies once."""
        out: dict[str, torch.Tensor] = {}
        seen: set[int] = set()
        for k, v in self.state_dict().items():
            if "lora_" in k:
                continue
            if not self.config.save_vision and k.startswith("vision."):
                continue
            name = k.replace("lm.base_model.model.", "lm.").replace(".base_layer.", ".")
            ptr = v.data_ptr()
            if ptr in seen and v.numel():
                continue
            seen.add(ptr)
            out[name] = v.detach().contiguous()
        return out

    def save_pretrained(self, path: str | Path) -> Path:
        """config.json + tokenizer/ + model.safetensors (+ adapter/ when LoRA is applied)."""
        from safetensors.torch import save_file

        p = Path(path)
        p.mkdir(parents=True, exist_ok=True)
        meta = {"gcmp": self.config.to_dict(), "grid": list(self.grid),
                "lora": hasattr(self.lm, "peft_config")}
        if hasattr(self.vision, "config") and hasattr(self.vision.config, "to_dict"):
            meta["vision_config"] = self.vision.config.to_dict()
        if self.config.lm_source == "config":
            meta["t5_config"] = self.t5.config.to_dict()
        (p / CONFIG_FILE).write_text(json.dumps(meta, indent=1, default=str) + "\n")
        self.tokenizer.save_pretrained(str(p / TOKENIZER_DIR))
        save_file(self.base_state_dict(), str(p / WEIGHTS_FILE), metadata={"format": "pt"})
        if hasattr(self.lm, "peft_config"):
            self.lm.save_pretrained(str(p / ADAPTER_DIR))
        return p

    @classmethod
    def from_pretrained(cls, path: str | Path, root: Path | None = None) -> GCMP:
        """Rebuild a saved model (base weights, then the adapter when there is one)."""
        from safetensors.torch import load_file
        from transformers import AutoTokenizer, T5Config, T5ForConditionalGeneration

        from pipelines.models.vision import VisionConfig, VisionEncoder

        p = Path(path)
        if not (p / CONFIG_FILE).exists():
            raise FileNotFoundError(f"{p / CONFIG_FILE} does not exist: train GCMP first "
                                    f"(python -m pipelines.train_gcmp)")
        meta = json.loads((p / CONFIG_FILE).read_text())
        config = GCMPConfig.from_dict(meta["gcmp"])
        tok = AutoTokenizer.from_pretrained(str(p / TOKENIZER_DIR))
        vision = None
        if config.save_vision and "vision_config" in meta:
            vision = VisionEncoder(VisionConfig.from_dict(meta["vision_config"]))
        lm = None
        if "t5_config" in meta:
            tc = T5Config.from_dict(meta["t5_config"])
            lm = T5ForConditionalGeneration(tc)
        model = cls(config, tok, vision=vision, root=root, lm=lm)
        sd = load_file(str(p / WEIGHTS_FILE))
        missing, unexpected = model.load_state_dict(sd, strict=False)
        tied = {"lm.encoder.embed_tokens.weight", "lm.decoder.embed_tokens.weight", "lm.lm_head.weight",
                "lm.shared.weight"}
        bad = [k for k in missing if k not in tied and not (not config.save_vision and k.startswith("vision."))]
        if bad or unexpected:
            raise ValueError(f"{p / WEIGHTS_FILE} does not fit the config: missing {bad[:5]}, unexpected "
                             f"{list(unexpected)[:5]}")
        model.t5.tie_weights()
        if (p / ADAPTER_DIR).exists():
            from peft import PeftModel

            model.lm = PeftModel.from_pretrained(model.lm, str(p / ADAPTER_DIR))
        model.eval()
        return model


# ------------------------------------------------------------------------------ LoRA
def apply_lora(model: GCMP, r: int = 8, alpha: int = 16, dropout: float = 0.05,
               target_modules: Sequence[str] = ("q", "v"),
               train_modules: Sequence[str] = ("projector", "pointer_q", "pointer_k", "aux", "box_readout")) -> GCMP:
    """Wrap ``model.lm`` with peft LoRA on ``target_modules``; freeze all but LoRA and ``train_modules``."""
    from peft import LoraConfig, get_peft_model

    for prm in model.parameters():
        prm.requires_grad_(False)
    cfg = LoraConfig(r=r, lora_alpha=alpha, lora_dropout=dropout, target_modules=list(target_modules), bias="none")
    model.lm = get_peft_model(model.lm, cfg)
    for name in train_modules:
        mod = getattr(model, name, None)
        if mod is None:
            raise ValueError(f"gcmp.lora.train_modules: the model has no module {name!r} "
                             f"(valid: projector, pointer_q, pointer_k, aux, box_readout)")
        for prm in mod.parameters():
            prm.requires_grad_(True)
    return model


def trainable_names(model: nn.Module) -> list[str]:
    """Names of the parameters that would be trained."""
    return [n for n, p in model.named_parameters() if p.requires_grad]


# ------------------------------------------------------------------------------ metrics
def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU matrix of boxes a (n, 4) and b (m, 4), [x1, y1, x2, y2]."""
    a, b = np.asarray(a, dtype=np.float64).reshape(-1, 4), np.asarray(b, dtype=np.float64).reshape(-1, 4)
    if not len(a) or not len(b):
        return np.zeros((len(a), len(b)))
    x1 = np.maximum(a[:, None, 0], b[None, :, 0])
    y1 = np.maximum(a[:, None, 1], b[None, :, 1])
    x2 = np.minimum(a[:, None, 2], b[None, :, 2])
    y2 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    return inter / np.maximum(area_a[:, None] + area_b[None, :] - inter, 1e-9)


def average_precision(preds: Sequence[tuple[Sequence[Box], Sequence[float]]], gts: Sequence[Sequence[Box]],
                      iou: float) -> float:
    """COCO-style AP (101-point interpolated) at one IoU threshold; each query is one "image".

    Predictions of all queries are ranked by score; each is a true positive when it matches an
    unmatched ground-truth box of its query with IoU >= ``iou`` (best IoU first).

    >>> average_precision([([[0, 0, 10, 10]], [0.9])], [[[0, 0, 10, 10]]], 0.5)
    1.0
    >>> average_precision([([[0, 0, 10, 10], [50, 50, 60, 60]], [0.9, 0.8])], [[[50, 50, 60, 60]]], 0.5)
    0.5
    >>> average_precision([([[0, 0, 10, 10], [50, 50, 60, 60]], [0.8, 0.9])], [[[50, 50, 60, 60]]], 0.5)
    1.0
    """
    n_gt = sum(len(g) for g in gts)
    if n_gt == 0:
        return math.nan
    dets = [(float(s), qi, np.asarray(b, dtype=np.float64)) for qi, (bs, ss) in enumerate(preds)
            for b, s in zip(bs, ss, strict=False)]
    dets.sort(key=lambda d: -d[0])
    matched = [np.zeros(len(g), dtype=bool) for g in gts]
    tp = np.zeros(len(dets))
    for k, (_, qi, b) in enumerate(dets):
        g = gts[qi]
        if not len(g):
            continue
        ious = box_iou(b[None], np.asarray(g))[0]
        ious[matched[qi]] = -1
        j = int(ious.argmax())
        if ious[j] >= iou:
            matched[qi][j] = True
            tp[k] = 1
    if not len(dets):
        return 0.0
    ctp = np.cumsum(tp)
    recall = ctp / n_gt
    precision = ctp / np.arange(1, len(dets) + 1)
    for k in range(len(precision) - 2, -1, -1):  # precision envelope
        precision[k] = max(precision[k], precision[k + 1])
    ap = 0.0
    for r in np.linspace(0, 1, 101):
        k = np.searchsorted(recall, r, side="left")
        ap += precision[k] if k < len(precision) else 0.0
    return float(ap / 101)


def exact_match(preds: Sequence[Sequence[Box]], gts: Sequence[Sequence[Box]], iou: float = 0.5) -> float:
    """Share of queries whose predicted boxes match their ground truth one to one at ``iou``."""
    ok = 0
    for p, g in zip(preds, gts, strict=True):
        if len(p) != len(g):
            continue
        m = box_iou(np.asarray(p), np.asarray(g)) >= iou
        used: set[int] = set()
        good = True
        for i in range(len(p)):
            js = [j for j in range(len(g)) if m[i, j] and j not in used]
            if not js:
                good = False
                break
            used.add(js[0])
        ok += good
    return ok / max(1, len(gts))


def detection_metrics(preds: Sequence[tuple[Sequence[Box], Sequence[float]]], gts: Sequence[Sequence[Box]],
                      thresholds: Sequence[float] = (0.3, 0.5, 0.75)) -> dict[str, float]:
    """mAP (in %) at each IoU threshold plus exact-match accuracy at 0.5 (in %) and the query count."""
    out = {f"mAP@{t}": round(100 * average_precision(preds, gts, t), 2) for t in thresholds}
    out["acc@0.5"] = round(100 * exact_match([p[0] for p in preds], gts, 0.5), 2)
    out["queries"] = len(gts)
    return out
