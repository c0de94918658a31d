"""The object catalogue: VIMA-style shapes built from MuJoCo primitives and convex prisms.

Every shape is a list of :class:`Part` (boxes, cylinders and convex prisms) in the object's
own frame: origin at the centre of its footprint on the table, z up, and the shape's "up" in a
top-camera image along +x. Letters are built from strokes, containers from a base plus walls
(hollow: a placed object rests inside on the base), flat bases (square, pallet) are low slabs.

Example:
    >>> from pipelines.sim.shapes import get_shape, shape_names
    >>> len(shape_names()) >= 24
    True
    >>> bowl = get_shape("bowl")
    >>> bowl.kind, bowl.hollow, bowl.profile
    ('base', True, 'round')
    >>> [p.kind for p in get_shape("cross").parts(1.0)]
    ['box', 'box']
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

PartKind = Literal["box", "cylinder", "prism"]


@dataclass(frozen=True)
class Part:
    """One geom of a shape, in the object frame (metres, radians).

    box: ``size`` = half extents (hx, hy, hz); cylinder: ``size`` = (radius, half height);
    prism: ``polygon`` = convex 2D outline (counter-clockwise) and ``size[2]`` = half height.
    ``collide`` False makes a purely visual mark (e.g. the sweep boundary line).
    """

    kind: PartKind
    size: tuple[float, float, float]
    pos: tuple[float, float, float]
    yaw: float = 0.0
    polygon: tuple[tuple[float, float], ...] = ()
    collide: bool = True


@dataclass(frozen=True)
class Shape:
    """A catalogue entry.

    Attributes:
        name: snake_case id used in configs and metadata.
        display: how a prompt names it ("L-shaped block").
        kind: "dragged" (can be picked), "base" (container / target) or "special".
        extent: nominal full size (x, y, z) in metres at scale 1.
        symmetry: rotational symmetry period in degrees (360 = none, 0 = any angle).
        profile: "square" / "round" for the same_shape task, None when neither fits.
        hollow: a container whose inside holds a placed object.
        build: scale -> parts.
        affords: knowledge-table tags ("hold water", "serve food" ...) used by refexp.
    """

    name: str
    display: str
    kind: Literal["dragged", "base", "special"]
    extent: tuple[float, float, float]
    symmetry: float
    profile: str | None
    build: Callable[[float], list[Part]] = field(repr=False, compare=False)
    hollow: bool = False
    affords: tuple[str, ...] = ()

    def parts(self, scale: float = 1.0) -> list[Part]:
        """The shape's parts at ``scale`` (1.0 = nominal size)."""
        return self.build(scale)

    @property
    def asymmetric(self) -> bool:
        """True when a rotation of the object is visible (rotation tasks need this)."""
        return self.symmetry == 360.0


# ---------------------------------------------------------------------------- builders


def _stroke(a: tuple[float, float], b: tuple[float, float], half: float, thick: float,
            height: float) -> Part:
    """A box joining letter-plane points a and b (u right, v up in [-1, 1]^2).

    Letter-plane (u, v) maps to the object frame as x = v, y = -u, so that the letter reads
    upright in the top camera (image up = +x, image right = -y).
    """
    (u0, v0), (u1, v1) = a, b
    x0, y0, x1, y1 = v0 * half, -u0 * half, v1 * half, -u1 * half
    length = math.hypot(x1 - x0, y1 - y0)
    return Part("box", (length / 2 + thick / 2, thick / 2, height / 2),
                ((x0 + x1) / 2, (y0 + y1) / 2, height / 2), math.atan2(y1 - y0, x1 - x0))


def _polyline(points: list[tuple[float, float]]) -> list[tuple[tuple[float, float], tuple[float, float]]]:
    return list(zip(points[:-1], points[1:], strict=True))


