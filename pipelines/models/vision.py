"""The small vision encoder of the default profile, and its dense per-cell pretraining targets.

:class:`VisionEncoder` turns an RGB image into a grid of cell features: a convolutional stem
(three stride-2 3x3 convolutions, so one cell per 8 x 8 pixels; 16 x 32 cells at 128 x 256)
plus one more 3x3 convolution at cell resolution, learned 2-D position embeddings (a row and
a column table, summed), and a few pre-norm transformer layers over the cells.

Pretraining (stage ``pretrain_vision``) teaches every cell what lies under it, from the
simulator's segmentation: which object category (dragged / base), its texture, its base colour,
its shape, or background (class 0 of every head), plus where the object's box is relative to
the cell (a regression head). :func:`dense_targets` computes those labels; GCMP, the captioner
and the reward start their vision towers from the saved encoder (``models/vision/``).

Saved as ``config.json`` (:class:`VisionConfig`, class names included) + ``model.safetensors``.

Example:
    >>> import numpy as np, torch
    >>> cfg = VisionConfig(dim=32, layers=1, heads=2, stem_channels=(8, 16),
    ...                    classes={"shape": ["background", "block"], "colour": ["background", "red"]})
    >>> enc = VisionEncoder(cfg)
    >>> feats = enc(torch.zeros(2, 3, 128, 256))
    >>> tuple(feats.shape), enc.grid
    ((2, 512, 32), (16, 32))
    >>> seg = -np.ones((128, 256), dtype=np.int16); seg[8:24, 16:40] = 0
    >>> t = dense_targets(seg, {"shape": [1], "colour": [1]}, [[16, 8, 40, 24]], cfg)
    >>> int(t["shape"].reshape(16, 32)[1, 2]), int(t["shape"].reshape(16, 32)[0, 0])
    (1, 0)
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"
BACKGROUND = "background"
#: the dense heads and what each names (class 0 = background)
HEADS = ("kind", "texture", "colour", "shape")


@dataclass
class VisionConfig:
    """Architecture of the encoder and the class names of its dense heads."""

    image_size: tuple[int, int] = (128, 256)   # (H, W) of input images (others are resized to it)
    stem_channels: tuple[int, ...] = (32, 64)  # widths of the first stride-2 convolutions (then `dim`)
    dim: int = 128                             # cell feature size
    layers: int = 3                            # transformer layers over the cells
    heads: int = 4                             # attention heads
    mlp_ratio: float = 2.0                     # feed-forward width / dim
    dropout: float = 0.0                       # dropout in the transformer layers
    min_pixels: int = 6                        # a cell shows an object when it covers >= this many pixels
    classes: dict[str, list[str]] = field(default_factory=dict)  # head -> class names, [0] = background
    box_head: bool = True                      # also regress the box of the object under each cell
    mean: tuple[float, float, float] = (0.5, 0.5, 0.5)  # per-channel input normalisation
    std: tuple[float, float, float] = (0.25, 0.25, 0.25)

    def __post_init__(self) -> None:
        self.image_size = tuple(int(v) for v in self.image_size)  # type: ignore[assignment]
        self.stem_channels = tuple(int(v) for v in self.stem_channels)
        self.mean, self.std = tuple(self.mean), tuple(self.std)  # type: ignore[assignment]
        if self.dim % self.heads:
            raise ValueError(f"vision: dim {self.dim} must be divisible by heads {self.heads}")
        s = self.stride
        if self.image_size[0] % s or self.image_size[1] % s:
            raise ValueError(f"vision: image_size {self.image_size} must be divisible by the stride {s}")
        for head, names in self.classes.items():
            if not names or names[0] != BACKGROUND:
                raise ValueError(f"vision.classes.{head} must start with {BACKGROUND!r}, got {names[:1]}")

    @property
    def stride(self) -> int:
        return 2 ** (len(self.stem_channels) + 1)

    @property
    def grid(self) -> tuple[int, int]:
        return self.image_size[0] // self.stride, self.image_size[1] // self.stride

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        for k in ("image_size", "stem_channels", "mean", "std"):
            d[k] = list(d[k])
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> VisionConfig:
        valid = set(cls.__dataclass_fields__)
        bad = sorted(set(d) - valid)
        if bad:
            raise ValueError(f"vision config: unknown keys {bad}; valid: {sorted(valid)}")
        return cls(**d)


def _conv(cin: int, cout: int, stride: int) -> nn.Sequential:
    groups = 8 if cout % 8 == 0 else 1
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.GroupNorm(groups, cout), nn.GELU())


class VisionEncoder(nn.Module):
    """Image (B, 3, H, W) in [0, 1] -> cell features (B, gh * gw, dim), row-major cells."""

    def __init__(self, config: VisionConfig):
        super().__init__()
        self.config = c = config
        chans = [3, *c.stem_channels, c.dim]
        self.stem = nn.Sequential(*[_conv(chans[i], chans[i + 1], 2) for i in range(len(chans) - 1)],
                                  _conv(c.dim, c.dim, 1))
        gh, gw = c.grid
        self.row_embed = nn.Parameter(torch.randn(gh, c.dim) * 0.02)
        self.col_embed = nn.Parameter(torch.randn(gw, c.dim) * 0.02)
        layer = nn.TransformerEncoderLayer(c.dim, c.heads, int(c.dim * c.mlp_ratio), c.dropout, activation="gelu",
                                           batch_first=True, norm_first=True)
        self.encoder = nn.TransformerEncoder(layer, c.layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(c.dim)
        self.dense = nn.ModuleDict({h: nn.Linear(c.dim, len(n)) for h, n in c.classes.items()})
        self.box = nn.Linear(c.dim, 4) if c.box_head else None
        self.register_buffer("mean", torch.tensor(c.mean).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(c.std).view(1, 3, 1, 1), persistent=False)

    @property
    def grid(self) -> tuple[int, int]:
        return self.config.grid

    @property
    def dim(self) -> int:
        return self.config.dim

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        if images.shape[-2:] != self.config.image_size:
            images = F.interpolate(images, size=self.config.image_size, mode="bilinear", align_corners=False)
        x = self.stem((images - self.mean) / self.std)          # (B, dim, gh, gw)
        x = x.flatten(2).transpose(1, 2)                          # (B, gh * gw, dim)
        pos = (self.row_embed[:, None, :] + self.col_embed[None, :, :]).reshape(1, -1, self.config.dim)
        return self.norm(self.encoder(x + pos))

    def dense_logits(self, feats: torch.Tensor) -> dict[str, torch.Tensor]:
        """Per-cell logits of every head (B, N, classes), and "box" (B, N, 4) when configured."""
        out = {h: m(feats) for h, m in self.dense.items()}
        if self.box is not None:
            out["box"] = self.box(feats)
        return out

    # -- persistence
    def save_pretrained(self, path: str | Path) -> Path:
        from safetensors.torch import save_model

        p = Path(path)
        p.mkdir(parents=True, exist_ok=True)
        (p / CONFIG_FILE).write_text(json.dumps(self.config.to_dict(), indent=1) + "\n")
        save_model(self, str(p / WEIGHTS_FILE))
        return p

    @classmethod
    def from_pretrained(cls, path: str | Path) -> VisionEncoder:
        from safetensors.torch import load_model

        p = Path(path)
        if not (p / CONFIG_FILE).exists():
            raise FileNotFoundError(f"{p / CONFIG_FILE} does not exist: run the pretrain_vision stage first "
                                    f"(python -m pipelines.pretrain_vision)")
        enc = cls(VisionConfig.from_dict(json.loads((p / CONFIG_FILE).read_text())))
        load_model(enc, str(p / WEIGHTS_FILE))
        return enc


def images_to_tensor(images: np.ndarray | Sequence[np.ndarray]) -> torch.Tensor:
    """(B, H, W, 3) uint8 (or a list of (H, W, 3)) -> (B, 3, H, W) float in [0, 1]."""
    arr = np.stack(images) if not isinstance(images, np.ndarray) else images
    if arr.ndim == 3:
        arr = arr[None]
    return torch.from_numpy(np.array(arr, dtype=np.uint8)).permute(0, 3, 1, 2).float().div_(255.0)  # a writable copy


# ------------------------------------------------------------------------------ dense targets
def dense_targets(seg: np.ndarray, labels: dict[str, Sequence[int]], boxes: Sequence[Sequence[float]],
                  config: VisionConfig) -> dict[str, np.ndarray]:
    """Per-cell targets of one image.

    Args:
        seg: (H, W) object index per pixel, -1 = background.
        labels: head -> class id of each object (index = object index; 0 = background, -100 = unknown).
        boxes: [x1, y1, x2, y2] of each object, image pixels.

    Returns head -> (N,) int64 class per cell (0 where the cell shows no object), "object" (N,)
    object index or -1, and "box" (N, 4) float: box centre offset from the cell centre and log size,
    in cells (NaN on background cells).
    """
    s = config.stride
    gh, gw = seg.shape[0] // s, seg.shape[1] // s
    k = int(seg.max()) + 1 if seg.size else 0
    if k > 0:
        onehot = np.zeros((seg.shape[0], seg.shape[1], k), dtype=np.int32)
        ys, xs = np.nonzero(seg >= 0)
        onehot[ys, xs, seg[ys, xs]] = 1
        counts = onehot[: gh * s, : gw * s].reshape(gh, s, gw, s, k).sum(axis=(1, 3)).reshape(gh * gw, k)
        obj = counts.argmax(axis=1)
        obj[counts.max(axis=1) < config.min_pixels] = -1
    else:
        obj = -np.ones(gh * gw, dtype=np.int64)
    out: dict[str, np.ndarray] = {"object": obj.astype(np.int64)}
    fg = obj >= 0
    for head, ids in labels.items():
        ids = np.asarray(ids, dtype=np.int64)
        t = np.zeros(gh * gw, dtype=np.int64)
        if fg.any():
            t[fg] = ids[obj[fg]]
        out[head] = t
    box = np.full((gh * gw, 4), np.nan, dtype=np.float32)
    if fg.any() and len(boxes):
        b = np.asarray(boxes, dtype=np.float32)[obj[fg]]
        cells = np.nonzero(fg)[0]
        cy, cx = (cells // gw + 0.5) * s, (cells % gw + 0.5) * s
        w, h = np.maximum(b[:, 2] - b[:, 0], 1.0), np.maximum(b[:, 3] - b[:, 1], 1.0)
        box[fg] = np.stack([((b[:, 0] + b[:, 2]) / 2 - cx) / s, ((b[:, 1] + b[:, 3]) / 2 - cy) / s,
                            np.log(w / s), np.log(h / s)], axis=1)
    out["box"] = box
    return out


def dense_loss(logits: dict[str, torch.Tensor], targets: dict[str, torch.Tensor],
               background_weight: float = 0.3) -> tuple[torch.Tensor, dict[str, float]]:
    """Cross-entropy per head (background class down-weighted) + smooth-L1 box loss on object cells."""
    total = torch.zeros((), device=next(iter(logits.values())).device)
    logs: dict[str, float] = {}
    for head, lg in logits.items():
        if head == "box":
            continue
        t = targets[head].reshape(-1)
        w = torch.ones(lg.shape[-1], device=lg.device)
        w[0] = background_weight
        loss = F.cross_entropy(lg.reshape(-1, lg.shape[-1]), t, weight=w, ignore_index=-100)
        total = total + loss
        logs[f"loss_{head}"] = float(loss.detach())
    if "box" in logits and "box" in targets:
        tb = targets["box"].reshape(-1, 4)
        m = torch.isfinite(tb[:, 0])
        if m.any():
            loss = F.smooth_l1_loss(logits["box"].reshape(-1, 4)[m], tb[m], beta=0.5)
            total = total + loss
            logs["loss_box"] = float(loss.detach())
    return total, logs


@torch.no_grad()
def cell_accuracy(logits: dict[str, torch.Tensor], targets: dict[str, torch.Tensor]) -> dict[str, float]:
    """Per head: accuracy over all cells, over object cells (the informative one), and cells counted."""
    out: dict[str, float] = {}
    for head, lg in logits.items():
        if head == "box":
            continue
        t = targets[head].reshape(-1)
        pred = lg.reshape(-1, lg.shape[-1]).argmax(-1)
        known = t != -100
        fg = targets["object"].reshape(-1) >= 0
        out[f"{head}_acc"] = float((pred[known] == t[known]).float().mean()) if known.any() else math.nan
        sel = known & fg
        out[f"{head}_object_acc"] = float((pred[sel] == t[sel]).float().mean()) if sel.any() else math.nan
    fg = targets["object"].reshape(-1) >= 0
    any_head = next(h for h in logits if h != "box")
    pred_fg = logits[any_head].reshape(-1, logits[any_head].shape[-1]).argmax(-1) != 0
    out["foreground_acc"] = float((pred_fg == fg).float().mean())
    return out


def instance_accuracy(logits: dict[str, torch.Tensor], targets: dict[str, torch.Tensor]) -> dict[str, tuple[int, int]]:
    """Per head: (objects classified right, objects with a label), one decision per object: the argmax of
    its cells' mean logits (how a consumer reads an object's tags). Objects whose class the tower does not
    know (novel shapes, label -100) are not counted.

    >>> lg = {"shape": torch.tensor([[[0.0, 2.0, 0.0], [0.0, 0.0, 1.0], [0.0, 3.0, 0.0]]])}
    >>> t = {"object": torch.tensor([[0, 0, 1]]), "shape": torch.tensor([[1, 1, 2]])}
    >>> instance_accuracy(lg, t)
    {'shape': (1, 2)}
    """
    out: dict[str, tuple[int, int]] = {}
    obj = targets["object"].reshape(targets["object"].shape[0], -1)
    for head, lg in logits.items():
        if head == "box":
            continue
        lab = targets[head].reshape(obj.shape)
        flat = lg.reshape(obj.shape[0], obj.shape[1], lg.shape[-1]).float()
        right = total = 0
        for b in range(obj.shape[0]):
            for k in torch.unique(obj[b]).tolist():
                if k < 0:
                    continue
                cells = (obj[b] == k) & (lab[b] != -100)
                if not cells.any():
                    continue
                label = int(torch.mode(lab[b][cells]).values)
                right += int(int(flat[b][cells].mean(0).argmax()) == label)
                total += 1
        out[head] = (right, total)
    return out
