"""The ground-truth perceptor's query language and the perceptor registry."""

from __future__ import annotations

import pytest

from pipelines.perception import PERCEPTORS, make_perceptor
from pipelines.perception.base import ObjectInfo, PerceptionContext, Perceptor
from pipelines.perception.ground_truth import parse_query

CTX = PerceptionContext(objects=(
    ObjectInfo(0, "block", "red_swirl", "red swirl block", (10, 10, 20, 20)),
    ObjectInfo(1, "bowl", "blue", "blue bowl", (40, 40, 80, 80)),
    ObjectInfo(2, "letter_a", "red_swirl", "red swirl letter A", (90, 10, 99, 20)),
    ObjectInfo(3, "block", "dark_red", "dark red block", (100, 10, 110, 20)),
    ObjectInfo(4, "l_shaped_block", "red", "red L-shaped block", (120, 10, 130, 20)),
    ObjectInfo(5, "block", "red", "red block", None),  # not in the image
))


@pytest.mark.parametrize("query, expected", [
    ("red swirl block", [0]),
    ("the blue bowl", [1]),
    ("letter A", [2]),
    ("a letter a", [2]),
    ("red swirl objects", [0, 2]),
    ("all red swirl objects", [0, 2]),
    ("all blocks", [0, 3]),
    ("blocks", [0, 3]),
    ("dark red block", [3]),
    ("red objects", [4]),
    ("L-shaped block", [4]),
    ("l_shaped_block", [4]),
    ("red_swirl", [0, 2]),
    ("letters", [2]),
    ("all objects", [0, 1, 2, 3, 4]),
    ("everything", [0, 1, 2, 3, 4]),
    ("", []),
    ("   ", []),
    ("the", []),
    ("purple elephant", []),
    ("red swirl elephant", []),
    ("green block", []),
])
def test_queries(query, expected):
    dets = make_perceptor("ground_truth").locate(None, query, CTX)
    assert [d.object_index for d in dets] == expected
    for d in dets:
        info = CTX.object(d.object_index)
        assert d.label == info.description and d.box == tuple(float(v) for v in info.box) and d.score == 1.0


def test_parse_query_reports_unknown_words():
    q = parse_query("put the red block over there")
    assert q.textures == ("red",) and q.shapes == ("block",) and not q.meaningful
    assert set(q.unknown) == {"put", "over", "there"}


def test_registry():
    p = make_perceptor("ground_truth")
    assert isinstance(p, Perceptor) and p.name == "ground_truth"
    with pytest.raises(KeyError, match="valid perceptors: \\['classical', 'gcmp', 'ground_truth'\\]"):
        make_perceptor("gcmp_typo")
    assert {"ground_truth", "classical", "gcmp"} <= set(PERCEPTORS)
    assert make_perceptor("classical").name == "classical"
    assert make_perceptor("gcmp", model_dir="/nonexistent").name == "gcmp"  # loads lazily, on first locate