_LETTERS: dict[str, list[tuple[tuple[float, float], tuple[float, float]]]] = {
    "A": [((-0.8, -1), (0, 1)), ((0, 1), (0.8, -1)), ((-0.4, -0.1), (0.4, -0.1))],
    "E": [((-0.7, -1), (-0.7, 1)), ((-0.7, 1), (0.7, 1)), ((-0.7, 0), (0.5, 0)),
          ((-0.7, -1), (0.7, -1))],
    "G": _polyline([(0.9 * math.cos(math.radians(a)), 0.9 * math.sin(math.radians(a)))
                    for a in (40, 90, 140, 180, 220, 270, 320)]
                   + [(0.75, 0.0)]) + [((0.75, 0.0), (0.15, 0.0))],
    "M": _polyline([(-0.8, -1), (-0.8, 1), (0, 0), (0.8, 1), (0.8, -1)]),
    "T": [((-0.8, 1), (0.8, 1)), ((0, 1), (0, -1))],
    "V": _polyline([(-0.8, 1), (0, -1), (0.8, 1)]),
    "R": _polyline([(-0.7, -1), (-0.7, 1), (0.35, 1), (0.7, 0.7), (0.7, 0.3), (0.35, 0),
                    (-0.7, 0)]) + [((0.0, 0.0), (0.7, -1))],
}


def _letter(char: str) -> Callable[[float], list[Part]]:
    def build(s: float) -> list[Part]:
        return [_stroke(a, b, 0.04 * s, 0.014 * s, 0.03 * s) for a, b in _LETTERS[char]]
    return build


def _regular(n: int, r: float, phase: float = 0.0) -> tuple[tuple[float, float], ...]:
    return tuple((r * math.cos(phase + 2 * math.pi * k / n), r * math.sin(phase + 2 * math.pi * k / n))
                 for k in range(n))


def _prism(poly: tuple[tuple[float, float], ...], height: float,
           pos: tuple[float, float] = (0.0, 0.0)) -> Part:
    return Part("prism", (0.0, 0.0, height / 2), (pos[0], pos[1], height / 2), 0.0, poly)


def _box(hx: float, hy: float, hz: float, x: float = 0.0, y: float = 0.0, z: float | None = None,
         yaw: float = 0.0, collide: bool = True) -> Part:
    return Part("box", (hx, hy, hz), (x, y, hz if z is None else z), yaw, (), collide)


def _cyl(r: float, hz: float, x: float = 0.0, y: float = 0.0, z: float | None = None) -> Part:
    return Part("cylinder", (r, hz, 0.0), (x, y, hz if z is None else z))


def _ring_wall(radius: float, thick: float, height: float, n: int, z0: float) -> list[Part]:
    seg = 2 * math.pi * radius / n * 0.55 + thick / 2
    return [_box(thick / 2, seg, height / 2, radius * math.cos(a), radius * math.sin(a),
                 z0 + height / 2, a)
            for a in (2 * math.pi * k / n for k in range(n))]


def _block(s: float) -> list[Part]:
    return [_box(0.035 * s, 0.035 * s, 0.02 * s)]


def _shorter_block(s: float) -> list[Part]:
    return [_box(0.035 * s, 0.035 * s, 0.011 * s)]


def _small_block(s: float) -> list[Part]:
    return [_box(0.014 * s, 0.014 * s, 0.014 * s)]


def _cross(s: float) -> list[Part]:
    return [_box(0.04 * s, 0.013 * s, 0.015 * s), _box(0.013 * s, 0.04 * s, 0.015 * s)]


def _l_block(s: float) -> list[Part]:
    # a vertical bar on the left and a foot to the right (letter-plane), like an "L"
    return [_stroke((-0.5, 1), (-0.5, -1), 0.04 * s, 0.025 * s, 0.03 * s),
            _stroke((-0.5, -0.7), (0.8, -0.7), 0.04 * s, 0.025 * s, 0.03 * s)]


def _triangle(s: float) -> list[Part]:
    return [_prism(_regular(3, 0.045 * s), 0.03 * s)]


def _pentagon(s: float) -> list[Part]:
    return [_prism(_regular(5, 0.04 * s), 0.03 * s)]


def _hexagon(s: float) -> list[Part]:
    return [_prism(_regular(6, 0.04 * s), 0.03 * s)]


def _diamond(s: float) -> list[Part]:
    return [_prism(((0.045 * s, 0.0), (0.0, 0.028 * s), (-0.045 * s, 0.0), (0.0, -0.028 * s)),
                   0.03 * s)]


def _round(s: float) -> list[Part]:
    return [_cyl(0.038 * s, 0.015 * s)]


