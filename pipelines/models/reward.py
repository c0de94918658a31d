"""MultiReAct's reward: a CLIP-style dual encoder that says whether a sub-goal holds, from two frames.

For a sub-goal with a positive assertion and its negative, the reward of the frames
(where the sub-goal started, now) is

    r_t = 1 / N   when score(frames, positive) >= score(frames, negative),   else 0

(N = the number of sub-goals of the task; :func:`reward_rule`, :func:`sentence_reward`,
:func:`subgoal_reward`), where score is CLIP's scaled cosine similarity of the image and text
embeddings. Two frames, because what a sub-goal asks is often relative to the state before it
("rotate the letter R 90 degrees", "put the block back where it was", "move the block to the top
left" when it may have been there): one frame cannot show it (the one-frame model of the first
round sat at chance on those kinds). The MultiReAct loop has both frames: it keeps the one it saw
before acting (``frames: 1`` keeps the one-frame model).

What is checked (``condition``): ``sentence`` (default) - the sub-instruction itself ("put the red
block into the blue bowl"): the assertions are made from it by two templates (positive ``{}``,
negative ``not {}``: :meth:`RewardModel.assertions`), so any captioned sentence can be scored,
with no look-up of the episode's plan; ``assertions`` - given positive / negative pairs.

Architecture: transformers' :class:`~transformers.CLIPModel`.

- ``paper`` profile (``clip_source`` = a published CLIP by hub id or local path, e.g.
  ``openai/clip-vit-base-patch32``, ``vision_source: clip``): CLIP's own towers and tokenizer;
  images resized to its input size with CLIP's statistics; LoRA on both towers' ``q_proj`` /
  ``v_proj``, the projections and the temperature trained.
- default profile (``clip_source: config``): a small CLIP text tower built from ``text`` and,
  in place of CLIP's ViT (which cannot take our tower), :class:`TowerPooler`: the frozen
  pretrained tower (``models/vision``) gives 16 x 32 cell features, averaged over ``pool`` x
  ``pool`` blocks; the ``select_cells`` blocks most likely to show an object (the tower's own
  foreground head) of each frame are projected to ``pooler.dim`` by one shared projector with a
  row / column and a frame (start / now) embedding, plus ``change_cells`` tokens at the blocks whose
  features changed most between the two frames (now + a projection of the change: where the moved
  object left and arrived); with ``fuse_text`` the sentence's text-tower token states join the
  sequence too (the pooler reads what it has to check: the image embedding depends on the sentence,
  the score is still CLIP's cosine with the assertions); a small trainable transformer over
  [CLS ; tokens] pools them (CLIP's ``pooler_output`` = the CLS state, then CLIP's own
  ``visual_projection``). In the paper profile CLIP embeds each frame and ``pair_proj`` maps
  (start, now, now - start) to one embedding. As for the captioner, ``pixel_values`` may be images or the
  tower's cached feature maps. Everything but the tower is trained from scratch (no pretrained
  text tower exists offline, so there is nothing for LoRA to adapt: ``lora.enabled`` is off by
  default and the LoRA path serves the paper profile).

Training loss (:meth:`RewardModel.loss`), on ((start, now), positive, negative, holds) examples:
``pair_weight`` x cross-entropy of [score(pos), score(neg)] against which one holds (the rule the
reward applies) + ``contrastive_weight`` x CLIP's symmetric in-batch loss between the frames and
the assertion that holds in each.

Saved like the captioner: ``config.json``, ``tokenizer/``, ``model.safetensors`` (non-LoRA weights,
the tower's included), ``adapter/`` (peft's ``save_pretrained``) when LoRA is applied.

Example:
    >>> reward_rule(0.31, 0.30, 4), reward_rule(0.2, 0.3, 4)
    (0.25, 0.0)
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from pipelines.models.captioner import (
    CLIP_MEAN,
    CLIP_STD,
    _bos,
    _eos,
    base_state_dict,
    build_word_tokenizer,
    lora_wrap,
    unfreeze,
)

CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"
ADAPTER_DIR = "adapter"
TOKENIZER_DIR = "tokenizer"


def reward_rule(positive_score: float, negative_score: float, n_subgoals: int) -> float:
    """MultiReAct's r_t: ``1 / n_subgoals`` when the positive assertion scores at least the negative, else 0."""
    if n_subgoals < 1:
        raise ValueError(f"reward: n_subgoals must be >= 1, got {n_subgoals}")
    return 1.0 / n_subgoals if float(positive_score) >= float(negative_score) else 0.0


