"""What a top camera can tell of a catalogue shape: its footprint's area and the shapes it cannot tell apart.

A perceptor that reads pixels knows an object by its box and its name; the catalogue's parts say how much
table the named shape covers from above at scale 1 (:func:`footprint_area`), so the object's pixels give
its scale, and so its height (objects are scaled uniformly), and which shapes share one outline from
above (:func:`top_view_twins`: a block and a shorter block). The program API uses both for perceptors
without metadata.

Example:
    >>> round(footprint_area("block") * 1e4, 1), sorted(top_view_twins("shorter_block"))
    (49.0, ['block', 'shorter_block'])
"""

from __future__ import annotations

import math
from functools import cache

import numpy as np

from pipelines.sim.shapes import SHAPES, get_shape


def footprint_area(name: str, resolution: float = 0.001) -> float:
    """Area (m^2) the shape ``name`` covers seen from above at scale 1: the union of its parts' outlines
    (collision-free marks included), rasterised at ``resolution`` metres. A uniformly scaled object
    covers ``scale ** 2`` times this, which lets a pixel perceptor read an object's scale, and so its
    height, off its footprint (:meth:`pipelines.planning.api.ProgramAPI._pixel_height`).

    >>> round(footprint_area("block"), 4)  # 7 cm x 7 cm
    0.0049
    >>> footprint_area("letter_t") < footprint_area("block") < footprint_area("bowl")
    True
    """
    return _footprint_area(name, float(resolution))


@cache
def _footprint_area(name: str, resolution: float) -> float:
    parts = get_shape(name).parts(1.0)
    reach = max(math.hypot(p.pos[0], p.pos[1]) + max(math.hypot(p.size[0], p.size[1]), p.size[0],
                                                        max((math.hypot(*v) for v in p.polygon), default=0.0))
                for p in parts)
    n = int(math.ceil(reach / resolution)) + 1
    g = (np.arange(-n, n) + 0.5) * resolution
    X, Y = np.meshgrid(g, g)
    cover = np.zeros(X.shape, bool)
    for p in parts:
        c, sn = math.cos(p.yaw), math.sin(p.yaw)
        u, v = (X - p.pos[0]) * c + (Y - p.pos[1]) * sn, -(X - p.pos[0]) * sn + (Y - p.pos[1]) * c
        if p.kind == "box":
            cover |= (np.abs(u) <= p.size[0]) & (np.abs(v) <= p.size[1])
        elif p.kind == "cylinder":
            cover |= u ** 2 + v ** 2 <= p.size[0] ** 2
        else:  # convex polygon, counter-clockwise: inside every edge's left half-plane
            inside = np.ones(X.shape, bool)
            poly = p.polygon
            for (x0, y0), (x1, y1) in zip(poly, poly[1:] + poly[:1], strict=True):
                inside &= (x1 - x0) * (v - y0) - (y1 - y0) * (u - x0) >= 0
            cover |= inside
    return float(cover.sum()) * resolution ** 2


def top_view_twins(name: str) -> frozenset[str]:
    """The dragged and base shapes (``name`` included) whose outline seen from above at scale 1 is
    exactly ``name``'s: a top camera cannot tell them apart (a block and a shorter block differ only
    in height), so a perceptor reading the top image names either for the other. Special shapes (kit
    holes, which copy the dragged outlines, ...) have no twins.

    >>> sorted(top_view_twins("block")), sorted(top_view_twins("heart"))
    (['block', 'shorter_block'], ['heart'])
    """
    return _twins().get(name, frozenset({name}))


@cache
def _twins() -> dict[str, frozenset[str]]:
    outlines: dict[tuple, set[str]] = {}
    for n, sh in SHAPES.items():
        if sh.kind == "special":
            continue
        key = tuple(sorted((p.kind, tuple(round(v, 6) for v in p.size[:2]), tuple(round(v, 6) for v in p.pos[:2]),
                            round(p.yaw, 6), tuple((round(x, 6), round(y, 6)) for x, y in p.polygon))
                           for p in sh.parts(1.0)))
        outlines.setdefault(key, set()).add(n)
    return {n: frozenset(group) for group in outlines.values() for n in group}

