"""The GCMP perceptor: the trained goal-conditioned multimodal perceptor behind the Perceptor interface.

``GCMPPerceptor(model_dir)`` loads ``models/gcmp/`` (written by ``python -m pipelines.train_gcmp``)
on first use and answers ``locate(image, query, context)`` with the model's boxes, best score
first; labels are the query, object indices are unknown (None): the model sees pixels only,
never the context's ground truth. The tower features of the last few images are cached, so
repeated queries on one observation (the usual pattern of a policy program) skip the tower.

``describe(image)`` says what an image shows without a query: the objects its (frozen) vision
tower finds, each named from the tower's texture and shape heads
(:mod:`pipelines.perception.tower_objects`), e.g. "red swirl letter T". The program API uses it
to read a prompt image ("the object shown in {dragged}") before asking GCMP for that name on
the table, RoboMP²'s division of labour: the planner's side turns the prompt's images into
words, GCMP grounds the words. The bare query "all objects" (which no referring expression of
the training set is) is answered the same way, so a program can list the table.

The decoder's answers are checked against the same tower (options of the perceptor, set in the
agent's ``perceptor_options``; both measured on the vima episodes in the closing note):

- ``set_queries`` (default ``tower``): a set query ("all red and yellow stripe objects", "olive
  objects") is answered with every tower object whose texture / shape tags fit: the decoder
  points at one member of a set far more often than at all of them. ``union`` adds the decoder's
  boxes that overlap none; ``decoder`` keeps its answer alone.
- ``verify`` (default ``tower``): when a by-name answer ("the red swirl cross") misses the one
  tower object with that texture and shape, that object is the answer instead. Locate-by-name on
  vima L1 tables: 88.8% (``none``) -> 98.6% (``python -m pipelines.bench perception``).

A published tower (the paper profile) has no dense heads: then neither check applies and the
decoder's answer stands.

Example (needs a trained model)::

    p = GCMPPerceptor("models/gcmp")
    dets = p.locate(rgb, "the red swirl block", PerceptionContext())
    [d.label for d in p.describe(prompt_image)]   # e.g. ['red swirl letter T']
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from pathlib import Path

import numpy as np

from pipelines.perception.base import Detection, PerceptionContext
from pipelines.perception.ground_truth import normalise, parse_query
from pipelines.perception.tower_objects import TowerObject, box_iou, describe, tower_objects

#: words that make a query with a texture or shape a set query (:func:`is_set_query`)
SET_WORDS = frozenset(("all", "every", "each", "objects", "things", "items"))
#: how ``locate`` answers a set query ("all red objects"): the GCMP decoder's boxes alone, the tower's
#: objects whose tags fit, or those plus the decoder's boxes that overlap none of them
SET_QUERIES = ("decoder", "tower", "union")
#: whether a by-name answer of the decoder is checked against the tower's tags ("tower") or not ("none")
VERIFY = ("none", "tower")


def is_set_query(query: str, parsed=None) -> bool:
    """Whether ``query`` asks for every object with some texture and / or shape and nothing else
    ("all red and yellow stripe objects", "every cross", "dark red objects"; not "the red block",
    nor "all objects", which asks for no texture or shape).

    >>> is_set_query("all red objects"), is_set_query("olive objects"), is_set_query("the red block")
    (True, True, False)
    >>> is_set_query("all objects"), is_set_query("all wobbly objects")
    (False, False)
    """
    q = parsed if parsed is not None else parse_query(query)
    words = set(normalise(query).split())
    return bool(words & SET_WORDS) and not q.unknown and bool(q.textures or q.shapes)


class GCMPPerceptor:
    """Boxes from the trained GCMP (see the module docstring)."""

    name = "gcmp"

    def __init__(self, model_dir: str | Path = "models/gcmp", threads: int | None = None, cache_images: int = 4,
                 set_queries: str = "tower", verify: str = "tower"):
        from pipelines.config import ROOT

        if set_queries not in SET_QUERIES:
            raise ValueError(f"gcmp perceptor: set_queries={set_queries!r}; valid: {list(SET_QUERIES)}")
        if verify not in VERIFY:
            raise ValueError(f"gcmp perceptor: verify={verify!r}; valid: {list(VERIFY)}")
        self.set_queries, self.verify = set_queries, verify

        p = Path(model_dir)
        self.model_dir = p if p.is_absolute() else ROOT / p
        self.threads = threads
        self.cache_images = cache_images
        self._model = None
        self._cache: OrderedDict[str, object] = OrderedDict()

    @property
    def model(self):
        if self._model is None:
            import torch

            from pipelines.config import ROOT
            from pipelines.models.gcmp import GCMP

            if self.threads:
                torch.set_num_threads(int(self.threads))
            self._model = GCMP.from_pretrained(self.model_dir, root=ROOT)
        return self._model

    def _cells(self, image: np.ndarray):
        from pipelines.models.vision import images_to_tensor

        key = hashlib.blake2b(np.ascontiguousarray(image).tobytes(), digest_size=16).hexdigest()
        if key in self._cache:
            self._cache.move_to_end(key)
            return self._cache[key]
        cells = self.model.encode_image(images_to_tensor(np.asarray(image)[..., :3]))
        self._cache[key] = cells
        while len(self._cache) > self.cache_images:
            self._cache.popitem(last=False)
        return cells

    def describe(self, image: np.ndarray, context: PerceptionContext | None = None) -> list[Detection]:
        """Every object the tower finds in ``image``, labelled "{texture} {shape}" from its heads,
        the most confident first; [] for a tower without dense heads (a published backbone)."""
        img = np.asarray(image) if image is not None else None
        if img is None or img.ndim != 3 or img.shape[-1] < 3:
            return []
        return [Detection(o.box, round(o.score, 4), describe(o.tags), None) for o in self._tower(img)]

    @property
    def tower_tags(self) -> bool:
        """Whether the vision tower has the dense texture / shape heads that name objects (the default
        profile's pretrained tower; a published backbone has none)."""
        tower = self.model.vision
        return bool(getattr(getattr(tower, "config", None), "classes", None)) and hasattr(tower, "dense_logits")

    def _tower(self, img: np.ndarray) -> list[TowerObject]:
        """The tower's objects in ``img`` (boxes in its pixels), the most confident first; [] without
        dense heads."""
        if not self.tower_tags:
            return []
        tower = self.model.vision
        classes = tower.config.classes
        import torch

        with torch.no_grad():
            logits = tower.dense_logits(self._cells(img))
        heads = {h: logits[h][0].cpu().numpy() for h in classes if h in logits}
        box = logits["box"][0].cpu().numpy() if "box" in logits else None
        objs = tower_objects(heads, box, classes, tower.grid, tower.config.stride)
        h, w = self.model.config.image_size
        sx, sy = img.shape[1] / w, img.shape[0] / h
        out = []
        for o in objs:
            x1, y1, x2, y2 = o.box
            b = (max(0.0, x1 * sx), max(0.0, y1 * sy), min(float(img.shape[1]), x2 * sx),
                 min(float(img.shape[0]), y2 * sy))
            out.append(TowerObject(b, o.score, o.tags, o.cells))
        return out

    def locate(self, image: np.ndarray, query: str, context: PerceptionContext | None = None) -> list[Detection]:
        if image is None or not isinstance(query, str) or not query.strip():
            return []
        img = np.asarray(image)
        if img.ndim != 3 or img.shape[-1] < 3:
            return []
        q = parse_query(query)
        if q.everything and not (q.textures or q.shapes or q.unknown):
            return self.describe(img, context)
        pred = self.model.predict(None, [query], cells=self._cells(img))[0]
        h, w = self.model.config.image_size
        sx, sy = img.shape[1] / w, img.shape[0] / h  # boxes back into this image's pixels
        dets = sorted((Detection((b[0] * sx, b[1] * sy, b[2] * sx, b[3] * sy), float(s), query, None)
                       for b, s in zip(pred.boxes, pred.scores, strict=True)), key=lambda d: -d.score)
        if not self.tower_tags:  # a published tower without dense heads: the decoder alone
            return dets
        if self.set_queries != "decoder" and is_set_query(query, q):
            return self._set_answer(img, q, query, dets)
        if self.verify == "tower" and q.textures and q.shapes and not q.unknown:
            return self._verified(img, q, query, dets)
        return dets

    def _verified(self, img: np.ndarray, q, query: str, dets: list[Detection]) -> list[Detection]:
        """A by-name query ("the red swirl cross") checked against the tower's tags: when exactly one
        object the tower finds carries the query's texture and shape and the decoder's best box does
        not cover it (IoU < 0.5), that object is the answer (``verify: tower``); the decoder's boxes are
        dropped (a by-name query means one object: two answers would read as an ambiguity)."""
        named = self._tagged(img, q)
        if len(named) != 1:
            return dets
        hit = Detection(named[0].box, named[0].score, query, None)
        if dets and box_iou(np.array([dets[0].box]), np.array([hit.box]))[0, 0] >= 0.5:
            return dets
        return [hit]

    def _set_answer(self, img: np.ndarray, q, query: str, dets: list[Detection]) -> list[Detection]:
        """A set query's answer ("all red objects"): every object the tower finds whose texture and
        shape tags satisfy the query (``set_queries: tower``), plus, with ``union``, the decoder's
        boxes that overlap none of them. The decoder was trained to point at one object far more
        often than at several, and misses members of a set (one of two on the same-texture task)."""
        members = [Detection(o.box, o.score, query, None) for o in self._tagged(img, q)]
        if self.set_queries == "union" and dets:
            if members:
                iou = box_iou(np.array([d.box for d in dets]), np.array([m.box for m in members]))
                members += [d for d, row in zip(dets, iou, strict=True) if row.max() < 0.3]
            else:
                members = list(dets)
        return members

    def _tagged(self, img: np.ndarray, q) -> list[TowerObject]:
        """The tower's objects whose texture and shape tags fit a parsed query (an empty constraint fits all)."""
        return [o for o in self._tower(img)
                if (not q.textures or o.tags.get("texture") in q.textures)
                and (not q.shapes or o.tags.get("shape") in q.shapes)]
