"""Ground a demonstration's sub-instructions in the current episode, through the two instructions.

MultiReAct's demonstration shows the same task on *another seed*: other block colours, another
source and target peg, another shape to pack. Its captions ("move the small cyan disk to the left
peg") are the right procedure with the wrong arguments; followed word for word they score almost
nothing even when every caption is exact (measured on ravens with the demonstration's own expert
sub-instructions: 0-20 per task, 100 with this grounding on four of the seven tasks; see the
closing note of the MultiReAct issue). The paper's LLM planner does this step in its head. The
offline planner does it with :func:`ground`, deterministically:

1. Both instructions are cut into *entity chunks* - colours and shapes (the suites' own names,
   longest first: "dark purple", "letter E hole"), runs of place words ("bottom left", "middle") -
   and plain words.
2. When the two instructions share a template (the same chunk kinds and the same plain words, a
   plural ``s`` aside), the k-th entity of the demonstration's instruction maps to the k-th entity
   of this episode's ("pyramid: the blue, cyan and green blocks ..." -> "the red, cyan and green
   blocks ..." maps blue -> red). A one-word place shared by mapped places follows their shared word
   (align the rope from the "bottom left" to the "bottom right" corner -> "top left" / "bottom left":
   the "bottom" side becomes the "left" side), and a closed class of one-word places is completed when
   exactly one value is left on each side (towers of hanoi names two of the three pegs).
3. Every caption is rewritten with the mapping, all at once (a swap stays a swap). A colour the
   mapping does not know is dropped: it names one of the demonstration's objects, which this episode
   may not have ("move the small disk ..." is right; "the small cyan disk" may name nothing).
   A pickable shape the mapping does not know, when the demonstration's instruction names exactly
   one pickable shape, is that shape misnamed ("put the letter V in the brown box" of "pack the
   cross ...": the demonstration moves the cross), so it becomes that shape's image (``snapped``).
   Likewise a colour the mapping does not know, when it is the only such colour in the captions and the
   demonstration's instruction names exactly one colour no caption names, is that colour misnamed
   ("push the cyan blocks into the yellow zone" of "... cyan blocks into the blue square": the zone's
   colour is the one the instruction gives and the captions miss), so it becomes that colour's image.
   Before that, a pattern whose first word is a colour the instruction names ("green polka dot" of "the
   green blocks": the tower's nearest texture for a plain green block) is that colour; after it, a caption
   that gives one colour to two things ("the yellow blocks into the yellow zone") when the instruction
   gives it to one of them ("the yellow blocks into the gray square") and leaves exactly one colour unsaid
   gives the other thing that colour (measured on the saved captions of the 20 ``multireact_cap``
   separating-piles episodes: 7 -> 18 grounded to the episode's own instruction; no other task's
   grounding changed). A place the mapping does not know is snapped the same way, corners first, then sides
   and pegs: the one unknown place of the captions becomes the one place of the demonstration's instruction
   (or the side its corners share) that no caption names ("put the other end at the top right corner" of
   "... from the bottom left corner to the bottom right corner": the other end goes to the bottom right;
   measured on the saved captions of the 20 ``multireact_cap`` align-rope episodes: corners and side right
   2 -> 4 of 20; no other task's grounding changed). Other shapes and places it does not know stay as
   they are.

Instructions that do not share a template leave the captions unchanged (``aligned`` false).

Example:
    >>> caps = ["move the small cyan disk to the left peg", "move the medium yellow disk to the middle peg"]
    >>> g = ground(caps, "move the tower from the right peg to the left peg",
    ...            "move the tower from the left peg to the middle peg")
    >>> g.sub_instructions
    ['move the small disk to the middle peg', 'move the medium disk to the right peg']
    >>> g.aligned, g.mapping["place: middle"]
    (True, 'right')
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache

__all__ = ["PLACE_WORDS", "Grounding", "chunks", "ground", "pickable_shapes", "singular"]

#: words that name a place on the table or in a structure ("bottom left corner", "the left peg")
PLACE_WORDS = frozenset({"left", "right", "middle", "center", "centre", "top", "bottom", "upper", "lower",
                         "front", "back"})
_TOKEN = re.compile(r"[A-Za-z0-9][\w'-]*|[^\w\s]")


@lru_cache(maxsize=1)
def _names() -> tuple[tuple[tuple[str, ...], str], ...]:
    """(words, kind) of every colour / texture and shape name the suites can say, longest first."""
    from pipelines.planning.rewriter import suite_vocabulary

    v = suite_vocabulary()
    named = [(tuple(t.split()), "colour") for t in v.textures] + [(tuple(s.split()), "shape") for s in v.shapes
                                                                  if s not in ("object", "objects")]
    return tuple(sorted(named, key=lambda x: -len(x[0])))


def chunks(text: str) -> list[tuple[str, str]]:
    """``text`` as (kind, phrase) chunks: ``colour``, ``shape``, ``place`` (a run of place words) or ``word``.

    >>> chunks("put the gray letter E in the top left corner.")
    [('word', 'put'), ('word', 'the'), ('colour', 'gray'), ('shape', 'letter E'), ('word', 'in'), \
('word', 'the'), ('place', 'top left'), ('word', 'corner'), ('word', '.')]
    """
    words = _TOKEN.findall(str(text))
    out: list[tuple[str, str]] = []
    i = 0
    while i < len(words):
        for name, kind in _names():
            got = tuple(words[i:i + len(name)])
            if got == name or (kind == "shape" and got[:-1] == name[:-1] and got[-1:] == (name[-1] + "s",)):
                out.append((kind, " ".join(got)))  # a shape may be plural ("blocks")
                i += len(name)
                break
        else:
            if words[i].lower() in PLACE_WORDS:
                j = i
                while j < len(words) and words[j].lower() in PLACE_WORDS:
                    j += 1
                out.append(("place", " ".join(words[i:j])))
                i = j
            else:
                out.append(("word", words[i]))
                i += 1
    return out


def _same_word(a: str, b: str) -> bool:
    a, b = a.lower(), b.lower()
    return a == b or a == b + "s" or b == a + "s"


@dataclass(frozen=True)
class Grounding:
    """What :func:`ground` did: the rewritten ``sub_instructions``, whether the two instructions shared a
    template (``aligned``), the entity ``mapping`` ("kind: demo phrase" -> episode phrase) and the colours
    it ``dropped``."""

    sub_instructions: list[str]
    aligned: bool
    mapping: dict[str, str] = field(default_factory=dict)
    dropped: list[str] = field(default_factory=list)
    reason: str = ""
    snapped: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        return {"aligned": self.aligned, "mapping": dict(self.mapping), "dropped": list(self.dropped),
                "snapped": list(self.snapped), "reason": self.reason}


def _entity_map(demo_instruction: str, instruction: str) -> tuple[dict[tuple[str, str], str] | None, str]:
    a, b = chunks(demo_instruction), chunks(instruction)
    if [k for k, _ in a] != [k for k, _ in b]:
        return None, "the two instructions do not share a template (their entities differ in kind or number)"
    m: dict[tuple[str, str], str] = {}
    for (kind, x), (_, y) in zip(a, b, strict=True):
        if kind == "word" or (kind == "shape" and x != y and _same_word(x, y)):  # "blocks" / "block" alike
            if not _same_word(x, y):
                return None, f"the two instructions do not share a template ({x!r} vs {y!r})"
            continue
        if m.get((kind, x), y) != y:
            return None, f"the demonstration's {kind} {x!r} stands for both {m[(kind, x)]!r} and {y!r}"
        m[(kind, x)] = y
    return m, ""


def _shared_places(m: dict[tuple[str, str], str], sentences: Sequence[str]) -> None:
    """Map an unmapped one-word place that is the one word shared by two or more mapped places to the one
    word their images share: "bottom" of "bottom left" -> "top left" and "bottom right" -> "bottom left"
    becomes "left" (the side that joins the two corners)."""
    multi = {x: y for (kind, x), y in m.items() if kind == "place" and len(x.split()) > 1}
    for s in sentences:
        for kind, x in chunks(s):
            if kind != "place" or len(x.split()) != 1 or ("place", x) in m:
                continue
            runs = [r for r in multi if x in r.split()]
            if len(runs) < 2 or set.intersection(*(set(r.split()) for r in runs)) != {x}:
                continue
            image = set.intersection(*(set(multi[r].split()) for r in runs))
            if len(image) == 1:
                m[("place", x)] = image.pop()


def _complete_places(m: dict[tuple[str, str], str], sentences: Sequence[str]) -> None:
    """Map the one unmapped one-word place to the one unused one, when the mapping already covers the others
    of that class (the places the demonstration mentions)."""
    seen = {x for s in sentences for kind, x in chunks(s) if kind == "place" and len(x.split()) == 1}
    dom = {x for (kind, x) in m if kind == "place" and len(x.split()) == 1}
    if not dom:
        return
    image = {y for (kind, x), y in m.items() if kind == "place" and len(x.split()) == 1}
    free_from, free_to = seen - dom, (seen | dom) - image
    if len(free_from) == 1 and len(free_to) == 1:
        m[("place", free_from.pop())] = free_to.pop()


@lru_cache(maxsize=1)
def pickable_shapes() -> frozenset[str]:
    """Display names of the shapes that can be picked (``kind == "dragged"``: blocks, letters, ...).

    >>> "block" in pickable_shapes(), "bowl" in pickable_shapes()
    (True, False)
    """
    from pipelines.sim.shapes import SHAPES

    return frozenset(s.display for s in SHAPES.values() if s.kind == "dragged")


def singular(phrase: str) -> str:
    """A pickable shape's plural as its name ("blocks" -> "block"); any other phrase as it is.

    >>> singular("blocks"), singular("bowls"), singular("cross")
    ('block', 'bowls', 'cross')
    """
    pick = pickable_shapes()
    return phrase[:-1] if phrase not in pick and phrase.endswith("s") and phrase[:-1] in pick else phrase


def _snap_target(m: dict[tuple[str, str], str]) -> str | None:
    """The image of the one pickable shape the demonstration's instruction names (None: none or several)."""
    named = {singular(x): singular(y) for (kind, x), y in m.items()
             if kind == "shape" and singular(x) in pickable_shapes()}
    return next(iter(named.values())) if len(named) == 1 else None


