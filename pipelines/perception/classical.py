"""The classical perceptor: colour and shape heuristics over the pixels (no ground truth, no learning).

The stand-in for the "detector + CLIP" baselines of RoboMP²'s Table 7. It reads the head noun
phrase of a referring expression (the first texture / colour phrase and the first shape phrase
of the catalogue's words, in the order they appear) and finds it in the image:

1. every pixel takes its nearest colour of a palette (the catalogue's plain and dark colours,
   plus the table's); pixels far from the table colour are foreground;
2. foreground connected components (after a small closing) are the object candidates;
3. a candidate's colour score is the share of its pixels of the query's base colour, or, for a
   patterned texture ("red swirl"), the overlap of its palette histogram with the texture's;
   its shape score comes from coarse descriptors (size, solidity, holes) against the shape
   word's family (large bases, hollow rings / frames, solid polygons, thin letters / crosses);
4. "all ..." / plural phrases return every good candidate, superlatives ("the leftmost red
   block") pick the extreme one, anything else the best one.

Relations ("to the left of ..."), ordinals and knowledge references are not understood: the
head phrase alone is matched, as a detector + CLIP pipeline would. That is the expected gap.

``describe(image)`` names every candidate in its own words, so that ``locate`` finds it again
on another image (the program API reads a prompt image this way): the catalogue texture whose
colour histogram overlaps the candidate's most, and the shape family's representative word
(:data:`FAMILY_WORD`: "block" for any solid shape, "cross" for any thin one ...). The words are
the heuristics' vocabulary, not the object's true name: a red triangle is a "red block" to it.

Example:
    >>> import numpy as np
    >>> img = np.zeros((128, 256, 3), np.uint8); img[:] = (198, 183, 158)
    >>> img[20:40, 30:50] = (220, 40, 40); img[60:80, 150:170] = (40, 80, 220)
    >>> p = ClassicalPerceptor()
    >>> [d.box for d in p.locate(img, "the blue block", None)]
    [(150.0, 60.0, 170.0, 80.0)]
    >>> len(p.locate(img, "all objects", None)), p.locate(img, "the green heart", None)
    (2, [])
    >>> [d.label for d in p.describe(img)]
    ['red block', 'blue block']
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from pipelines.perception.base import Detection, PerceptionContext
from pipelines.perception.ground_truth import _shape_phrases, _texture_phrases, normalise, parse_query, phrase_pattern
from pipelines.sim import textures as tex
from pipelines.sim.shapes import SHAPES

TABLE_RGB = (198, 183, 158)  # the rendered table (flat lighting: the texture colour itself)
TABLE_DISTANCE = 40.0  # RGB distance from the table's colour beyond which a pixel shows an object
PLURAL = frozenset("all every objects things items".split())
SUPERLATIVES = {"leftmost": (0, -1), "rightmost": (0, 1), "topmost": (1, -1), "bottommost": (1, 1)}
#: shape -> coarse family used by the descriptors
FAMILY = {**{n: "thin" for n in SHAPES if n.startswith("letter_")},
          "cross": "thin", "star": "thin", "flower": "thin", "l_shaped_block": "thin", "line": "thin",
          "three_sided_rectangle": "thin",
          "block": "solid", "shorter_block": "solid", "small_block": "solid", "triangle": "solid",
          "heart": "solid", "pentagon": "solid", "hexagon": "solid", "round": "solid", "diamond": "solid",
          "ring": "hollow", "frame": "hollow_base", "bowl": "base", "pan": "base", "container": "base",
          "square": "base", "pallet": "base"}

#: family -> the shape word :meth:`ClassicalPerceptor.describe` writes for it (a shape of that family)
FAMILY_WORD = {"thin": "cross", "solid": "block", "hollow": "ring", "base": "container", "hollow_base": "frame"}


@lru_cache(maxsize=1)
def palette() -> tuple[np.ndarray, tuple[str, ...]]:
    """(K, 3) RGB of the plain and dark catalogue colours + the table, and each one's base colour."""
    rgbs, names = [np.array(TABLE_RGB, dtype=np.float32)], ["table"]
    for name, t in tex.TEXTURES.items():
        if t.family in ("plain", "dark"):
            rgbs.append(np.asarray(tex.mean_rgb(name), dtype=np.float32) * 255)
            names.append(t.base_colour)
    return np.stack(rgbs), tuple(names)


def colour_names() -> tuple[str, ...]:
    """Base colours the palette knows, sorted."""
    return tuple(sorted(set(palette()[1]) - {"table"}))