def _ring(s: float) -> list[Part]:
    return _ring_wall(0.03 * s, 0.014 * s, 0.025 * s, 10, 0.0)


def _star(s: float) -> list[Part]:
    r_in, r_out, h = 0.017 * s, 0.045 * s, 0.03 * s
    core = _regular(5, r_in, math.pi / 5)
    parts = [_prism(core, h)]
    for k in range(5):
        a = 2 * math.pi * k / 5
        tri = (core[(k - 1) % 5], (r_out * math.cos(a), r_out * math.sin(a)), core[k])
        parts.append(_prism(tri if _ccw(tri) > 0 else tri[::-1], h))
    return parts


def _ccw(poly: tuple[tuple[float, float], ...]) -> float:
    return sum(x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in zip(poly, poly[1:] + poly[:1], strict=True))


def _heart(s: float) -> list[Part]:
    # two lobes (toward +x = image up) and a point (toward -x)
    h = 0.015 * s
    return [_cyl(0.021 * s, h, 0.012 * s, 0.018 * s), _cyl(0.021 * s, h, 0.012 * s, -0.018 * s),
            _prism(((0.016 * s, 0.037 * s), (-0.04 * s, 0.0), (0.016 * s, -0.037 * s)), 2 * h)]


def _flower(s: float) -> list[Part]:
    h = 0.015 * s
    return [_cyl(0.02 * s, h)] + [_cyl(0.017 * s, h, 0.026 * s * math.cos(a), 0.026 * s * math.sin(a))
                                  for a in (2 * math.pi * k / 5 + math.pi / 2 for k in range(5))]


def _bowl(s: float) -> list[Part]:
    return [_cyl(0.085 * s, 0.004)] + _ring_wall(0.082 * s, 0.008, 0.045 * s, 18, 0.0)


def _pan(s: float) -> list[Part]:
    return ([_cyl(0.085 * s, 0.004)] + _ring_wall(0.082 * s, 0.008, 0.02 * s, 18, 0.0)
            + [_box(0.012 * s, 0.05 * s, 0.008, 0.0, -0.13 * s, 0.012 * s)])


def _frame(s: float) -> list[Part]:
    o, w, hz = 0.09 * s, 0.008 * s, 0.006
    return [_box(o, w, hz, 0, o - w), _box(o, w, hz, 0, -(o - w)),
            _box(w, o - 2 * w, hz, o - w, 0), _box(w, o - 2 * w, hz, -(o - w), 0)]


def _container(s: float) -> list[Part]:
    o, w, hz = 0.09 * s, 0.005, 0.025 * s
    return [_box(o, o, 0.003), _box(o, w, hz, 0, o - w), _box(o, w, hz, 0, -(o - w)),
            _box(w, o - 2 * w, hz, o - w, 0), _box(w, o - 2 * w, hz, -(o - w), 0)]


def _square(s: float) -> list[Part]:
    return [_box(0.08 * s, 0.08 * s, 0.002)]


def _pallet(s: float) -> list[Part]:
    hx, hy = 0.09 * s, 0.075 * s
    runners = [_box(hx, 0.01, 0.006, 0, y) for y in (-hy + 0.01, 0.0, hy - 0.01)]
    boards = [_box(0.022 * s, hy, 0.003, x, 0, 0.015) for x in (-0.066 * s, -0.022 * s, 0.022 * s,
                                                                 0.066 * s)]
    return runners + boards


def _line(s: float) -> list[Part]:
    return [_box(0.006, 0.2 * s, 0.001, collide=False)]


def _three_sided_rectangle(s: float) -> list[Part]:
    # open toward -x (toward the robot), so a push along +x enters it
    hx, hy, w, hz = 0.07 * s, 0.11 * s, 0.006, 0.015
    return [_box(w, hy, hz, hx - w, 0), _box(hx, w, hz, 0, hy - w), _box(hx, w, hz, 0, -(hy - w))]


# ---------------------------------------------------------------------------- ravens (CLIPort family)
def _stand(s: float) -> list[Part]:
    # the pyramid's base: a low slab, three block widths long (along the object's y)
    return [_box(0.045 * s, 0.1 * s, 0.004)]


PEG_SPACING = 0.14  # m between the three pegs of the towers-of-hanoi stand (along its y)


