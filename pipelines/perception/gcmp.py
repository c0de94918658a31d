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
from pipelines.perception.ground_truth import parse_query
from pipelines.perception.tower_objects import describe, tower_objects


class GCMPPerceptor:
    """Boxes from the trained GCMP (see the module docstring)."""

    name = "gcmp"

    def __init__(self, model_dir: str | Path = "models/gcmp", threads: int | None = None, cache_images: int = 4):
        from pipelines.config import ROOT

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
        tower = self.model.vision
        classes = getattr(getattr(tower, "config", None), "classes", None)
        if not classes or not hasattr(tower, "dense_logits"):
            return []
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
            out.append(Detection(b, round(o.score, 4), describe(o.tags), None))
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
        dets = [Detection((b[0] * sx, b[1] * sy, b[2] * sx, b[3] * sy), float(s), query, None)
                for b, s in zip(pred.boxes, pred.scores, strict=True)]
        return sorted(dets, key=lambda d: -d.score)