def _nearest(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pal, _ = palette()
    d = ((rgb[..., None, :].astype(np.float32) - pal) ** 2).sum(-1)
    return d.argmin(-1), np.sqrt(d.min(-1))


def _colour_hist(labels: np.ndarray) -> np.ndarray:
    """Histogram over base colours (index by colour_names()) of palette labels."""
    _, names = palette()
    cn = colour_names()
    idx = np.array([cn.index(n) if n != "table" else -1 for n in names])
    c = idx[labels]
    c = c[c >= 0]
    h = np.bincount(c, minlength=len(cn)).astype(np.float64)
    return h / max(1.0, h.sum())


@lru_cache(maxsize=256)
def texture_hist(texture: str) -> np.ndarray:
    """The base-colour histogram of a catalogue texture's image."""
    img = tex.texture_image(texture, 32)
    lab, _ = _nearest(img.reshape(-1, 3))
    return _colour_hist(lab)


@dataclass(frozen=True)
class Candidate:
    """A foreground connected component with its colour histogram and shape descriptors."""

    box: tuple[float, float, float, float]
    area: int
    hist: np.ndarray
    solidity: float
    holes: float

    @property
    def size(self) -> float:
        x1, y1, x2, y2 = self.box
        return max(x2 - x1, y2 - y1)


def not_table(image: np.ndarray, distance: float = TABLE_DISTANCE) -> np.ndarray:
    """(H, W) bool: the pixels of an (H, W, 3) image farther than ``distance`` (RGB) from the table's
    colour, i.e. the pixels that show an object.

    >>> not_table(np.array([[TABLE_RGB, (255, 0, 0)]], np.uint8)).tolist()
    [[False, True]]
    """
    img = np.asarray(image)[..., :3].astype(np.float32)
    return np.sqrt(((img - np.asarray(TABLE_RGB, np.float32)) ** 2).sum(-1)) > distance


def candidates(image: np.ndarray, min_area: int = 12, fg_distance: float = TABLE_DISTANCE) -> list[Candidate]:
    """Foreground components of an (H, W, 3) image (see the module docstring)."""
    from scipy import ndimage

    img = np.asarray(image)[..., :3]
    labels, _ = _nearest(img.reshape(-1, 3))
    labels = labels.reshape(img.shape[:2])
    fg = (labels != 0) & not_table(img, fg_distance)
    fg = ndimage.binary_closing(fg, structure=np.ones((3, 3)), iterations=1)
    comp, n = ndimage.label(fg, structure=np.ones((3, 3)))
    out = []
    for k, sl in enumerate(ndimage.find_objects(comp), start=1):
        if sl is None:
            continue
        mask = comp[sl] == k
        area = int(mask.sum())
        if area < min_area:
            continue
        filled = ndimage.binary_fill_holes(mask)
        holes = float(filled.sum() - area) / max(1, area)
        solidity = area / max(1.0, _hull_area(mask))
        ys, xs = sl
        out.append(Candidate((float(xs.start), float(ys.start), float(xs.stop), float(ys.stop)), area,
                             _colour_hist(labels[sl][mask]), float(solidity), holes))
    return out


def _hull_area(mask: np.ndarray) -> float:
    """Area of the convex hull of the mask's pixel squares (their corners, so a full box = its pixel count)."""
    pts = np.argwhere(mask).astype(np.float64)
    if len(pts) < 3:
        return float(len(pts))
    corners = np.concatenate([pts + d for d in ((0, 0), (0, 1), (1, 0), (1, 1))])
    try:
        from scipy.spatial import ConvexHull

        return float(ConvexHull(corners).volume)
    except Exception:  # noqa: BLE001 - degenerate hulls
        return float(len(pts))


def shape_score(c: Candidate, shape: str) -> float:
    """How well the descriptors fit ``shape``'s family (0..1; unknown families 0.5)."""
    fam = FAMILY.get(shape, "")
    large = c.size >= 34
    if fam in ("base", "hollow_base"):
        s = 1.0 if large else 0.15
        if fam == "hollow_base":
            s *= 1.0 if c.holes > 0.2 else 0.5
        return s
    if large:
        return 0.2
    if fam == "hollow":
        return 1.0 if c.holes > 0.15 else 0.2
    if fam == "solid":
        return 1.0 if c.solidity > 0.85 and c.holes < 0.1 else 0.35
    if fam == "thin":
        return 1.0 if c.solidity <= 0.85 else 0.35
    return 0.5


def _family_score(c: Candidate, family: str) -> float:
    """:func:`shape_score` of the family's representative word (ties go to the earlier family)."""
    return shape_score(c, FAMILY_WORD[family])


@dataclass(frozen=True)
class HeadPhrase:
    """What the classical perceptor understood of a query."""

    colour: str | None         # base colour ("red")
    texture: str | None        # patterned / specific texture id ("red_swirl"), None for a plain colour word
    shape: str | None          # shape id (first of the phrase's ids)
    shapes: tuple[str, ...]    # every shape id the phrase may mean
    plural: bool
    superlative: str | None


def _first(text: str, phrases) -> tuple[int, str, object] | None:
    best = None
    for phrase, value in phrases:
        m = phrase_pattern(phrase).search(text) if phrase in text else None
        if m:
            key = (m.start(), -len(phrase))
            if best is None or key < best[0]:
                best = (key, phrase, value)
    return (best[0][0], best[1], best[2]) if best else None


def parse_head(query: str) -> HeadPhrase:
    """The head noun phrase of a referring expression (first colour / texture and shape words)."""
    text = normalise(query)
    t = _first(text, _texture_phrases())
    s = _first(text, _shape_phrases())
    colour = texture = None
    if t is not None:
        tx = tex.get_texture(str(t[2]))
        colour = tx.base_colour
        texture = None if tx.family == "plain" else tx.name
    shapes: tuple[str, ...] = tuple(s[2]) if s is not None else ()  # type: ignore[arg-type]
    words = text.split()
    plural = bool(set(words) & PLURAL) or (s is not None and s[1].endswith("s") and not s[1].endswith("ss")
                                           and s[1] not in {normalise(x.display) for x in SHAPES.values()})
    sup = next((w for w in words if w in SUPERLATIVES), None)
    return HeadPhrase(colour, texture, shapes[0] if shapes else None, shapes, plural, sup)


class ClassicalPerceptor:
    """Colour + shape heuristics (see the module docstring); ignores the context's ground truth."""

    name = "classical"

    def __init__(self, min_colour: float = 0.3, min_area: int = 12, fg_distance: float = TABLE_DISTANCE):
        self.min_colour, self.min_area, self.fg_distance = min_colour, min_area, fg_distance

    def describe(self, image: np.ndarray, context: PerceptionContext | None = None) -> list[Detection]:
        """Every candidate in ``image``, largest first, labelled in the heuristics' own words (see
        the module docstring): "{best-matching texture} {its shape family's word}"."""
        if image is None:
            return []
        out = []
        for c in sorted(candidates(image, self.min_area, self.fg_distance), key=lambda c: -c.area):
            texture, _ = max(((name, float(np.minimum(c.hist, texture_hist(name)).sum()))
                              for name in tex.TEXTURES), key=lambda kv: kv[1])
            family = max(FAMILY_WORD, key=lambda f: _family_score(c, f))
            out.append(Detection(c.box, 1.0, f"{tex.get_texture(texture).display} {FAMILY_WORD[family]}", None))
        return out

    def locate(self, image: np.ndarray, query: str, context: PerceptionContext | None = None) -> list[Detection]:
        if image is None or not isinstance(query, str) or not query.strip():
            return []
        q = parse_query(query)
        if q.everything and not (q.textures or q.shapes or q.unknown):  # "all objects": each in words
            return self.describe(image, context)                       # that locate finds again
        head = parse_head(query)
        cands = candidates(image, self.min_area, self.fg_distance)
        scored = []
        cn = colour_names()
        for c in cands:
            if head.texture is not None:
                col = float(np.minimum(c.hist, texture_hist(head.texture)).sum())
            elif head.colour is not None:
                col = float(c.hist[cn.index(head.colour)]) if head.colour in cn else 0.0
            else:
                col = 1.0
            if col < self.min_colour:
                continue
            shp = max((shape_score(c, s) for s in head.shapes), default=1.0)
            scored.append((col * shp, c))
        if not scored or (head.colour is None and not head.shapes and not head.plural and not head.superlative):
            return []
        scored.sort(key=lambda sc: -sc[0])
        best = scored[0][0]
        good = [(s, c) for s, c in scored if s >= 0.5 * best and s >= 0.25]
        if not good:
            return []
        if head.superlative:
            axis, sign = SUPERLATIVES[head.superlative]
            good = [max(good, key=lambda sc: sign * (sc[1].box[axis] + sc[1].box[axis + 2]) / 2)]
        elif not head.plural:
            good = good[:1]
        label = " ".join(x for x in (head.texture or head.colour, head.shape) if x) or "object"
        return [Detection(c.box, round(float(s), 4), label, None) for s, c in good]
