"""Shared by the program-API and pixel-perception tests: the ground-truth perceptor and one that answers
from the ground truth without object indices (the ``episode`` fixture is in tests/conftest.py)."""

from __future__ import annotations

from pipelines.perception import make_perceptor
from pipelines.perception.base import Detection, PerceptionContext

GT = make_perceptor("ground_truth")


class BoxesOnly:
    """The ground truth's boxes and labels, but no object indices (like a learned detector)."""

    name = "boxes_only"
    reads_metadata = True  # it answers from the simulator's metadata, only hiding the indices

    def locate(self, image, query, context: PerceptionContext) -> list[Detection]:
        return [Detection(d.box, d.score, d.label, None) for d in GT.locate(image, query, context)]
