"""Perceptors behind one interface (:class:`~pipelines.perception.base.Perceptor`).

``make_perceptor(name, **kw)`` builds one by name: ``ground_truth`` (simulator metadata + a
keyword parser), ``classical`` (colour / shape heuristics over the pixels, the detector + CLIP
stand-in) and ``gcmp`` (the trained perceptor in models/gcmp, loaded on first use).

Example:
    >>> make_perceptor("ground_truth").name
    'ground_truth'
    >>> make_perceptor("nope")
    Traceback (most recent call last):
    ...
    KeyError: "unknown perceptor 'nope'; valid perceptors: ['classical', 'gcmp', 'ground_truth']"
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from pipelines.perception.base import Detection, ObjectInfo, PerceptionContext, Perceptor
from pipelines.perception.ground_truth import GroundTruthPerceptor


def _classical(**kw: Any) -> Perceptor:
    from pipelines.perception.classical import ClassicalPerceptor

    return ClassicalPerceptor(**kw)


def _gcmp(**kw: Any) -> Perceptor:
    from pipelines.perception.gcmp import GCMPPerceptor

    return GCMPPerceptor(**kw)


#: name -> factory(**kw) -> Perceptor
PERCEPTORS: dict[str, Callable[..., Perceptor]] = {
    "classical": _classical,
    "gcmp": _gcmp,
    "ground_truth": GroundTruthPerceptor,
}


def make_perceptor(name: str, **kw: Any) -> Perceptor:
    """The perceptor registered as ``name``, built with ``kw``; unknown names list the valid."""
    if name not in PERCEPTORS:
        raise KeyError(f"unknown perceptor {name!r}; valid perceptors: {sorted(PERCEPTORS)}")
    return PERCEPTORS[name](**kw)


__all__ = ["PERCEPTORS", "Detection", "GroundTruthPerceptor", "ObjectInfo", "PerceptionContext", "Perceptor",
           "make_perceptor"]