def _snap_one(m: dict[tuple[str, str], str], sentences: Sequence[str], kind: str,
              keep: Callable[[str], bool] = lambda x: True) -> str | None:
    """The one ``kind`` word of ``sentences`` (among those ``keep`` accepts) the mapping does not know, mapped to
    the image of the one such word of the demonstration's instruction that no sentence names (None, and ``m``
    unchanged, unless both are unique)."""
    said = {x for s in sentences for k, x in chunks(s) if k == kind and keep(x)}
    unknown = {x for x in said if (kind, x) not in m}
    unused = {x for (k, x) in m if k == kind and keep(x) and x not in said}
    if len(unknown) != 1 or len(unused) != 1:
        return None
    x = unknown.pop()
    m[(kind, x)] = m[(kind, unused.pop())]
    return x


def _snap_colour(m: dict[tuple[str, str], str], sentences: Sequence[str]) -> str | None:
    """The one colour of ``sentences`` the mapping does not know, mapped to the image of the one colour of the
    demonstration's instruction that no sentence names (:func:`_snap_one`)."""
    return _snap_one(m, sentences, "colour")


def _demo_sides(m: dict[tuple[str, str], str]) -> list[str]:
    """The one word shared by the demonstration's multi-word places, when there is one ("bottom" of "from the
    bottom left corner to the bottom right corner": the side that joins them), as a sentence of its own."""
    multi = [set(x.split()) for (kind, x) in m if kind == "place" and len(x.split()) > 1]
    shared = set.intersection(*multi) if len(multi) >= 2 else set()
    return list(shared) if len(shared) == 1 else []