# ------------------------------------------------------------------------------ configuration
@dataclass
class RewardConfig:
    """Everything needed to rebuild a reward model (saved as config.json; one knob per field)."""

    image_size: tuple[int, int] = (128, 256)   # (H, W) of the frames
    vision_source: str = "models/vision"       # our VisionEncoder folder | "clip" (the checkpoint's own) | "scratch"
    vision: dict[str, Any] = field(default_factory=dict)  # VisionConfig fields when vision_source == "scratch"
    pool: int = 2                              # tower cells averaged over pool x pool blocks
    select_cells: int = 32                     # blocks kept (most object-like, tower's foreground head); 0 = all
    pooler: dict[str, Any] = field(default_factory=lambda: {"dim": 128, "layers": 2, "heads": 4, "mlp_ratio": 2.0,
                                                             "dropout": 0.0})
    clip_source: str = "config"                # "config" (small CLIP text tower from `text`) | hub id / local path
    text: dict[str, Any] = field(default_factory=lambda: {
        "hidden_size": 128, "num_hidden_layers": 2, "num_attention_heads": 4, "intermediate_size": 384,
        "max_position_embeddings": 32})
    projection_dim: int = 128                  # shared embedding width
    logit_scale_init: float = 2.6592           # log of CLIP's initial temperature (1 / 0.07)
    tokenizer: str = "words"                   # words (trained on the assertions) | a tokenizer path / hub id
    tags: dict[str, list[str]] = field(default_factory=dict)  # tower head -> class names as words (object tags)
    max_text_tokens: int = 32                  # assertions are truncated to this many tokens
    pair_weight: float = 1.0                   # weight of the positive-vs-negative cross-entropy
    contrastive_weight: float = 0.5            # weight of the in-batch image-text contrastive loss
    frames: int = 2                            # 2: (frame where the sub-goal started, current frame); 1: current only
    change_cells: int = 16                     # frames 2: extra tokens at the blocks that changed most between them
    condition: str = "sentence"                # sentence: assertions made from the sub-instruction by the templates
                                               # (any captioned sentence can be scored) | assertions: given pairs
    positive_template: str = "{}"              # condition sentence: the positive assertion of sentence {}
    negative_template: str = "not {}"          # ... and its negative
    fuse_text: bool = False                    # the pooler also attends over the sentence's text-tower states

    def __post_init__(self) -> None:
        self.image_size = tuple(int(v) for v in self.image_size)  # type: ignore[assignment]
        if self.pool < 1 or self.select_cells < 0:
            raise ValueError(f"reward: pool must be >= 1 and select_cells >= 0, got {self.pool}, {self.select_cells}")
        if self.vision_source == "clip" and self.clip_source == "config":
            raise ValueError("reward: vision_source 'clip' needs a published CLIP checkpoint in clip_source")
        if self.pair_weight < 0 or self.contrastive_weight < 0 or self.pair_weight + self.contrastive_weight == 0:
            raise ValueError("reward: pair_weight and contrastive_weight must be >= 0 and not both 0")
        if self.frames not in (1, 2) or self.change_cells < 0:
            raise ValueError(f"reward: frames must be 1 or 2 and change_cells >= 0, got {self.frames}, "
                             f"{self.change_cells}")
        if self.condition not in ("sentence", "assertions"):
            raise ValueError(f"reward.condition must be 'sentence' or 'assertions', got {self.condition!r}")
        if self.condition == "sentence" and ("{}" not in self.positive_template or "{}" not in self.negative_template
                                             or self.positive_template == self.negative_template):
            raise ValueError("reward: positive_template and negative_template must differ and contain {}")
        if self.fuse_text and (self.condition != "sentence" or self.vision_source == "clip"):
            raise ValueError("reward.fuse_text needs condition 'sentence' and our tower (not vision_source clip)")
        bad = sorted(set(self.pooler) - {"dim", "layers", "heads", "mlp_ratio", "dropout"})
        if bad:
            raise ValueError(f"reward.pooler: unknown keys {bad}")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["image_size"] = list(d["image_size"])
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RewardConfig:
        valid = set(cls.__dataclass_fields__)
        bad = sorted(set(d) - valid)
        if bad:
            raise ValueError(f"reward config: unknown keys {bad}; valid: {sorted(valid)}")
        return cls(**d)


