"""Instruction rewriter: a task instruction -> an atomic-action template.

RAMP's fine reranker compares templates, not surface text, so "Put the red swirl block
into the blue bowl." and "Put the {dragged} into the {base}." must both become
"Put the {object1} into the {object2}.". Two rewriters share one interface:

- :class:`OfflineRewriter` masks vocabulary spans (shapes, textures, extra words) and
  bracketed placeholders deterministically;
- :class:`LLMRewriter` asks an LLM with the paper's soft template (Scene / Description /
  Example / Instruction) and falls back to the offline rewriter on an empty reply.

Example::

    >>> from pipelines.planning.rewriter import OfflineRewriter, Vocabulary
    >>> rw = OfflineRewriter(Vocabulary(shapes=["block", "bowl"], textures=["red swirl", "blue"]))
    >>> rw.rewrite("Put the red swirl block into the blue bowl.")
    'Put the {object1} into the {object2}.'
    >>> rw.rewrite("Rearrange to this <scene> then put the {dragged} into it.")
    'Rearrange to this {scene} then put the {object1} into it.'
"""

from __future__ import annotations

import re
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

from pipelines.planning.llm import LLMBackend, Message

__all__ = [
    "DEFAULT_VOCABULARY",
    "LLMRewriter",
    "OfflineRewriter",
    "RewriteResult",
    "Rewriter",
    "Vocabulary",
    "normalize_placeholders",
]

# {dragged}, { base_obj }, <scene>: the slot forms VIMA-style prompts and templates use.
_PLACEHOLDER = r"\{\s*(?P<brace>[A-Za-z_][\w-]*)\s*\}|<\s*(?P<angle>[A-Za-z_][\w-]*)\s*>"


@dataclass(frozen=True)
class Vocabulary:
    """Words the offline rewriter masks as objects.

    Attributes:
        shapes: object nouns, multi-word allowed ("L-shaped block", "pan").
        textures: colours and patterns ("red", "red swirl", "polka dot").
        extra: any other spans to treat as object mentions.
    """

    shapes: list[str]
    textures: list[str]
    extra: list[str] = field(default_factory=list)

    def terms(self) -> list[str]:
        """All terms, deduplicated case-insensitively, longest first (so longest match wins)."""
        seen: dict[str, str] = {}
        for term in [*self.shapes, *self.textures, *self.extra]:
            norm = " ".join(term.split())
            if norm:
                seen.setdefault(norm.lower(), norm)
        return sorted(seen.values(), key=lambda t: (-len(t), t.lower()))


#: A stand-in VIMA-Bench-style vocabulary for when no task suite supplies one (CLI,
#: quick experiments). The suite's own vocabulary is authoritative; pass it instead.
DEFAULT_VOCABULARY = Vocabulary(
    shapes=[
        "bowl", "block", "shorter block", "small block", "L-shaped block", "pan", "pallet",
        "frame", "container", "ring", "round", "star", "heart", "hexagon", "pentagon",
        "triangle", "diamond", "cross", "flower", "square", "three-sided rectangle", "line",
        "letter A", "letter E", "letter G", "letter M", "letter R", "letter T", "letter V",
    ],
    textures=[
        "red", "green", "blue", "yellow", "purple", "pink", "cyan", "olive", "orange",
        "white", "brown", "gray", "grey", "swirl", "stripe", "paisley", "polka dot",
        "checkerboard", "tiger", "leopard", "granite", "rainbow", "wooden", "plastic",
        "metal", "magma", "tiles",
    ],
)


@dataclass(frozen=True)
class RewriteResult:
    """A template and what each of its slots stood for.

    Attributes:
        template: e.g. "Put the {object1} into the {object2}.".
        slots: slot name -> the original span, e.g. {"object1": "red swirl block",
            "object2": "{base}"} (placeholders keep their brackets).
    """

    template: str
    slots: dict[str, str]


class Rewriter(ABC):
    """Turns an instruction into an atomic-action template."""

    @abstractmethod
    def rewrite(self, instruction: str) -> str:
        """Return the template for ``instruction``."""

    def describe(self) -> str:
        """A short name for results tables."""
        return type(self).__name__


