"""The classical perceptor (colour / shape heuristics over pixels) on rendered scenes."""

from __future__ import annotations

import numpy as np
import pytest

from pipelines.models.gcmp import box_iou
from pipelines.perception.base import ObjectInfo, PerceptionContext
from pipelines.perception.classical import ClassicalPerceptor, parse_head
from pipelines.sim.world import ObjectInstance, World

OBJECTS = [("block", "red", 0.40, -0.30), ("bowl", "blue", 0.55, 0.25), ("letter_a", "green", 0.65, -0.05),
           ("heart", "yellow", 0.35, 0.10), ("block", "purple_polka_dot", 0.60, -0.35)]


@pytest.fixture(scope="module")
def scene():
    w = World([ObjectInstance(s, t, x=x, y=y) for s, t, x, y in OBJECTS])
    try:
        w.settle()
        return w.render("top"), w.boxes("top")
    finally:
        w.close()


def _best_iou(dets, box) -> float:
    return float(box_iou(np.array([d.box for d in dets]), np.array([box])).max()) if dets else 0.0


@pytest.mark.parametrize("query, index", [("the red block", 0), ("the blue bowl", 1), ("the green letter A", 2),
                                          ("the yellow heart", 3), ("the purple polka dot block", 4)])
def test_finds_a_named_coloured_object(scene, query, index):
    img, boxes = scene
    dets = ClassicalPerceptor().locate(img, query, PerceptionContext())
    assert len(dets) == 1, dets
    assert _best_iou(dets, boxes[index]) > 0.5


def test_ignores_the_context_ground_truth(scene):
    img, boxes = scene
    lie = PerceptionContext(objects=(ObjectInfo(0, "block", "red", "red block", (0.0, 0.0, 5.0, 5.0)),))
    dets = ClassicalPerceptor().locate(img, "the red block", lie)
    assert _best_iou(dets, boxes[0]) > 0.5


def test_plural_and_superlative_and_misses(scene):
    img, boxes = scene
    p = ClassicalPerceptor()
    assert len(p.locate(img, "all objects")) == len(OBJECTS)
    assert p.locate(img, "the orange cross") == []
    assert p.locate(img, "") == [] and p.locate(None, "the red block") == []
    # "the leftmost object": smallest box centre x
    left = p.locate(img, "the leftmost object")
    want = int(np.argmin((boxes[:, 0] + boxes[:, 2]) / 2))
    assert _best_iou(left, boxes[want]) > 0.5


def test_head_phrase_parsing():
    h = parse_head("the red swirl block to the left of the blue bowl")
    assert (h.colour, h.texture, h.shape, h.plural) == ("red", "red_swirl", "block", False)
    h = parse_head("all blue objects")
    assert (h.colour, h.texture, h.shape, h.plural) == ("blue", None, None, True)
    assert parse_head("the rightmost heart").superlative == "rightmost"
