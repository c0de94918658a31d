"""The ground-truth perceptor: resolves text queries over the scene's object metadata.

A query names a texture, a shape, or both, in the prompt's words ("red swirl block",
"letter A", "the blue bowl"), a texture alone ("red swirl objects", "all red swirl
objects"), a shape alone ("all blocks", "bowls"), or everything ("all objects"). Articles and
quantifiers (the, a, all, every, any ...) and generic nouns (object, thing ...) are ignored;
catalogue ids ("red_swirl", "l_shaped_block") work too. A query with any other word
("purple elephant"), or with no texture, shape or "all" word, matches nothing. The boxes are
the world's ground-truth boxes carried by the :class:`PerceptionContext`.

Example:
    >>> from pipelines.perception.base import ObjectInfo, PerceptionContext
    >>> ctx = PerceptionContext(objects=(
    ...     ObjectInfo(0, "block", "red_swirl", "red swirl block", (10, 10, 20, 20)),
    ...     ObjectInfo(1, "bowl", "blue", "blue bowl", (40, 40, 80, 80)),
    ...     ObjectInfo(2, "letter_a", "red_swirl", "red swirl letter A", (90, 10, 99, 20))))
    >>> p = GroundTruthPerceptor()
    >>> [d.object_index for d in p.locate(None, "all red swirl objects", ctx)]
    [0, 2]
    >>> [d.label for d in p.locate(None, "the blue bowl", ctx)]
    ['blue bowl']
    >>> p.locate(None, "letter A", ctx)[0].object_index, p.locate(None, "purple elephant", ctx)
    (2, [])
    >>> parse_query("two red and blue stripe blocks")
    ParsedQuery(textures=('red_blue_stripe',), shapes=('block',), everything=False, unknown=('two',))
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import cache, lru_cache

import numpy as np

from pipelines.perception.base import Detection, PerceptionContext
from pipelines.sim import textures as tex
from pipelines.sim.shapes import SHAPES

#: words a query may contain that constrain nothing
STOPWORDS = frozenset("the a an all every everything each any some of object objects thing things item items one ones "
                      "that this these those".split())
#: words that, alone, mean "every object"
EVERYTHING = frozenset("all every everything object objects thing things item items".split())


def normalise(text: str) -> str:
    """Lower case, ``_`` and ``-`` as spaces, no punctuation, single spaces."""
    text = re.sub(r"[_\-]", " ", str(text).lower())
    text = re.sub(r"[^a-z0-9 ]", " ", text)
    return " ".join(text.split())


@lru_cache(maxsize=1)
def _texture_phrases() -> list[tuple[str, str]]:
    """(phrase, texture id), longest phrase first: display names and ids."""
    out = set()
    for name, t in tex.TEXTURES.items():
        out.add((normalise(t.display), name))
        out.add((normalise(name), name))
    return sorted(out, key=lambda p: (-len(p[0]), p[0]))


@lru_cache(maxsize=1)
def _shape_phrases() -> list[tuple[str, tuple[str, ...]]]:
    """(phrase, shape ids), longest first: display names, ids, their plurals, "letters"."""
    out: dict[str, set[str]] = {}
    for name, s in SHAPES.items():
        for base in {normalise(s.display), normalise(name)}:
            for phrase in (base, base + "s", base + "es"):
                out.setdefault(phrase, set()).add(name)
    letters = {n for n in SHAPES if n.startswith("letter_")}
    out.setdefault("letter", set()).update(letters)
    out.setdefault("letters", set()).update(letters)
    return sorted(((p, tuple(sorted(v))) for p, v in out.items()), key=lambda p: (-len(p[0]), p[0]))


@dataclass(frozen=True)
class ParsedQuery:
    """A query's constraints: texture ids, shape ids (empty = any), whether it says "all
    objects", and the words it did not understand."""

    textures: tuple[str, ...]
    shapes: tuple[str, ...]
    everything: bool
    unknown: tuple[str, ...]

    @property
    def meaningful(self) -> bool:
        """Whether the query constrains something and has no unknown word."""
        return not self.unknown and bool(self.textures or self.shapes or self.everything)


@cache
def phrase_pattern(phrase: str) -> re.Pattern:
    """The compiled whole-word pattern of a catalogue phrase (compiled once: the catalogue has more
    phrases than ``re``'s own cache holds, and recompiling them made every query cost ~0.2 s)."""
    return re.compile(rf"(^| ){re.escape(phrase)}( |$)")


def _take(text: str, phrase: str) -> tuple[str, bool]:
    if phrase not in text:  # most phrases: no regex at all
        return text, False
    pattern = phrase_pattern(phrase)
    if pattern.search(text):
        return " ".join(pattern.sub(" ", text, count=1).split()), True
    return text, False


def parse_query(query: str) -> ParsedQuery:
    """Split a query into texture and shape constraints (longest catalogue phrases first)."""
    text = normalise(query)
    textures: tuple[str, ...] = ()
    shapes: tuple[str, ...] = ()
    for phrase, name in _texture_phrases():
        text, hit = _take(text, phrase)
        if hit:
            textures = (name,)
            break
    for phrase, names in _shape_phrases():
        text, hit = _take(text, phrase)
        if hit:
            shapes = names
            break
    words = text.split()
    everything = any(w in EVERYTHING for w in words)
    unknown = tuple(w for w in words if w not in STOPWORDS)
    return ParsedQuery(textures, shapes, everything, unknown)


class GroundTruthPerceptor:
    """Answers queries from the context's per-object metadata (exact, for upper bounds).

    Only objects with a box in the image are candidates; detections come in the context's
    object order, each with score 1, the object's description as label and its index.
    """

    name = "ground_truth"
    #: the program API shows this perceptor the simulator's per-object metadata (no other perceptor)
    reads_metadata = True

    def locate(self, image: np.ndarray | None, query: str, context: PerceptionContext) -> list[Detection]:
        if not isinstance(query, str) or not query.strip():
            return []
        q = parse_query(query)
        if not q.meaningful:
            return []
        out = []
        for o in context.objects:
            if o.box is None or not np.all(np.isfinite(o.box)):
                continue
            if q.textures and o.texture not in q.textures:
                continue
            if q.shapes and o.shape not in q.shapes:
                continue
            out.append(Detection(tuple(float(v) for v in o.box), 1.0, o.description, o.index))
        return out