#: nouns that name an object only with a texture or shape word before them ("the red object")
GENERIC_NOUNS = frozenset({"object", "objects"})


class OfflineRewriter(Rewriter):
    """Deterministic rewriter: masks vocabulary spans and bracketed placeholders.

    Rules, applied left to right in one pass:

    - ``{name}`` / ``<name>`` placeholders become ``{objectN}``; names starting with
      "scene" become ``{scene}`` (a second distinct one ``{scene2}``, ...);
    - vocabulary terms match case-insensitively, longest first, on word boundaries
      (hyphens count as part of a word, so "L-shaped block" is one term), with an
      optional plural "s"/"es";
    - terms separated only by whitespace merge into one object ("red swirl" + "block");
    - a generic noun (:data:`GENERIC_NOUNS`) left on its own is not masked ("all objects");
    - the same placeholder or the same span (case-insensitive) keeps the same slot.
    """

    def __init__(self, vocabulary: Vocabulary | None = None) -> None:
        self.vocabulary = vocabulary or Vocabulary(shapes=[], textures=[])
        terms = self.vocabulary.terms()
        alternatives = [_PLACEHOLDER]
        if terms:
            words = "|".join(r"\s+".join(map(re.escape, t.split())) for t in terms)
            alternatives.append(rf"(?<![\w-])(?P<term>(?:{words})(?:e?s)?)(?![\w-])")
        self._pattern = re.compile("|".join(alternatives), re.IGNORECASE)

    def describe(self) -> str:
        return f"offline ({len(self.vocabulary.terms())} vocabulary terms)"

    def rewrite(self, instruction: str) -> str:
        """Return the template, e.g. "Put the {object1} into the {object2}."."""
        return self.rewrite_spans(instruction).template

    def rewrite_spans(self, instruction: str) -> RewriteResult:
        """Return the template together with the span each slot replaced."""
        spans = self._spans(instruction)
        slot_of: dict[tuple[str, str], str] = {}
        slots: dict[str, str] = {}
        n_objects = n_scenes = 0
        out: list[str] = []
        cursor = 0
        for start, end, key in spans:
            if key not in slot_of:
                if key[0] == "scene":
                    n_scenes += 1
                    slot_of[key] = "scene" if n_scenes == 1 else f"scene{n_scenes}"
                else:
                    n_objects += 1
                    slot_of[key] = f"object{n_objects}"
                slots[slot_of[key]] = instruction[start:end]
            out.append(instruction[cursor:start])
            out.append("{" + slot_of[key] + "}")
            cursor = end
        out.append(instruction[cursor:])
        return RewriteResult(template="".join(out), slots=slots)

    def _spans(self, text: str) -> list[tuple[int, int, tuple[str, str]]]:
        """(start, end, identity key) of every slot span, adjacent terms merged."""
        spans: list[tuple[int, int, tuple[str, str]]] = []
        for m in self._pattern.finditer(text):
            name = m.group("brace") or m.group("angle")
            if name:
                kind = "scene" if name.lower().startswith("scene") else "placeholder"
                spans.append((m.start(), m.end(), (kind, name.lower())))
                continue
            prev = spans[-1] if spans else None
            if prev and prev[2][0] == "term" and not text[prev[1]:m.start()].strip():
                start = prev[0]
                spans[-1] = (start, m.end(), ("term", " ".join(text[start:m.end()].lower().split())))
            else:
                spans.append((m.start(), m.end(), ("term", " ".join(m.group(0).lower().split()))))
        # a generic noun on its own ("rearrange objects to ...", "all objects with ...") names no object:
        # masking it made "Rearrange objects to this setup" read like "Put the {object1} ..." to the reranker
        return [s for s in spans if not (s[2][0] == "term" and s[2][1] in GENERIC_NOUNS)]


