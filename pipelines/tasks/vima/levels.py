"""The `vima` suite's level schema (L1-L4), built from ``conf/suite/vima.yaml``.

L1 / L2 draw seen shapes with the two seen texture pools (swapped at L2), L3 held-out shapes
and textures, L4 four tasks never seen in training; the README's "Levels" table documents it.

Example:
    >>> from pipelines.tasks.suite import load_suite
    >>> s = load_suite("vima")
    >>> s.level_names()
    ['L1', 'L2', 'L3', 'L4']
    >>> len(s.level("L1").tasks), len(s.level("L3").tasks), len(s.level("L4").tasks)
    (13, 12, 4)
    >>> "letter_r" in s.level("L3").dragged_shapes and "letter_r" not in s.level("L1").dragged_shapes
    True
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from pipelines.sim import textures as tex
from pipelines.sim.shapes import shape_names
from pipelines.tasks.base import Level


def build_levels(cfg: Mapping[str, Any], tasks: Sequence[str], source: str) -> dict[str, Any]:
    """Levels and held-out lists of the vima schema; errors name ``source`` and the bad field."""
    held_s = tuple(cfg.get("heldout_shapes", []))
    held_t = tuple(cfg.get("heldout_textures", []))
    for s in held_s:
        if s not in shape_names():
            raise ValueError(f"{source}: heldout_shapes names unknown shape {s!r}")
    for t in held_t:
        if t not in tex.texture_names():
            raise ValueError(f"{source}: heldout_textures names unknown texture {t!r}")
    for t in cfg.get("l4_tasks", []):
        if t not in tasks:
            raise ValueError(f"{source}: l4_tasks names unknown task {t!r}; valid: {list(tasks)}")
    l4 = tuple(t for t in cfg.get("l4_tasks", []) if t in tasks)
    seen_t = [t for t in tex.texture_names() if t not in held_t]
    pools = {"A": tuple(seen_t[0::2]), "B": tuple(seen_t[1::2]), "heldout": held_t}
    levels = {}
    if not cfg.get("levels"):
        raise ValueError(f"{source}: no levels defined")
    for lname, spec in cfg["levels"].items():
        if spec.get("only_tasks") == "l4":
            lv_tasks = l4
        else:
            excl = set(l4 if spec.get("exclude_tasks") == "l4" else ()) | set(spec.get("also_exclude", []))
            lv_tasks = tuple(t for t in tasks if t not in excl)
        if spec.get("shapes") == "seen":
            dragged = tuple(s for s in shape_names("dragged") if s not in held_s)
            base = tuple(s for s in shape_names("base") if s not in held_s)
        elif spec.get("shapes") == "heldout":
            dragged = tuple(s for s in shape_names("dragged") if s in held_s)
            base = tuple(s for s in shape_names("base") if s in held_s)
        else:
            raise ValueError(f"{source}: level {lname} shapes must be seen or heldout, got {spec.get('shapes')!r}")
        pd_, pb = spec["texture_pools"]
        for p in (pd_, pb):
            if p not in pools:
                raise ValueError(f"{source}: level {lname} texture pool {p!r}; valid: {sorted(pools)}")
        levels[lname] = Level(lname, lv_tasks, dragged, base, pools[pd_], pools[pb], spec.get("description", ""))
    return {"levels": levels, "heldout_shapes": held_s, "heldout_textures": held_t}
