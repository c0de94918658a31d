"""Sub-instructions and positive / negative assertions, read off an episode's actions (MultiReAct style).

After every action the world is inspected (:func:`describe_step`): which object the suction cup
carried (``info["picked"]``) or the spatula moved most, where it ended and how it was turned. The
steps are then grouped into sub-goals (:func:`subgoals_from_steps`): one per pick-and-place, and
one per run of consecutive pushes of the same object (a sweep takes 2-4 pushes). Each sub-goal
has a sub-instruction and a pair of assertions that a reward model can check on the final frame:

=============  =================================================  ==========================================
kind           sub-instruction                                    positive / negative assertion
=============  =================================================  ==========================================
put_in         put the red swirl block into the blue bowl         the red swirl block is (not) in the blue bowl
put_on         put the red block on the green block               the red block is (not) on the green block
rotate         rotate the red letter R 90 degrees                 the red letter R is (not) rotated 90 degrees
put_back       put the red block back where it was                the red block is (not) back where it was
move_to        move the red block to the top left of the table    the red block is (not) in the top left of the table
sweep_into     sweep the red small block into the blue ...        the red small block is (not) in the blue ...
push_to        push the red small block to the left of the table  the red small block is (not) in the left of the table
no_op          pick nothing at the centre of the table            nothing is moved / something is moved
=============  =================================================  ==========================================

Containers ("in"): hollow bases (bowl, pan, frame, container) and the three-sided rectangle;
flat bases (square, pallet) and objects underneath take "on". Table regions are a 3 x 3 grid of
the workspace as the top camera shows it (image up = +x, image left = +y). Rotations are
counter-clockwise seen from the top camera, rounded to 5 degrees ("... 30 degrees clockwise"
when negative).

Example:
    >>> import numpy as np
    >>> from pipelines.sim.world import World, ObjectInstance
    >>> from pipelines.sim.effectors import pick_place
    >>> w = World([ObjectInstance("block", "red_swirl", x=0.4, y=0.2),
    ...            ObjectInstance("bowl", "blue", x=0.6, y=-0.2)])
    >>> _ = w.settle(); before = w.poses()
    >>> r = pick_place(w, (0.4, 0.2), (0.6, -0.2))
    >>> fact = describe_step(w, {"primitive": "pick_place", "pose0": [0.4, 0.2], "pose1": [0.6, -0.2],
    ...                          "rotation": 0.0}, r.picked, before, before)
    >>> g = subgoals_from_steps([fact])[0]
    >>> for text in (g.text, g.positive, g.negative):
    ...     print(text)
    put the red swirl block into the blue bowl
    the red swirl block is in the blue bowl
    the red swirl block is not in the blue bowl
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from pipelines.sim.shapes import get_shape
from pipelines.sim.world import World

#: shapes whose inside holds an object ("into"), besides the hollow bases
CONTAINER_SHAPES = ("three_sided_rectangle",)
MOVED = 0.01  # m: an object displaced less than this by a push did not move
ROTATED = math.radians(10)  # a pick-place turning by less than this is not a rotation
IN_PLACE = 0.05  # m: an object that ends this close to where it was picked stayed in place
BACK = 0.05  # m: ... this close to its pose at reset is back where it was
ROWS = ("top", "middle", "bottom")  # image rows (top = far = +x)
COLS = ("left", "centre", "right")  # image columns (left = +y)


@dataclass
class StepFact:
    """What one action did, measured right after it (the world moves on afterwards)."""

    step: int  # action index in the episode (0-based)
    primitive: str  # pick_place | push | invalid
    obj: int | None  # object carried / pushed furthest (None: nothing moved)
    relation: str  # in | on | back | region | none
    ref: int | None = None  # container / object underneath (relation in / on)
    region: str = ""  # table region of obj after the step ("top left", "centre" ...)
    rotation_deg: int = 0  # yaw change asked for (pick_place), rounded to 5 degrees
    displacement: float = 0.0  # m, xy, of obj during the step
    names: dict[int, str] = field(default_factory=dict)  # object index -> description
    frames: tuple[int, int] = (0, 0)  # [first, end) frame indices of this step (filled by the recorder)


@dataclass
class SubGoal:
    """One sub-instruction with its assertions, the actions it spans and its frame range."""

    index: int
    kind: str
    text: str
    positive: str
    negative: str
    steps: list[int]
    objects: list[str]  # descriptions: the moved object, then the reference (if any)
    start: int = 0  # first frame (inclusive), episode-relative
    end: int = 0  # last frame (exclusive)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


# ------------------------------------------------------------------------------ geometry
def _hull(pts: np.ndarray) -> np.ndarray:
    from pipelines.tasks.vima.sweeps import convex_hull

    return convex_hull(pts)


def _inside(poly: np.ndarray, p: np.ndarray, margin: float = 0.0) -> bool:
    """Whether point p lies in the convex ccw polygon (shrunk by ``margin``)."""
    if len(poly) < 3:
        return False
    for k in range(len(poly)):
        a, b = poly[k], poly[(k + 1) % len(poly)]
        e = b - a
        n = np.hypot(*e)
        if n == 0:
            continue
        if (e[0] * (p[1] - a[1]) - e[1] * (p[0] - a[0])) / n < margin:
            return False
    return True


def region_name(world: World, xy) -> str:
    """The 3 x 3 table region of point ``xy`` as the top camera shows it ("top left", "centre" ...)."""
    (x0, x1), (y0, y1) = world.config.workspace_x, world.config.workspace_y
    fx = min(max((x1 - float(xy[0])) / (x1 - x0), 0.0), 0.999)  # 0 = top row
    fy = min(max((y1 - float(xy[1])) / (y1 - y0), 0.0), 0.999)  # 0 = left column
    row, col = ROWS[int(fx * 3)], COLS[int(fy * 3)]
    if row == "middle":
        return col
    return row if col == "centre" else f"{row} {col}"


def _kind(world: World, j: int) -> str:
    s = get_shape(world.objects[j].shape)
    if s.hollow or s.name in CONTAINER_SHAPES:
        return "in"
    if s.kind == "base":
        return "on"
    return "object" if s.kind == "dragged" or s.name == "small_block" else "mark"


def support_of(world: World, i: int) -> tuple[str, int | None]:
    """("in", j) / ("on", j) when object i sits in / on object j now, else ("none", None).

    A container or flat base whose footprint holds i's centre wins over an object underneath
    (two objects side by side in one bowl are both "in the bowl").
    """
    p = world.pose(i)[:2]
    z_i = float(world.pose(i)[2])
    best: tuple[float, str, int] | None = None
    for j, o in enumerate(world.objects):
        if j == i or o.meta.get("asset_only"):
            continue
        kind = _kind(world, j)
        if kind == "mark":
            continue
        hull = _hull(world.surface_points(j)[:, :2])
        if not _inside(hull, p):
            continue
        d = float(np.hypot(*(world.pose(j)[:2] - p)))
        if kind in ("in", "on"):
            cand = (d, kind, j)
        else:  # an object underneath: i rests on its top
            if z_i < float(world.world_aabb(j)[1, 2]) - 0.015:
                continue
            cand = (1.0 + d, "on", j)  # ranks after containers
        if best is None or cand[0] < best[0]:
            best = cand
    return ("none", None) if best is None else (best[1], best[2])


def _deg(rad: float) -> int:
    return int(5 * round(math.degrees(rad) / 5))


# ------------------------------------------------------------------------------ steps
def describe_step(world: World, action: dict | None, picked: int | None, before: np.ndarray,
                  initial: np.ndarray, step: int = 0) -> StepFact:
    """Measure what the action just executed did (call right after ``env.step``).

    ``action`` is ``info["action"]`` (None or an invalid action -> primitive "invalid");
    ``picked`` is ``info["picked"]``; ``before`` / ``initial`` are the (N, 4) poses before the
    step and at reset.
    """
    names = {i: o.description for i, o in enumerate(world.objects) if not o.meta.get("asset_only")}
    if action is None:
        return StepFact(step, "invalid", None, "none", names=names)
    after = world.poses()
    disp = np.hypot(*(after[:, :2] - before[:, :2]).T) if len(after) else np.zeros(0)
    prim = str(action["primitive"])
    if prim == "pick_place":
        obj = None if picked is None else int(picked)
        rot = _deg(float(action.get("rotation", 0.0)))
    else:
        movable = [i for i in names if _kind(world, i) == "object"]
        obj = max(movable, key=lambda i: disp[i], default=None)
        if obj is not None and disp[obj] < MOVED:
            obj = None
        rot = 0
    if obj is None:
        p = action["pose0"]
        return StepFact(step, prim, None, "none", region=region_name(world, p), names=names)
    fact = StepFact(step, prim, obj, "region", region=region_name(world, after[obj][:2]), rotation_deg=rot,
                    displacement=float(disp[obj]), names=names)
    rel, ref = support_of(world, obj)
    if rel != "none":
        fact.relation, fact.ref = rel, ref
    elif float(np.hypot(*(after[obj][:2] - initial[obj][:2]))) < BACK and \
            float(np.hypot(*(before[obj][:2] - initial[obj][:2]))) >= BACK:
        fact.relation = "back"
    return fact


def subgoals_from_steps(facts: list[StepFact]) -> list[SubGoal]:
    """Group step facts into sub-goals (consecutive pushes of one object are one sub-goal).

    Frame ranges are copied from the facts: a sub-goal spans its steps' frames.
    """
    groups: list[list[StepFact]] = []
    for f in facts:
        if groups and f.primitive == "push" and groups[-1][-1].primitive == "push" and \
                f.obj is not None and groups[-1][-1].obj == f.obj:
            groups[-1].append(f)
        else:
            groups.append([f])
    out = []
    for k, g in enumerate(groups):
        text, pos, neg, kind, objs = _phrase(g)
        out.append(SubGoal(k, kind, text, pos, neg, [f.step for f in g], objs, g[0].frames[0], g[-1].frames[1]))
    return out


def planned_subgoals(plan: list[dict], facts: list[StepFact], tags: list[int | None]) -> list[SubGoal]:
    """Sub-goals from a task's own plan (``Episode.subgoals``): consecutive steps serving the same
    plan entry (``tags[k]``: the entry step k served) are one sub-goal with the plan's text and
    assertions; a step that served none (an invalid action, an untagged policy's step) is phrased
    from what it did, as :func:`subgoals_from_steps` does.

    Example:
        >>> plan = [{"text": "move the small disk to the left peg", "positive": "p", "negative": "n",
        ...          "kind": "move_to", "object_indices": [1, 0]}]
        >>> facts = [StepFact(k, "push", 1, "region", names={0: "stand", 1: "small disk"}, frames=(2 * k, 2 * k + 2))
        ...          for k in range(2)]
        >>> [(g.text, g.steps, g.start, g.end) for g in planned_subgoals(plan, facts, [0, 0])]
        [('move the small disk to the left peg', [0, 1], 0, 4)]
    """
    if len(tags) != len(facts):
        raise ValueError(f"{len(facts)} steps but {len(tags)} sub-goal tags")
    groups: list[tuple[int | None, list[StepFact]]] = []
    for f, tag in zip(facts, tags, strict=True):
        if tag is not None and not 0 <= tag < len(plan):
            raise ValueError(f"step {f.step} serves sub-goal {tag}, but the plan has {len(plan)}")
        if groups and tag is not None and groups[-1][0] == tag:
            groups[-1][1].append(f)
        else:
            groups.append((tag, [f]))
    out = []
    for k, (tag, g) in enumerate(groups):
        if tag is None:
            text, pos, neg, kind, objs = _phrase(g)
        else:
            entry = plan[tag]
            text, pos, neg, kind = entry["text"], entry["positive"], entry["negative"], entry["kind"]
            names = g[-1].names
            objs = [names[i] for i in entry.get("object_indices", []) if i in names]
        out.append(SubGoal(k, kind, text, pos, neg, [f.step for f in g], objs, g[0].frames[0], g[-1].frames[1]))
    return out


def _phrase(group: list[StepFact]) -> tuple[str, str, str, str, list[str]]:
    """(sub-instruction, positive, negative, kind, object descriptions) of a group of steps."""
    last = group[-1]
    if last.primitive == "invalid":
        return "do an invalid action", "nothing is moved", "something is moved", "invalid", []
    if last.obj is None:
        return (f"{'pick' if last.primitive == 'pick_place' else 'push'} nothing at the {last.region} of the table",
                "nothing is moved", "something is moved", "no_op", [])
    x = last.names[last.obj]
    ref = last.names.get(last.ref) if last.ref is not None else None
    if last.primitive == "push":
        if last.relation == "in":
            return (f"sweep the {x} into the {ref}", f"the {x} is in the {ref}", f"the {x} is not in the {ref}",
                    "sweep_into", [x, ref])
        if last.relation == "on":
            return (f"push the {x} onto the {ref}", f"the {x} is on the {ref}", f"the {x} is not on the {ref}",
                    "push_onto", [x, ref])
        where = f"the {last.region} of the table"
        return (f"push the {x} to {where}", f"the {x} is in {where}", f"the {x} is not in {where}", "push_to", [x])
    if last.rotation_deg and abs(math.radians(last.rotation_deg)) >= ROTATED and last.displacement < IN_PLACE:
        deg = abs(last.rotation_deg)
        way = "" if last.rotation_deg > 0 else " clockwise"
        return (f"rotate the {x} {deg} degrees{way}", f"the {x} is rotated {deg} degrees{way}",
                f"the {x} is not rotated {deg} degrees{way}", "rotate", [x])
    if last.relation == "in":
        return (f"put the {x} into the {ref}", f"the {x} is in the {ref}", f"the {x} is not in the {ref}",
                "put_in", [x, ref])
    if last.relation == "on":
        return (f"put the {x} on the {ref}", f"the {x} is on the {ref}", f"the {x} is not on the {ref}",
                "put_on", [x, ref])
    if last.relation == "back":
        return (f"put the {x} back where it was", f"the {x} is back where it was",
                f"the {x} is not back where it was", "put_back", [x])
    where = f"the {last.region} of the table"
    return (f"move the {x} to {where}", f"the {x} is in {where}", f"the {x} is not in {where}", "move_to", [x])


def frame_labels(subgoals: list[SubGoal], n_frames: int) -> list[int]:
    """Sub-goal index of every frame (ranges must tile [0, n_frames) in order)."""
    out = [-1] * n_frames
    for g in subgoals:
        for t in range(g.start, g.end):
            out[t] = g.index
    if n_frames and (min(out) < 0):
        raise ValueError(f"sub-goal frame ranges {[(g.start, g.end) for g in subgoals]} do not cover "
                         f"{n_frames} frames")
    return out