def _snap_places(m: dict[tuple[str, str], str], sentences: Sequence[str]) -> list[str]:
    """:func:`_snap_one` for places, once for multi-word places (corners), then for one-word places (sides,
    pegs): the one unknown place of ``sentences`` becomes the one place of the demonstration's instruction (or
    its side) that no sentence names. Returns the places snapped."""
    snapped = (_snap_one(m, sentences, "place", lambda x, multi=multi: (len(x.split()) > 1) == multi)
               for multi in (True, False))
    return [x for x in snapped if x is not None]


def _join(parts: Sequence[tuple[str, str]]) -> str:
    return re.sub(r" ([,.;:!?])", r"\1", " ".join(x for _, x in parts))


def _base_colours(m: dict[tuple[str, str], str], sentences: Sequence[str]) -> tuple[list[str], list[str]]:
    """Each patterned colour the mapping does not know whose first word is a colour the demonstration's
    instruction names, and no other word a colour ("green polka dot", "blue swirl": a block of the instruction's
    green seen as the texture nearest to it), becomes that colour. Returns (the sentences, the textures)."""
    known = {x for (kind, x) in m if kind == "colour"}
    out, done = [], []
    for s in sentences:
        parts = []
        for kind, x in chunks(s):
            head, rest = x.split()[0], " ".join(x.split()[1:])
            if (kind == "colour" and ("colour", x) not in m and head in known and rest
                    and not any(k == "colour" for k, _ in chunks(rest))):
                parts.append((kind, head))
                done.append(x)
            else:
                parts.append((kind, x))
        out.append(_join(parts))
    return out, done