def _peg_stand(s: float) -> list[Part]:
    # a board with three upright pegs; the disks (rings) slide over them
    board = _box(0.06 * s, 0.22 * s, 0.005)
    return [board] + [_cyl(0.007, 0.06, 0.0, y * s, 0.01 + 0.06) for y in (-PEG_SPACING, 0.0, PEG_SPACING)]


def _disk(s: float) -> list[Part]:
    # towers-of-hanoi: a flat ring whose hole (radius 0.014 m at every size) fits over a peg;
    # the outer radius grows with the scale, so a bigger disk always holds a smaller one
    r_in, r_out, hz = 0.014, 0.03 * s, 0.01
    mid, thick = (r_in + r_out) / 2, r_out - r_in
    # 8 wall segments: stacked disks touch box to box and contacts dominate the step; 12 segments
    # made hanoi's oracle episodes several times slower (`python -m pipelines.bench sim` measures it)
    return _ring_wall(mid, thick, 2 * hz, 8, 0.0)


def _kit(s: float) -> list[Part]:
    # assembling-kits: a thin board; the holes are separate flat marks resting through it
    return [_box(0.07 * s, 0.25 * s, 0.001)]


def _hole(name: str) -> Callable[[float], list[Part]]:
    """A flat, non-colliding copy of a dragged shape's outline: a kit's hole for that shape."""
    def build(s: float) -> list[Part]:
        out = []
        for p in SHAPES[name].parts(s):
            hz = 0.002
            size = (p.size[0], p.size[1], hz) if p.kind != "cylinder" else (p.size[0], hz, 0.0)
            if p.kind == "prism":
                size = (0.0, 0.0, hz)
            out.append(Part(p.kind, size, (p.pos[0], p.pos[1], hz), p.yaw, p.polygon, collide=False))
        return out
    return build


def _zone(s: float) -> list[Part]:
    # separating-piles: a square outline on the table (visual only: blocks slide over it)
    o, w = 0.075 * s, 0.004
    return [_box(o, w, 0.001, 0, o - w, collide=False), _box(o, w, 0.001, 0, -(o - w), collide=False),
            _box(w, o, 0.001, o - w, 0, collide=False), _box(w, o, 0.001, -(o - w), 0, collide=False)]


def _three_sided_square(s: float) -> list[Part]:
    # align-rope: three sides of a square drawn on the table, open toward -x (visual only)
    o, w = 0.09 * s, 0.004
    return [_box(o, w, 0.001, 0, o - w, collide=False), _box(o, w, 0.001, 0, -(o - w), collide=False),
            _box(w, o, 0.001, o - w, 0, collide=False)]


def _bead(s: float) -> list[Part]:
    # one link of a rope (beads are chained by the world's tethers): a flat pellet, so that a
    # pull at its mid-height (where the tethers join it) slides it instead of rolling it over
    return [_cyl(0.008 * s, 0.004 * s)]


def _entry(name: str, display: str, kind: str, extent: tuple[float, float, float], symmetry: float,
           profile: str | None, build: Callable[[float], list[Part]], hollow: bool = False,
           affords: tuple[str, ...] = ()) -> Shape:
    return Shape(name, display, kind, extent, symmetry, profile, build, hollow, affords)  # type: ignore[arg-type]


