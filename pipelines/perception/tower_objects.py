"""Objects read off a vision tower's dense heads: boxes and names from pixels alone.

The default profile's vision tower (:mod:`pipelines.models.vision`) predicts, for every 8 x 8
cell of an image, whether an object lies under it (head ``kind``: background / dragged / base),
that object's texture, colour and shape, and where its box is relative to the cell (head
``box``). :func:`tower_objects` turns those per-cell readings into objects:

1. foreground cells: P(not background) of the ``kind`` head >= ``threshold``;
2. each foreground cell's predicted box (centre offset and log size, in cells) in pixels;
3. two 8-neighbouring foreground cells are one object when their predicted boxes agree
   (IoU >= ``same_iou``): a block inside a frame shares the frame's centre but not its box, so
   touching or nested objects stay apart;
4. per object, the mean of its cells' logits names it (``tags``: head -> class name, the class
   of the largest mean logit other than background) and the mean predicted box, weighted by
   the cells' P(object), is its box.

:func:`describe` writes an object's tags the way prompts and queries name objects
("red swirl letter T"): what a perceptor without the simulator's metadata uses to say what a
prompt image shows, and to list every object on the table.

Example:
    >>> import numpy as np
    >>> classes = {"kind": ["background", "base", "dragged"], "texture": ["background", "red", "blue_swirl"],
    ...            "shape": ["background", "block", "letter_t"]}
    >>> gh, gw = 4, 8
    >>> logits = {h: np.full((gh * gw, len(c)), -5.0) for h, c in classes.items()}
    >>> for h in classes: logits[h][:, 0] = 5.0          # background everywhere ...
    >>> box = np.zeros((gh * gw, 4)); box[:, 2:] = np.log(2.0)   # every cell: a 2 x 2-cell box centred on it
    >>> for r, c in ((1, 1), (1, 2), (2, 1), (2, 2)):      # ... but one 2 x 2 red block
    ...     k = r * gw + c
    ...     for h, j in (("kind", 2), ("texture", 1), ("shape", 1)): logits[h][k, 0], logits[h][k, j] = -5.0, 5.0
    ...     box[k, 0], box[k, 1] = 2 - (c + 0.5), 2 - (r + 0.5)   # the box centre at cell corner (2, 2)
    >>> objs = tower_objects(logits, box, classes, (gh, gw), stride=8)
    >>> [(o.tags["texture"], o.tags["shape"], tuple(round(v) for v in o.box)) for o in objs]
    [('red', 'block', (8, 8, 24, 24))]
    >>> describe(objs[0].tags)
    'red block'
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["TowerObject", "box_iou", "describe", "tower_objects"]


@dataclass(frozen=True)
class TowerObject:
    """One object the tower sees: ``box`` [x1, y1, x2, y2] in pixels of the tower's input,
    ``score`` (its cells' mean P(object)), ``tags`` (head -> class name) and ``cells`` (indices)."""

    box: tuple[float, float, float, float]
    score: float
    tags: dict[str, str]
    cells: tuple[int, ...]


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of every box in a (N, 4) with every box in b (M, 4), [x1, y1, x2, y2]: (N, M)."""
    a, b = np.asarray(a, float).reshape(-1, 4), np.asarray(b, float).reshape(-1, 4)
    x1 = np.maximum(a[:, None, 0], b[None, :, 0])
    y1 = np.maximum(a[:, None, 1], b[None, :, 1])
    x2 = np.minimum(a[:, None, 2], b[None, :, 2])
    y2 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    area = lambda z: np.clip(z[:, 2] - z[:, 0], 0, None) * np.clip(z[:, 3] - z[:, 1], 0, None)  # noqa: E731
    union = area(a)[:, None] + area(b)[None, :] - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-9), 0.0)


def _softmax(x: np.ndarray) -> np.ndarray:
    e = np.exp(x - x.max(-1, keepdims=True))
    return e / e.sum(-1, keepdims=True)


def tower_objects(logits: Mapping[str, np.ndarray], box: np.ndarray | None, classes: Mapping[str, Sequence[str]],
                  grid: tuple[int, int], stride: int, threshold: float = 0.5, same_iou: float = 0.3,
                  min_cells: int = 1, fg_head: str = "kind") -> list[TowerObject]:
    """The objects in one image from its per-cell logits (see the module docstring).

    Args:
        logits: head -> (cells, classes) logits of one image (class 0 = background).
        box: (cells, 4) box regression (centre offset from the cell centre and log size, in
            cells), or None: then each object's box is the bounds of its cells.
        classes: head -> class names ([0] = background).
        grid: (rows, cols) of cells; ``stride`` pixels per cell.
        threshold: P(object) a cell needs to count as foreground.
        same_iou: predicted-box IoU at which two neighbouring cells are one object.
        min_cells: objects with fewer cells are dropped.
        fg_head: the head whose background class decides foreground (the first head when absent).

    Returns the objects, the most confident first.
    """
    if not logits:
        raise ValueError("tower_objects needs the logits of at least one head")
    gh, gw = grid
    head = fg_head if fg_head in logits else next(iter(logits))
    lg = {h: np.asarray(v, dtype=np.float64).reshape(gh * gw, -1) for h, v in logits.items()}
    p_obj = 1.0 - _softmax(lg[head])[:, 0]
    fg = np.nonzero(p_obj >= threshold)[0]
    if not len(fg):
        return []
    rows, cols = fg // gw, fg % gw
    cell_box = np.column_stack([cols * stride, rows * stride, (cols + 1) * stride, (rows + 1) * stride]).astype(float)
    if box is not None:
        b = np.asarray(box, dtype=np.float64).reshape(gh * gw, 4)[fg]
        cx, cy = (cols + 0.5 + b[:, 0]) * stride, (rows + 0.5 + b[:, 1]) * stride
        w, h = np.exp(np.clip(b[:, 2], -3, 5)) * stride, np.exp(np.clip(b[:, 3], -3, 5)) * stride
        pred = np.column_stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2])
    else:
        pred = cell_box
    # union-find over 8-neighbours whose predicted boxes agree
    where = {int(k): i for i, k in enumerate(fg)}
    parent = list(range(len(fg)))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    iou = box_iou(pred, pred) if box is not None else None
    for i, k in enumerate(fg):
        r, c = divmod(int(k), gw)
        for dr, dc in ((0, 1), (1, -1), (1, 0), (1, 1)):
            rr, cc = r + dr, c + dc
            j = where.get(rr * gw + cc) if 0 <= rr < gh and 0 <= cc < gw else None
            if j is None or (iou is not None and iou[i, j] < same_iou):
                continue
            a, bb = find(i), find(j)
            if a != bb:
                parent[max(a, bb)] = min(a, bb)
    def summary(members: list[int]) -> tuple[tuple[float, ...], dict[str, str], np.ndarray]:
        m = np.asarray(members)
        wts = p_obj[fg[m]]
        bx = tuple(float(v) for v in (pred[m] * wts[:, None]).sum(0) / wts.sum())
        tags = {}
        for h, v in lg.items():
            names = classes.get(h)
            if not names or len(names) < 2 or v.shape[1] != len(names):
                continue
            tags[h] = str(names[1 + int(v[fg[m], 1:].mean(0).argmax())])
        return bx, tags, wts

    # a second pass: pieces of one object whose sides disagree about its box (a frame's four sides,
    # a ring's halves) carry the same tags and overlap; distinct objects differ in a tag or sit apart
    for _ in range(len(fg)):
        groups: dict[int, list[int]] = {}
        for i in range(len(fg)):
            groups.setdefault(find(i), []).append(i)
        roots = sorted(groups)
        info = {r: summary(groups[r]) for r in roots}
        merged = False
        for ai, a in enumerate(roots):
            for b in roots[ai + 1:]:
                (ba, ta, _), (bb, tb, _) = info[a], info[b]
                if ta != tb:
                    continue
                ca, cb = ((ba[0] + ba[2]) / 2, (ba[1] + ba[3]) / 2), ((bb[0] + bb[2]) / 2, (bb[1] + bb[3]) / 2)
                inside = (bb[0] <= ca[0] <= bb[2] and bb[1] <= ca[1] <= bb[3]) or \
                         (ba[0] <= cb[0] <= ba[2] and ba[1] <= cb[1] <= ba[3])
                if inside or box_iou(np.array(ba), np.array(bb))[0, 0] >= 0.1:
                    parent[b] = a
                    merged = True
                    break
            if merged:
                break
        if not merged:
            break
    groups = {}
    for i in range(len(fg)):
        groups.setdefault(find(i), []).append(i)
    out = []
    for members in groups.values():
        if len(members) < min_cells:
            continue
        bx, tags, wts = summary(members)
        out.append(TowerObject(bx, float(wts.mean()), tags, tuple(int(fg[i]) for i in members)))
    return sorted(out, key=lambda o: (-o.score * len(o.cells) ** 0.5, o.box))


def describe(tags: Mapping[str, str]) -> str:
    """An object's tags as prompts name objects: "{texture} {shape}" in the catalogue's display
    words ("red swirl letter T"); the colour stands in for an unknown texture, "object" for an
    unknown shape."""
    from pipelines.sim import textures as tex
    from pipelines.sim.shapes import SHAPES

    texture = tags.get("texture")
    words = []
    if texture in tex.TEXTURES:
        words.append(tex.get_texture(texture).display)
    elif tags.get("colour"):
        words.append(str(tags["colour"]).replace("_", " "))
    shape = tags.get("shape")
    words.append(SHAPES[shape].display if shape in SHAPES else "object")
    return " ".join(words)
