"""The perceptor interface: find the objects a text query names in an image.

A :class:`Perceptor` answers ``locate(image, query, context)`` with :class:`Detection` s:
boxes in pixels of the image it was given (the top camera's, or a prompt asset's, which is
rendered from the same camera), each with a score, a label (the object's text description
as the perceptor names it) and, when the perceptor knows it, the index of the object in the
scene's per-object metadata. The program API (:mod:`pipelines.planning.api`) turns
detections into objects and table positions with the camera model.

:class:`PerceptionContext` carries what a perceptor may legitimately use besides the image:

* ``camera``: which camera took the image ("top" for scenes and prompt assets);
* ``segmentation``: the observation's per-pixel object index (-1 = background), when the
  image has one (the current top image; prompt assets have none);
* ``objects``: the per-object metadata of what the image shows (VIMA's observation gives
  name, texture and pose per object; we add the shape, the description, the ground-truth
  box and the world bounds). These are ground truth: only the ground-truth perceptor reads them,
  learned and classical perceptors must use the pixels alone (the program API gives them an
  empty context: only a perceptor with ``reads_metadata = True`` sees the metadata).

Example:
    >>> import numpy as np
    >>> ctx = PerceptionContext(objects=(ObjectInfo(0, "block", "red", "red block", (10, 20, 30, 40)),))
    >>> ctx.object(0).description, ctx.object(5)
    ('red block', None)
    >>> Detection((10.0, 20.0, 30.0, 40.0), 1.0, "red block", 0).centre
    (20.0, 30.0)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

Box = tuple[float, float, float, float]  # x1, y1, x2, y2 in pixels (x = column, y = row)


@dataclass(frozen=True)
class Detection:
    """One located object: ``box`` [x1, y1, x2, y2] in image pixels, ``score`` in [0, 1],
    ``label`` (its description, e.g. "red swirl block") and ``object_index`` (its index in
    the scene's per-object metadata, or None when the perceptor cannot know it)."""

    box: Box
    score: float
    label: str
    object_index: int | None = None

    @property
    def centre(self) -> tuple[float, float]:
        """Box centre (u, v) in pixels."""
        x1, y1, x2, y2 = self.box
        return ((x1 + x2) / 2, (y1 + y2) / 2)


@dataclass(frozen=True)
class ObjectInfo:
    """Ground-truth metadata of one object an image shows.

    ``shape`` / ``texture`` are catalogue ids ("letter_a", "red_swirl"), ``description``
    the prompt's words for it ("red swirl letter A"), ``box`` its amodal box in the image
    (None when outside it), ``pose`` (x, y, z, yaw) in the table frame (z = its bottom), and
    ``aabb`` its world-aligned bounds (x_min, y_min, z_min, x_max, y_max, z_max) in metres
    (empty when unknown).
    """

    index: int
    shape: str
    texture: str
    description: str
    box: Box | None = None
    pose: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    aabb: tuple[float, ...] = ()


@dataclass(frozen=True)
class PerceptionContext:
    """What a perceptor may use besides the image (see the module docstring)."""

    camera: str = "top"
    segmentation: np.ndarray | None = field(default=None, compare=False, repr=False)
    objects: tuple[ObjectInfo, ...] = ()

    def object(self, index: int) -> ObjectInfo | None:
        """The metadata of object ``index``, or None when the image does not show it."""
        for o in self.objects:
            if o.index == index:
                return o
        return None


@runtime_checkable
class Perceptor(Protocol):
    """Finds what a text query names in an image."""

    name: str

    # Optional: ``describe(image, context) -> list[Detection]``, every object the image shows,
    # each labelled so that ``locate`` finds it again (the program API reads prompt images with it
    # and falls back to ``locate(image, "all objects", context)``); ``reads_metadata = True`` to be
    # given the simulator's metadata (the ground truth only).

    def locate(self, image: np.ndarray, query: str, context: PerceptionContext) -> list[Detection]:
        """Detections of every object ``query`` names in ``image`` (H, W, 3 uint8), best
        first; [] when nothing matches or the query means nothing to the perceptor."""
        ...