SHAPES: dict[str, Shape] = {s.name: s for s in [
    *[_entry(f"letter_{c.lower()}", f"letter {c}", "dragged", (0.08, 0.08, 0.03), 360.0, None, _letter(c))
      for c in "AEGMTVR"],
    _entry("block", "block", "dragged", (0.07, 0.07, 0.04), 90.0, "square", _block,
           affords=("build with", "stack")),
    _entry("shorter_block", "shorter block", "dragged", (0.07, 0.07, 0.022), 90.0, "square",
           _shorter_block, affords=("build with", "stack")),
    _entry("cross", "cross", "dragged", (0.08, 0.08, 0.03), 90.0, "square", _cross),
    _entry("triangle", "triangle", "dragged", (0.07, 0.08, 0.03), 120.0, "square", _triangle),
    _entry("flower", "flower", "dragged", (0.08, 0.08, 0.03), 72.0, "round", _flower,
           affords=("decorate",)),
    _entry("heart", "heart", "dragged", (0.07, 0.08, 0.03), 360.0, "round", _heart,
           affords=("give as a gift",)),
    _entry("ring", "ring", "dragged", (0.074, 0.074, 0.025), 0.0, "round", _ring,
           affords=("wear on a finger",)),
    _entry("pentagon", "pentagon", "dragged", (0.08, 0.08, 0.03), 72.0, "round", _pentagon),
    _entry("l_shaped_block", "L-shaped block", "dragged", (0.08, 0.08, 0.03), 360.0, "square",
           _l_block, affords=("build with",)),
    _entry("diamond", "diamond", "dragged", (0.09, 0.056, 0.03), 180.0, "square", _diamond,
           affords=("wear as jewellery",)),
    _entry("hexagon", "hexagon", "dragged", (0.08, 0.08, 0.03), 60.0, "round", _hexagon),
    _entry("round", "round", "dragged", (0.076, 0.076, 0.03), 0.0, "round", _round,
           affords=("roll",)),
    _entry("star", "star", "dragged", (0.09, 0.09, 0.03), 72.0, "round", _star,
           affords=("decorate",)),
    _entry("bowl", "bowl", "base", (0.18, 0.18, 0.045), 0.0, "round", _bowl, hollow=True,
           affords=("hold water", "serve food", "hold things")),
    _entry("pan", "pan", "base", (0.18, 0.31, 0.02), 360.0, "round", _pan, hollow=True,
           affords=("cook food", "serve food", "hold things")),
    _entry("frame", "frame", "base", (0.18, 0.18, 0.012), 90.0, "square", _frame, hollow=True,
           affords=("hang on a wall", "mark a place")),
    _entry("container", "container", "base", (0.18, 0.18, 0.05), 90.0, "square", _container,
           hollow=True, affords=("hold water", "hold things", "store things")),
    _entry("square", "square", "base", (0.16, 0.16, 0.004), 90.0, "square", _square,
           affords=("mark a place",)),
    _entry("pallet", "pallet", "base", (0.18, 0.15, 0.018), 180.0, "square", _pallet,
           affords=("carry loads", "store things")),
    _entry("small_block", "small block", "special", (0.028, 0.028, 0.028), 90.0, "square",
           _small_block),
    _entry("line", "line", "special", (0.012, 0.4, 0.002), 180.0, None, _line),
    _entry("three_sided_rectangle", "three-sided rectangle", "special", (0.14, 0.22, 0.03), 360.0,
           None, _three_sided_rectangle),
    _entry("stand", "stand", "special", (0.09, 0.2, 0.008), 180.0, "square", _stand),
    _entry("peg_stand", "peg stand", "special", (0.12, 0.44, 0.13), 180.0, None, _peg_stand),
    _entry("disk", "disk", "special", (0.06, 0.06, 0.02), 0.0, "round", _disk),
    _entry("kit", "kit", "special", (0.14, 0.5, 0.002), 180.0, None, _kit),
    _entry("zone", "zone", "special", (0.15, 0.15, 0.002), 90.0, None, _zone),
    _entry("three_sided_square", "three-sided square", "special", (0.18, 0.18, 0.002), 360.0, None,
           _three_sided_square),
    _entry("bead", "bead", "special", (0.016, 0.016, 0.008), 0.0, "round", _bead),
]}
# a kit hole for every dragged shape (assembling-kits)
SHAPES.update({f"hole_{n}": _entry(f"hole_{n}", f"{s.display} hole", "special", (s.extent[0], s.extent[1], 0.004),
                                   s.symmetry, s.profile, _hole(n))
               for n, s in list(SHAPES.items()) if s.kind == "dragged"})


def shape_names(kind: str | None = None) -> list[str]:
    """All shape ids in catalogue order, optionally only one kind ("dragged", "base", "special")."""
    return [n for n, s in SHAPES.items() if kind is None or s.kind == kind]


def get_shape(name: str) -> Shape:
    """The shape called ``name``; an unknown name raises KeyError naming the close matches."""
    try:
        return SHAPES[name]
    except KeyError:
        close = difflib.get_close_matches(name, SHAPES, n=3)
        raise KeyError(f"unknown shape {name!r}; did you mean {close}? valid: {sorted(SHAPES)}") from None