def normalize_placeholders(template: str) -> str:
    """Rename a template's placeholders to the rewriter's canonical slots.

    >>> normalize_placeholders("Put the {dragged} into the {base}.")
    'Put the {object1} into the {object2}.'
    """
    return _PLACEHOLDERS_ONLY.rewrite(template)


_PLACEHOLDERS_ONLY = OfflineRewriter()


# Fixed worked examples for the soft template; they show the slot conventions.
SOFT_TEMPLATE_EXAMPLES: tuple[tuple[str, str], ...] = (
    ("Put the red swirl block into the blue bowl.", "Put the {object1} into the {object2}."),
    ("Rotate the green L-shaped block 120 degrees.", "Rotate the {object1} 120 degrees."),
    ("Rearrange to this <scene> and then restore.", "Rearrange to this {scene} and then restore."),
    (
        "Put all objects with the same texture as the yellow pan into it.",
        "Put all objects with the same texture as {object1} into it.",
    ),
)

SOFT_TEMPLATE_DESCRIPTION = (
    "Rewrite the instruction into an atomic-action template: replace every concrete "
    "object mention (its colour, texture and shape words together) with a placeholder "
    "{object1}, {object2}, ... numbered in order of appearance, reuse the same placeholder "
    "for the same object, write scene references as {scene}, and keep every other word. "
    "Answer with the template only, on one line."
)


class LLMRewriter(Rewriter):
    """The paper's soft-template rewriter, answered by an LLM backend.

    The prompt has four sections: Scene (a text description, optionally with images),
    Description (what to do), Example (fixed worked examples) and Instruction. The first
    non-empty line of the reply is the template; an empty reply falls back to
    ``fallback`` (an :class:`OfflineRewriter` over :data:`DEFAULT_VOCABULARY` by default).
    Backend errors propagate: a broken endpoint should be seen, not hidden.
    """

    def __init__(
        self,
        backend: LLMBackend,
        fallback: Rewriter | None = None,
        scene: str = "A tabletop with objects of various shapes and textures.",
        examples: tuple[tuple[str, str], ...] = SOFT_TEMPLATE_EXAMPLES,
    ) -> None:
        self.backend = backend
        self.fallback = fallback or OfflineRewriter(DEFAULT_VOCABULARY)
        self.scene = scene
        self.examples = examples

    def describe(self) -> str:
        return f"llm ({self.backend.describe()})"

    def build_messages(self, instruction: str) -> list[Message]:
        """The soft-template prompt for ``instruction`` as chat messages."""
        example_lines = "\n".join(f"Instruction: {a}\nTemplate: {b}" for a, b in self.examples)
        text = (
            f"Scene:\n{self.scene}\n\n"
            f"Description:\n{SOFT_TEMPLATE_DESCRIPTION}\n\n"
            f"Example:\n{example_lines}\n\n"
            f"Instruction:\n{instruction}\nTemplate:"
        )
        return [Message("user", text)]

    def rewrite(self, instruction: str) -> str:
        """Ask the backend; the first non-empty reply line is the template."""
        reply = self.backend.complete(self.build_messages(instruction))
        line = _first_line(reply)
        return line if line else self.fallback.rewrite(instruction)


def _first_line(reply: str) -> str:
    for raw in (reply or "").splitlines():
        line = raw.strip().strip("`").strip()
        # Models often echo the label from the prompt.
        line = re.sub(r"^(template|output|answer)\s*:\s*", "", line, flags=re.IGNORECASE)
        line = line.strip().strip('"').strip("'").strip()
        if line:
            return line
    return ""


def suite_vocabulary() -> Vocabulary:
    """The rewriter's vocabulary: every shape and texture name the suites can say.

    >>> v = suite_vocabulary(); "red" in v.textures and "L-shaped block" in v.shapes
    True
    """
    from pipelines.sim import textures as tex
    from pipelines.sim.shapes import SHAPES

    shapes = sorted({s.display for s in SHAPES.values()} | {"object", "objects"})
    textures = sorted({tex.get_texture(t).display for t in tex.texture_names()})
    return Vocabulary(shapes=shapes, textures=textures)