# ------------------------------------------------------------------------------ the model
class TowerPooler(nn.Module):
    """Stands in for CLIP's vision model: frozen tower cells -> object cells -> [CLS] transformer.

    The tower's cells are averaged over ``pool`` x ``pool`` blocks and the ``select`` blocks most
    likely to show an object are kept (:func:`pipelines.models.captioner.select_cells`; 0 keeps them
    all); one shared projector plus a row / column embedding makes each a token, and a small
    transformer over [CLS ; tokens] pools them. Takes images (B, 3, H, W) in [0, 1] or the tower's
    feature maps (B, dim, gh, gw); returns ``last_hidden_state`` (B, 1 + tokens, dim) and
    ``pooler_output`` (B, dim), the CLS state.
    """

    def __init__(self, tower: nn.Module, pool: int = 2, select: int = 0, dim: int = 128, layers: int = 2,
                 heads: int = 4, mlp_ratio: float = 2.0, dropout: float = 0.0, frames: int = 1,
                 change_cells: int = 0, text_dim: int = 0):
        super().__init__()
        self.tower = tower
        self.tags: nn.Module | None = None
        self.tag_heads: tuple[str, ...] = ()
        self.renaming: dict[str, torch.Tensor] | None = None  # head -> inverse class permutation (training)
        gh, gw = tower.grid
        if gh % pool or gw % pool:
            raise ValueError(f"reward.pool {pool} must divide the tower's grid {gh}x{gw}")
        self.pool, self.select, self.grid = int(pool), int(select), (gh, gw)
        self.proj = nn.Sequential(nn.LayerNorm(tower.dim), nn.Linear(tower.dim, dim))
        self.row = nn.Parameter(torch.randn(gh // pool, dim) * 0.02)
        self.col = nn.Parameter(torch.randn(gw // pool, dim) * 0.02)
        self.cls = nn.Parameter(torch.randn(1, 1, dim) * 0.02)
        layer = nn.TransformerEncoderLayer(dim, heads, int(dim * mlp_ratio), dropout, activation="gelu",
                                           batch_first=True, norm_first=True)
        self.encoder = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(dim)
        self.frames, self.change_cells = int(frames), int(change_cells) if frames > 1 else 0
        if self.frames > 1:  # which frame a token comes from: the sub-goal's start or now
            self.frame_emb = nn.Parameter(torch.randn(self.frames, dim) * 0.02)
        if self.change_cells:  # where the scene changed: now + (now - start) at the blocks that changed most
            self.delta = nn.Sequential(nn.LayerNorm(tower.dim), nn.Linear(tower.dim, dim))
            self.change_emb = nn.Parameter(torch.randn(1, 1, dim) * 0.02)
        if text_dim:  # the sentence's token states join the sequence (the pooler reads what to check)
            self.text_proj = nn.Sequential(nn.LayerNorm(text_dim), nn.Linear(text_dim, dim))
            self.text_emb = nn.Parameter(torch.randn(1, 1, dim) * 0.02)
        for p in self.tower.parameters():
            p.requires_grad_(False)

    def set_tags(self, tags: dict[str, list[str]], tokenizer, embeddings: nn.Embedding) -> None:
        """Add OSCAR-style object tags: each token also gets the text tower's word embeddings of its
        block's most likely texture / shape names (the tower's dense heads), through ``tag_proj``."""
        from pipelines.models.captioner import TagTable

        dense = getattr(self.tower, "dense", {})
        missing = [h for h in tags if h not in dense]
        if missing:
            raise ValueError(f"reward.tags: the tower has no dense head {missing} (heads: {list(dense)})")
        self.tag_heads = tuple(tags)
        self.tags = TagTable.from_names(tags, tokenizer, embeddings, [dense[h].out_features for h in tags])
        self.tag_proj = nn.Linear(embeddings.embedding_dim, self.proj[-1].out_features, bias=False)

    @torch.no_grad()
    def features(self, images: torch.Tensor) -> torch.Tensor:
        """Tower feature maps (B, dim, gh, gw) of images (B, 3, H, W) in [0, 1]."""
        self.tower.eval()
        cells = self.tower(images)
        return cells.transpose(1, 2).reshape(cells.shape[0], -1, *self.grid)

    def forward(self, pixel_values: torch.Tensor, interpolate_pos_encoding: bool = False,
                text_states: torch.Tensor | None = None, text_mask: torch.Tensor | None = None, **_: Any):
        """``pixel_values``: (B, C, ...) one frame, or (B, frames, C, ...) the sub-goal's start frame then the
        current one (images or feature maps); ``text_states`` (B, L, text_dim) with ``text_mask`` (B, L):
        the sentence's token states when the pooler reads it."""
        from transformers.modeling_outputs import BaseModelOutputWithPooling

        from pipelines.models.captioner import grid_embedding, select_cells

        x = pixel_values
        if x.dim() == 4:
            x = x[:, None]
        b, f = x.shape[:2]
        if f != self.frames:
            raise ValueError(f"reward pooler: expected {self.frames} frame(s) per sample, got {f}")
        x = x.flatten(0, 1)
        if x.shape[1] != self.tower.dim:
            x = self.features(x)
        cells, idx, (_, pw) = select_cells(self.tower, x, self.select, self.pool)
        tokens = self.proj(cells) + grid_embedding(idx, pw, self.row, self.col)
        if self.tags is not None:  # object tags: the tower's class probabilities as word embeddings
            tokens = tokens + self._tag_tokens(cells)
        tokens = tokens.reshape(b, f, *tokens.shape[1:])
        if f > 1:
            tokens = tokens + self.frame_emb[None, :, None]
        parts = [self.cls.expand(b, -1, -1), tokens.flatten(1, 2)]
        if self.change_cells:
            maps = F.avg_pool2d(x, self.pool) if self.pool > 1 else x
            maps = maps.reshape(b, f, *maps.shape[1:]).flatten(3).transpose(2, 3)   # (B, F, blocks, C)
            now, change = maps[:, -1], maps[:, -1] - maps[:, 0]
            k = min(self.change_cells, now.shape[1])
            at = change.norm(dim=-1).topk(k, dim=1).indices.sort(dim=1).values       # (B, k)
            pick = lambda t: t.gather(1, at[..., None].expand(-1, -1, t.shape[-1]))  # noqa: E731
            ch = self.proj(pick(now)) + self.delta(pick(change)) + grid_embedding(at, pw, self.row, self.col)
            if self.tags is not None:
                ch = ch + self._tag_tokens(pick(now))
            parts.append(ch + self.change_emb)
        mask = None
        if text_states is not None:
            if not hasattr(self, "text_proj"):
                raise ValueError("reward pooler: built without text_dim, it cannot read a sentence")
            parts.append(self.text_proj(text_states) + self.text_emb)
            n_img = sum(p.shape[1] for p in parts[:-1])
            keep = torch.ones(b, n_img, dtype=torch.bool, device=x.device)
            tm = text_mask.bool() if text_mask is not None else torch.ones(text_states.shape[:2], dtype=torch.bool,
                                                                             device=x.device)
            mask = ~torch.cat([keep, tm], 1)  # True = ignore (padding)
        h = torch.cat(parts, 1)
        h = self.norm(self.encoder(h, src_key_padding_mask=mask))
        return BaseModelOutputWithPooling(last_hidden_state=h, pooler_output=h[:, 0])

    def _tag_tokens(self, cells: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            probs = [self.tower.dense[h](cells).softmax(-1) for h in self.tag_heads]
            for h, inverse in (self.renaming or {}).items():  # counterfactual names (see captioner.Renamer)
                k = self.tag_heads.index(h)
                probs[k] = probs[k].index_select(-1, inverse.to(probs[k].device))
        return self.tag_proj(self.tags.embed(probs))


def _build_tower(config: RewardConfig, root: Path | None) -> nn.Module:
    from pipelines.models.vision import VisionConfig, VisionEncoder

    if config.vision_source == "scratch":
        return VisionEncoder(VisionConfig.from_dict({**config.vision, "image_size": config.image_size}))
    p = Path(config.vision_source)
    if root is not None and not p.is_absolute():
        p = root / p
    return VisionEncoder.from_pretrained(p)


class RewardModel(nn.Module):
    """CLIPModel scoring (image, assertion) pairs (see the module docstring); ``self.clip`` may be peft-wrapped."""

    def __init__(self, config: RewardConfig, tokenizer, clip: nn.Module | None = None, tower: nn.Module | None = None,
                 root: Path | None = None):
        super().__init__()
        from transformers import CLIPConfig, CLIPModel

        self.config = c = config
        self.tokenizer = tokenizer
        if c.clip_source == "config":
            pooler = TowerPooler(tower if tower is not None else _build_tower(c, root), c.pool, c.select_cells,
                                 **c.pooler, frames=c.frames, change_cells=c.change_cells,
                                 text_dim=int(c.text["hidden_size"]) if c.fuse_text else 0)
            if clip is None:
                text = {**c.text, "vocab_size": len(tokenizer), "pad_token_id": tokenizer.pad_token_id,
                        "bos_token_id": _bos(tokenizer), "eos_token_id": _eos(tokenizer)}
                cc = CLIPConfig(text_config=text, projection_dim=c.projection_dim,
                                logit_scale_init_value=c.logit_scale_init,
                                # CLIP builds a ViT from this; it is replaced at once (its width must match)
                                vision_config={"hidden_size": int(c.pooler.get("dim", 128)), "num_hidden_layers": 1,
                                               "num_attention_heads": 1, "intermediate_size": 4, "image_size": 8,
                                               "patch_size": 8})
                clip = CLIPModel(cc)
            clip.vision_model = pooler
            if c.tags:
                pooler.set_tags(c.tags, tokenizer, clip.text_model.embeddings.token_embedding)
        elif clip is None:
            clip = CLIPModel.from_pretrained(c.clip_source)
        self.clip = clip
        if c.frames > 1 and not isinstance(clip.vision_model, TowerPooler):
            # a published CLIP sees one image: its embeddings of (start, now, now - start) -> one embedding
            d = int(clip.config.projection_dim)
            self.pair_proj = nn.Linear(3 * d, d)
        if c.vision_source == "clip":
            self.register_buffer("mean", torch.tensor(CLIP_MEAN).view(1, 3, 1, 1), persistent=False)
            self.register_buffer("std", torch.tensor(CLIP_STD).view(1, 3, 1, 1), persistent=False)

    @property
    def base(self):
        """The CLIPModel (under the peft wrapper when LoRA is applied)."""
        return self.clip.get_base_model() if hasattr(self.clip, "get_base_model") else self.clip

    @property
    def caches_features(self) -> bool:
        return isinstance(self.base.vision_model, TowerPooler)

    def pixel_values(self, images: torch.Tensor) -> torch.Tensor:
        """Images in [0, 1], (B, 3, H, W) or (B, frames, 3, H, W) -> the vision side's input of the same
        layout (tower feature maps, or resized normalised pixels)."""
        if images.dim() == 5:
            b, f = images.shape[:2]
            x = self.pixel_values(images.flatten(0, 1))
            return x.reshape(b, f, *x.shape[1:])
        if self.caches_features:
            return self.base.vision_model.features(images)
        size = int(self.base.config.vision_config.image_size)
        x = F.interpolate(images, size=(size, size), mode="bicubic", align_corners=False)
        return (x - self.mean) / self.std

    def assertions(self, sentences: Sequence[str]) -> tuple[list[str], list[str]]:
        """(positives, negatives) made from sub-instruction sentences by the config's templates: any
        sentence, no plan needed (``condition: sentence``)."""
        c = self.config
        return ([c.positive_template.format(t) for t in sentences], [c.negative_template.format(t) for t in sentences])

    def tokenize(self, texts: Sequence[str]) -> dict[str, torch.Tensor]:
        """``[BOS] text [EOS]`` ids and mask (padded; CLIP pools at the end token)."""
        tok = self.tokenizer
        if self.config.tokenizer != "words":
            enc = tok(list(texts), padding=True, truncation=True, max_length=self.config.max_text_tokens,
                      return_tensors="pt")
            return {"input_ids": enc["input_ids"], "attention_mask": enc["attention_mask"]}
        n_max = self.config.max_text_tokens
        rows = [([_bos(tok)] + tok(t, add_special_tokens=False)["input_ids"])[: n_max - 1] + [_eos(tok)] for t in texts]
        n = max(len(r) for r in rows)
        ids = torch.full((len(rows), n), tok.pad_token_id, dtype=torch.long)
        mask = torch.zeros((len(rows), n), dtype=torch.long)
        for i, r in enumerate(rows):
            ids[i, :len(r)] = torch.tensor(r)
            mask[i, :len(r)] = 1
        return {"input_ids": ids, "attention_mask": mask}

    def _text(self, texts: Sequence[str]):
        """(normalised embeddings (N, d), token states (N, L, hidden), mask (N, L)) of ``texts``."""
        enc = self.tokenize(texts)
        dev = next(self.parameters()).device
        mask = enc["attention_mask"].to(dev)
        out = self.base.get_text_features(input_ids=enc["input_ids"].to(dev), attention_mask=mask)
        return F.normalize(out.pooler_output, dim=-1), out.last_hidden_state, mask

    def text_embeds(self, texts: Sequence[str]) -> torch.Tensor:
        return self._text(texts)[0]

    def image_embeds(self, pixel_values: torch.Tensor, sentences: Sequence[str] | None = None,
                     _states: tuple | None = None) -> torch.Tensor:
        """Normalised embeddings of the vision side's inputs: (B, ...) one frame or (B, frames, ...); with
        ``fuse_text`` the pooler also reads each sample's sentence."""
        c = self.config
        vm = self.base.vision_model
        if isinstance(vm, TowerPooler):
            kw = {}
            if c.fuse_text:
                if sentences is None and _states is None:
                    raise ValueError("reward: this model reads the sub-instruction (fuse_text): pass the sentences")
                _, states, mask = _states if _states is not None else self._text(sentences)
                kw = {"text_states": states, "text_mask": mask}
            e = self.base.visual_projection(vm(pixel_values, **kw).pooler_output)
        elif c.frames > 1:
            b, f = pixel_values.shape[:2]
            e = self.base.get_image_features(pixel_values=pixel_values.flatten(0, 1)).pooler_output
            e = e.reshape(b, f, -1)
            e = self.pair_proj(torch.cat([e[:, 0], e[:, -1], e[:, -1] - e[:, 0]], -1))
        else:
            e = self.base.get_image_features(pixel_values=pixel_values).pooler_output
        return F.normalize(e, dim=-1)

    def _scores(self, pixel_values: torch.Tensor, positives: Sequence[str], negatives: Sequence[str],
                sentences: Sequence[str] | None):
        """(image embeddings, text embeddings [pos ; neg], the scale) of one batch."""
        b = len(positives)
        texts = list(positives) + list(negatives)
        fuse = self.config.fuse_text and isinstance(self.base.vision_model, TowerPooler)
        if fuse and sentences is None:
            raise ValueError("reward: this model reads the sub-instruction (fuse_text): pass the sentences")
        same = fuse and list(sentences) == list(positives)  # positive_template "{}": the sentence is encoded already
        if fuse and not same:
            texts += list(sentences)
        t, states, mask = self._text(texts)
        at = 0 if same else 2 * b
        st = (None, states[at:at + b], mask[at:at + b]) if fuse else None
        img = self.image_embeds(pixel_values, _states=st)
        return img, t[: 2 * b], self.base.logit_scale.exp().clamp(max=100.0)

    def pair_scores(self, pixel_values: torch.Tensor, positives: Sequence[str], negatives: Sequence[str],
                    sentences: Sequence[str] | None = None) -> torch.Tensor:
        """(B, 2): scaled cosine of each sample's image(s) with its positive and its negative assertion."""
        img, t, scale = self._scores(pixel_values, positives, negatives, sentences)
        b = len(positives)
        return torch.stack([(img * t[:b]).sum(-1), (img * t[b:]).sum(-1)], 1) * scale

    # -- training
    def loss(self, batch: dict[str, Any]) -> tuple[torch.Tensor, dict[str, float]]:
        """``pair_weight`` x CE(pos vs neg) + ``contrastive_weight`` x in-batch CLIP loss (see the module docstring).

        ``batch``: pixel_values, positive, negative, holds and, for a model that reads it, sentence."""
        c = self.config
        pooler = self.base.vision_model
        pos, neg, holds = list(batch["positive"]), list(batch["negative"]), batch["holds"].bool()
        b = len(pos)
        if batch.get("renaming") and isinstance(pooler, TowerPooler):
            pooler.renaming = batch["renaming"]  # the assertions were rewritten: move the tags alike
        try:
            img, t, scale = self._scores(batch["pixel_values"], pos, neg, batch.get("sentence"))
        finally:
            if isinstance(pooler, TowerPooler):
                pooler.renaming = None
        pair = torch.stack([(img * t[:b]).sum(-1), (img * t[b:]).sum(-1)], 1) * scale
        target = (~holds).long()  # 0: the positive holds, 1: the negative does
        pair_loss = F.cross_entropy(pair, target)
        true_t = torch.where(holds[:, None], t[:b], t[b:])
        logits = img @ true_t.T * scale
        labels = torch.arange(b, device=logits.device)
        clip_loss = (F.cross_entropy(logits, labels) + F.cross_entropy(logits.T, labels)) / 2
        loss = c.pair_weight * pair_loss + c.contrastive_weight * clip_loss
        acc = float(((pair[:, 0] >= pair[:, 1]) == holds).float().mean())
        return loss, {"pair_loss": float(pair_loss.detach()), "clip_loss": float(clip_loss.detach()), "pair_acc": acc}

    def forward(self, batch: dict[str, Any]) -> tuple[torch.Tensor, dict[str, float]]:
        return self.loss(batch)

    # -- inference
    @torch.no_grad()
    def judge(self, images: torch.Tensor, positives: Sequence[str], negatives: Sequence[str],
              features: bool = False, sentences: Sequence[str] | None = None) -> np.ndarray:
        """Whether each positive assertion scores at least its negative: images (B, 3, H, W) or, for a
        two-frame model, (B, 2, 3, H, W) (start, now) in [0, 1] (or, with ``features``, the vision side's
        inputs); ``sentences`` for a model that reads the sub-instruction."""
        was = self.training
        self.eval()
        pv = images if features else self.pixel_values(images)
        s = self.pair_scores(pv, positives, negatives, sentences)
        self.train(was)
        return (s[:, 0] >= s[:, 1]).cpu().numpy()

    # -- persistence
    def save_pretrained(self, path: str | Path) -> Path:
        """config.json + tokenizer/ + model.safetensors (+ adapter/ when LoRA is applied)."""
        from safetensors.torch import save_file

        p = Path(path)
        p.mkdir(parents=True, exist_ok=True)
        meta: dict[str, Any] = {"reward": self.config.to_dict(), "lora": hasattr(self.clip, "peft_config")}
        if self.caches_features:
            meta["clip_config"] = self.base.config.to_dict()
            meta["vision_config"] = self.base.vision_model.tower.config.to_dict()
        (p / CONFIG_FILE).write_text(json.dumps(meta, indent=1, default=str) + "\n")
        self.tokenizer.save_pretrained(str(p / TOKENIZER_DIR))
        save_file(base_state_dict(self, "clip"), str(p / WEIGHTS_FILE), metadata={"format": "pt"})
        if hasattr(self.clip, "peft_config"):
            self.clip.save_pretrained(str(p / ADAPTER_DIR))
        return p

    @classmethod
    def from_pretrained(cls, path: str | Path) -> RewardModel:
        """Rebuild a saved reward model (base weights, then the adapter when there is one)."""
        from safetensors.torch import load_file
        from transformers import AutoTokenizer, CLIPConfig, CLIPModel

        from pipelines.models.vision import VisionConfig, VisionEncoder

        p = Path(path)
        if not (p / CONFIG_FILE).exists():
            raise FileNotFoundError(f"{p / CONFIG_FILE} does not exist: train the reward model first "
                                    f"(python -m pipelines.train_reward)")
        meta = json.loads((p / CONFIG_FILE).read_text())
        config = RewardConfig.from_dict(meta["reward"])
        tok = AutoTokenizer.from_pretrained(str(p / TOKENIZER_DIR))
        clip = tower = None
        if "clip_config" in meta:
            clip = CLIPModel(CLIPConfig.from_dict(meta["clip_config"]))
            tower = VisionEncoder(VisionConfig.from_dict(meta["vision_config"]))
        model = cls(config, tok, clip=clip, tower=tower)
        missing, unexpected = model.load_state_dict(load_file(str(p / WEIGHTS_FILE)), strict=False)
        missing = [k for k in missing if not k.endswith("position_ids")]
        if missing or unexpected:
            raise ValueError(f"{p / WEIGHTS_FILE} does not fit {p / CONFIG_FILE}: missing {missing[:5]}, "
                             f"unexpected {unexpected[:5]}")
        if (p / ADAPTER_DIR).exists():
            from peft import PeftModel

            model.clip = PeftModel.from_pretrained(model.clip, str(p / ADAPTER_DIR))
        model.eval()
        return model


def build_tokenizer(config: RewardConfig, corpus: Sequence[str]):
    """The word-level tokenizer over ``corpus`` (``tokenizer: words``) or the named one."""
    if config.tokenizer == "words":
        return build_word_tokenizer(corpus)
    from transformers import AutoTokenizer

    return AutoTokenizer.from_pretrained(config.tokenizer)


# ------------------------------------------------------------------------------ LoRA
#: trained beside the LoRA weights: the pooler (default profile), the projections and the temperature
LORA_TRAIN_MODULES = ("visual_projection", "text_projection", "logit_scale")


def apply_lora(model: RewardModel, r: int = 8, alpha: int = 16, dropout: float = 0.05,
               target_modules: Sequence[str] = ("q_proj", "v_proj"),
               train_modules: Sequence[str] = LORA_TRAIN_MODULES) -> RewardModel:
    """Wrap ``model.clip`` with peft LoRA on ``target_modules`` (CLIP's attention: the text tower's, and
    the vision tower's in the paper profile; our tower's fused attention has no such names) and
    train only LoRA and the parameters whose names contain one of ``train_modules``."""
    if hasattr(model.clip, "peft_config"):
        raise ValueError("apply_lora: the reward model already has a LoRA adapter")
    for prm in model.parameters():
        prm.requires_grad_(False)
    model.clip = lora_wrap(model.clip, r, alpha, dropout, target_modules)
    unfreeze(model, train_modules, "reward.lora.train_modules", skip=(".tower.",))
    if hasattr(model, "pair_proj"):  # new with the two-frame input: nothing pretrained to keep
        for prm in model.pair_proj.parameters():
            prm.requires_grad_(True)
    return model


# ------------------------------------------------------------------------------ the MultiReAct reward
_MODELS: dict[str, RewardModel] = {}


def _model(model: str | Path | RewardModel) -> RewardModel:
    if isinstance(model, RewardModel):
        return model
    key = str(Path(model).resolve())
    if key not in _MODELS:
        _MODELS[key] = RewardModel.from_pretrained(model)
    return _MODELS[key]


def _image(image: np.ndarray, what: str) -> torch.Tensor:
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[-1] != 3:
        raise ValueError(f"{what}: expected an (H, W, 3) image, got shape {img.shape}")
    if img.dtype != np.uint8:
        img = np.clip(img * (255.0 if img.max() <= 1.0 else 1.0), 0, 255).astype(np.uint8)
    return torch.from_numpy(np.ascontiguousarray(img)).permute(2, 0, 1).float().div_(255.0)


def subgoal_reward(image: np.ndarray, positive: str, negative: str, n_subgoals: int,
                   model: str | Path | RewardModel = "models/reward", start: np.ndarray | None = None,
                   sentence: str | None = None) -> float:
    """MultiReAct's reward of one image (H, W, 3) uint8 for one sub-goal: 1/N or 0 (:func:`reward_rule`).

    ``start``: the frame where the sub-goal started (a two-frame model compares it with ``image``;
    None: ``image`` itself, i.e. nothing happened yet); ``sentence``: the sub-instruction, for a
    model that reads it (``fuse_text``). ``model``: a trained :class:`RewardModel` or its folder
    (loaded once, then cached).
    """
    m = _model(model)
    x = _image(image, "subgoal_reward")
    if m.config.frames > 1:
        x0 = x if start is None else _image(start, "subgoal_reward (start)")
        if x0.shape != x.shape:
            raise ValueError(f"subgoal_reward: start frame {tuple(x0.shape)} and frame {tuple(x.shape)} differ")
        x = torch.stack([x0, x])
    m.eval()
    with torch.no_grad():
        s = m.pair_scores(m.pixel_values(x[None]), [positive], [negative],
                          None if sentence is None else [sentence])[0]
    return reward_rule(float(s[0]), float(s[1]), n_subgoals)


def sentence_reward(start: np.ndarray | None, image: np.ndarray, sentence: str, n_subgoals: int,
                    model: str | Path | RewardModel = "models/reward") -> float:
    """The reward of any sub-instruction sentence (say, a caption): its assertions come from the
    sentence itself (:meth:`RewardModel.assertions`), the frames are (where the sub-goal started, now).

    >>> m = RewardModel(RewardConfig(image_size=(32, 64), vision_source="scratch",
    ...                              vision={"stem_channels": [4, 8], "dim": 16, "layers": 1, "heads": 2},
    ...                              pooler={"dim": 16, "layers": 1, "heads": 2}, change_cells=4,
    ...                              text={"hidden_size": 16, "num_hidden_layers": 1, "num_attention_heads": 2,
    ...                                    "intermediate_size": 32, "max_position_embeddings": 16}),
    ...                 build_tokenizer(RewardConfig(), ["put the red block into the bowl", "not"]))
    >>> img = np.zeros((32, 64, 3), np.uint8)
    >>> sentence_reward(img, img, "put the red block into the bowl", 2, model=m) in (0.0, 0.5)
    True
    """
    m = _model(model)
    if m.config.condition != "sentence":
        raise ValueError("sentence_reward: this reward model scores given assertion pairs (condition: assertions); "
                         "use subgoal_reward")
    (pos,), (neg,) = m.assertions([sentence])
    return subgoal_reward(image, pos, neg, n_subgoals, m, start=start, sentence=sentence)