def _bound_nouns(parts: Sequence[tuple[str, str]]) -> list[tuple[int, str, str]]:
    """(index, colour, the noun after it) of every colour chunk followed by a shape or a word."""
    return [(i, x, parts[i + 1][1]) for i, (kind, x) in enumerate(parts[:-1])
            if kind == "colour" and parts[i + 1][0] in ("shape", "word")]


def _rebind_colours(m: dict[tuple[str, str], str], sentences: Sequence[str], demo_instruction: str
                    ) -> tuple[list[str], list[str]]:
    """A sentence that gives one colour to two different things ("push the yellow blocks into the yellow
    zone") when the demonstration's instruction gives that colour to one of them ("yellow blocks") and names
    exactly one colour no sentence says ("the gray square"): the other thing's colour is that one. Returns
    (the sentences, the colours rebound)."""
    binding = {x: n for _, x, n in _bound_nouns(chunks(demo_instruction)) if ("colour", x) in m}
    said = {x for s in sentences for kind, x in chunks(s) if kind == "colour"}
    unsaid = {x for (kind, x) in m if kind == "colour" and x not in said}
    if len(unsaid) != 1:
        return list(sentences), []
    spare = unsaid.pop()
    out, done = [], []
    for s in sentences:
        parts = chunks(s)
        bound = _bound_nouns(parts)
        for i, x, n in bound:
            own = binding.get(x)
            if (own is not None and not _same_word(n, own)
                    and any(x2 == x and _same_word(n2, own) for _, x2, n2 in bound)):
                parts[i] = ("colour", spare)
                done.append(x)
        out.append(_join(parts))
    return out, done


def ground(sub_instructions: Sequence[str], demo_instruction: str | None, instruction: str) -> Grounding:
    """The demonstration's ``sub_instructions`` rewritten for this episode (see the module docstring).

    >>> ground(["put the gray flower in the brown box"], "pack the flower in the brown box",
    ...        "pack the cross in the brown box").sub_instructions
    ['put the cross in the brown box']
    >>> ground(["push the cyan blocks into the yellow zone"], "push the pile of cyan blocks into the blue square",
    ...        "push the pile of red blocks into the green square").sub_instructions
    ['push the red blocks into the green zone']
    >>> ground(["put the red block on the left"], "stack the blocks", "sort the blocks").aligned
    False
    """
    subs = [str(s) for s in sub_instructions]
    if not demo_instruction:
        return Grounding(subs, False, reason="the demonstration came without its instruction")
    m, why = _entity_map(str(demo_instruction), str(instruction))
    if m is None:
        return Grounding(subs, False, reason=why)
    _shared_places(m, [*subs, *_demo_sides(m)])
    _complete_places(m, [*subs, str(demo_instruction)])
    places = _snap_places(m, subs)
    snap = _snap_target(m)
    subs, textures = _base_colours(m, subs)
    colour = _snap_colour(m, subs)
    subs, rebound = _rebind_colours(m, subs, str(demo_instruction))
    out, dropped, snapped = [], [], [*places, *textures, *rebound, *([colour] if colour is not None else [])]
    for s in subs:
        parts = []
        for kind, x in chunks(s):
            if (kind, x) in m:
                parts.append(m[(kind, x)])
            elif kind == "colour":
                dropped.append(x)
            elif kind == "shape" and snap is not None and singular(x) in pickable_shapes():
                parts.append(snap if singular(x) == x else snap + "s")
                if singular(x) != snap:
                    snapped.append(x)
            else:
                parts.append(x)
        out.append(re.sub(r" ([,.;:!?])", r"\1", " ".join(parts)))
    return Grounding(out, True, {f"{k}: {x}": y for (k, x), y in m.items()}, sorted(set(dropped)),
                     snapped=sorted(set(snapped)))
