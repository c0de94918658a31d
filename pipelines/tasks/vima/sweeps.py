"""Tasks 12 and 13: sweep_without_exceeding and sweep_without_touching (spatula pushes).

Both tasks sweep a pile of 1-3 small blocks (plus a distractor pile of small blocks of
another texture) into a three-sided rectangle with the spatula, under a constraint given by
a line, a visual-only mark (no collision: blocks slide over it). The prompt asks for a
count: "any" / "one" = 1, "two" = 2, "three" = 3, "all" = the pile's size; success is
*exactly* that many target blocks inside (VIMA-Bench counts "any" as one).

Geometry (all in the rectangle's frame; the rectangle has yaw 0, so local +x = world +x =
image up). The rectangle is the catalogue shape at scale 1.35 (VIMA-Bench enlarges it by 1.35
too): outer 0.189 m deep (x) by 0.297 m wide (y), open toward -x (toward the robot and
the piles), so a push along +x enters it. Its interior is local x in [-0.0945, 0.0825],
|y| <= 0.1365. The piles lie in front of it (smaller x); the blade of the spatula is 10 cm
wide, so a block is first pushed sideways into one of the rectangle's lanes (y = 0 or
+-0.05 / +-0.065) and then pushed straight in.

* sweep_without_exceeding: the line lies *inside* the rectangle, across it (parallel to the
  back wall), 0.085-0.11 m behind the opening. The goal zone is the part of the interior
  between the opening and the line. A block "exceeds" the line when any part of its
  footprint reaches the line's near edge, anywhere along the line's length (the footprint
  swept between two judgements counts, so a block that crossed the line and came back
  exceeded too). A careless push to the back wall therefore fails.
* sweep_without_touching: the line is a barrier 0.125 m in front of the opening, across
  it and longer than the opening (so every straight path into the rectangle crosses it); the
  target pile sits behind it. A block "touches" the line when its footprint overlaps the
  line's rectangle at any time: the judge tests the region the footprint swept between two
  judgements (the convex hull of the footprint before and after the action), so pushing a
  block across the line in one go is caught. The way round: sideways past the line's end,
  forward past the line, sideways in the corridor between the line and the opening, then in.

Inside (counted for success) = the whole footprint in the goal zone (VIMA-Bench: all of the
block's points in the zone). Failure (checked first, after every action): a target block
exceeded / touched the line, a distractor block has any part of its footprint inside the
rectangle, more target blocks inside than asked, or a target left the workspace. The judge
runs between actions only, so "at any time" is the convex hull of a block's footprint before
and after the action: exact for the straight pushes of the spatula, an approximation for a
block that is knocked round a curve.

Layout (sampled): rectangle centre x 0.62-0.65, y within +-0.15 of the middle; the target
pile (1-3 blocks) on one side of the rectangle's axis and the distractor pile (as many
blocks, another texture) on the other, both at x 0.30-0.40. Two blocks of a pile are 7.5 cm
apart in x or 7 cm in y, so the blade lowered beside one block neither lands on nor sweeps
another. The oracle is closed loop: every push is computed from the blocks' current poses
(blade lowered 12 mm behind the block; stopped so that the block's front face plus the
measured 5 mm slide puts its centre on the target). exceeding: sideways into a lane, then
straight in to the middle of the zone (2 pushes per block, n_oracle_steps = 2 x count <= 6);
touching: sideways past the line's end, forward into the corridor, sideways into a lane,
straight in (4 per block, n_oracle_steps = 4 x count <= 12). Over 200 seeds per level the
blocks stay >= 17 mm (exceeding) / 22 mm (touching) from the line and >= 14 mm inside the zone.

Example:
    >>> from pipelines.tasks import get_task, load_suite
    >>> ep = get_task("vima", "sweep_without_exceeding").sample(load_suite().level("L1"), seed=0)
    >>> ep.end_effector, ep.params["count"] in (1, 2, 3), ep.n_oracle_steps == 2 * ep.params["count"]
    ('spatula', True, True)
    >>> sorted(ep.assets)
    ['bounds', 'constraint', 'swept_obj']
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np

from pipelines.sim.shapes import get_shape
from pipelines.sim.world import ObjectInstance, World
from pipelines.tasks.base import Action, AssetSpec, Episode, Level, PlacementError, TaskState, Verdict, register
from pipelines.tasks.common import choice
from pipelines.tasks.vima.base import VimaTask

# ------------------------------------------------------------------------------ geometry
RECT_SCALE = 1.35


def _rect_geometry(scale: float) -> tuple[float, float, float]:
    """(half depth, interior back face x, interior half width) of the catalogue's rectangle."""
    parts = get_shape("three_sided_rectangle").parts(scale)
    back = max(parts, key=lambda q: q.pos[0])  # the wall across +x
    sides = [q for q in parts if abs(q.pos[1]) > 1e-9]
    return sides[0].size[0], back.pos[0] - back.size[0], abs(sides[0].pos[1]) - sides[0].size[1]


RECT_HX, _BACK_FACE, INNER_Y = _rect_geometry(RECT_SCALE)
INNER_X = (-RECT_HX, _BACK_FACE)  # interior in the rectangle's frame (open at -x)
_LINE = get_shape("line").parts(1.0)[0]
LINE_HALF_THICK = _LINE.size[0]  # the line is a thin box along its local y ...
LINE_HALF_LEN = _LINE.size[1]  # ... this long (half) per unit scale
BLOCK_HALF = get_shape("small_block").parts(1.0)[0].size[0]  # small block half side at scale 1
BLOCK_SCALE = (0.9, 1.1)

BLADE_HALF = 0.05  # effectors.py: the spatula blade is 10 cm wide ...
BLADE_THICK = 0.004  # ... and 8 mm thick (half thickness)
CLEAR = 0.012  # gap between the blade and a block when the blade is lowered
OVERSHOOT = 0.005  # measured: a pushed block slides on 0-11 mm after the blade stops
LANE_WINDOW = INNER_Y - BLADE_HALF - 0.01  # blade centre |y| that keeps the blade off the side walls
LANES = {1: [0.0], 2: [0.05, -0.05], 3: [0.065, 0.0, -0.065]}  # lane y per pushed block (x side)

COUNT_WORDS = {"any": 1, "one": 1, "two": 2, "three": 3}


# ------------------------------------------------------------------------------ 2D helpers
def _rot(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s], [s, c]])


def _to_local(pts: np.ndarray, origin: np.ndarray, yaw: float) -> np.ndarray:
    return (np.asarray(pts, float).reshape(-1, 2) - origin) @ _rot(yaw)


def _to_world(pts, origin: np.ndarray, yaw: float) -> np.ndarray:
    return np.asarray(pts, float).reshape(-1, 2) @ _rot(yaw).T + origin


def _box_polygon(centre, yaw: float, hx: float, hy: float) -> np.ndarray:
    """Corners (ccw) of a box of half sizes hx, hy at ``centre`` turned by ``yaw``."""
    local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
    return _to_world(local, np.asarray(centre, float), yaw)


def convex_hull(pts: np.ndarray) -> np.ndarray:
    """Convex hull (ccw, Andrew's monotone chain) of 2D points."""
    p = np.unique(np.round(np.asarray(pts, float).reshape(-1, 2), 9), axis=0)
    if len(p) <= 2:
        return p

    def half(points):
        out: list[tuple[float, float]] = []
        for x, y in points:
            while len(out) >= 2 and ((out[-1][0] - out[-2][0]) * (y - out[-2][1])
                                     - (out[-1][1] - out[-2][1]) * (x - out[-2][0])) <= 0:
                out.pop()
            out.append((x, y))
        return out

    pts_list = p.tolist()
    lower, upper = half(pts_list), half(pts_list[::-1])
    return np.array(lower[:-1] + upper[:-1])


def polygons_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two convex polygons intersect (separating axis theorem; touching counts)."""
    for poly in (a, b):
        n = len(poly)
        if n < 2:
            continue
        for k in range(n):
            e = poly[(k + 1) % n] - poly[k]
            axis = np.array([-e[1], e[0]])
            if not np.any(axis):
                continue
            pa, pb = a @ axis, b @ axis
            if pa.max() < pb.min() or pb.max() < pa.min():
                return False
    return True


def footprint(world: World, i: int) -> np.ndarray:
    """xy corners of object ``i``'s footprint (its hull points seen from above)."""
    return convex_hull(world.surface_points(i)[:, :2])


# ------------------------------------------------------------------------------ the tasks
class _SweepBase(VimaTask):
    """Shared sampler, judge and oracle of the two sweep tasks (see the module docstring)."""

    end_effector = "spatula"
    constraint_word = ""  # "exceeding" / "touching"
    steps_per_block = 2

    # -- sampling -----------------------------------------------------------------------
    def _layout(self, rng: np.random.Generator) -> dict:
        """Rectangle pose, line pose / scale, target and distractor pile regions."""
        raise NotImplementedError

    def _sample(self, rng: np.random.Generator, level: Level, seed: int) -> Episode:
        n = int(rng.choice([1, 2, 3], p=[0.5, 0.25, 0.25]))  # VIMA-Bench's "easy" pile sizes
        dets = [w for w, k in COUNT_WORDS.items() if k <= n] + ["all"]
        det = str(rng.choice(dets))
        count = n if det == "all" else COUNT_WORDS[det]
        # blocks: targets and distractors differ by texture (both from the dragged pool);
        # rectangle and line: two different textures of the base pool
        tex_t = str(choice(rng, level.dragged_textures))
        tex_d = str(choice(rng, level.dragged_textures, exclude=[tex_t]))
        tex_r = str(choice(rng, level.base_textures))
        tex_l = str(choice(rng, level.base_textures, exclude=[tex_r]))
        lay = self._layout(rng)
        xr, yr = lay["rect"]
        side = lay["side"]
        scale = float(rng.uniform(*BLOCK_SCALE))
        rect = ObjectInstance("three_sided_rectangle", tex_r, x=xr, y=yr, yaw=0.0, scale=RECT_SCALE,
                              meta={"role": "base"})
        line = ObjectInstance("line", tex_l, x=lay["line"][0], y=lay["line"][1], yaw=0.0,
                              scale=lay["line_scale"], meta={"role": "constraint"})
        tgt = _pile(rng, n, lay["target_x"], yr, side, lay["target_dy"])
        dis = _pile(rng, n, lay["distractor_x"], yr, -side, lay["distractor_dy"])
        objs = [rect, line]
        objs += [ObjectInstance("small_block", tex_t, x=x, y=y, yaw=float(rng.uniform(-math.pi, math.pi)),
                                scale=scale, meta={"role": "dragged"}) for x, y in tgt]
        objs += [ObjectInstance("small_block", tex_d, x=x, y=y, yaw=float(rng.uniform(-math.pi, math.pi)),
                                scale=scale, meta={"role": "distractor"}) for x, y in dis]
        targets = list(range(2, 2 + n))
        distractors = list(range(2 + n, 2 + 2 * n))
        block = objs[2].description + ("s" if det in ("two", "three", "all") else "")
        w = self.constraint_word
        return Episode(
            self.suite, self.name, level.name, seed, objs,
            prompt=f"Sweep {det} {{swept_obj}} into {{bounds}} without {w} {{constraint}}.",
            assets={"swept_obj": AssetSpec("object", {targets[0]: (0, 0, 0)}),
                    "bounds": AssetSpec("object", {0: (0, 0, 0)}),
                    "constraint": AssetSpec("object", {1: (0, 0, 0)})},
            text_prompt=f"Sweep {det} {block} into the {rect.description} without {w} the {line.description}.",
            params={"det": det, "count": count, "rect_idx": 0, "line_idx": 1, "target_indices": targets,
                    "distractor_indices": distractors, "side": side},
            end_effector="spatula", n_oracle_steps=self.steps_per_block * count)

    # -- judging ------------------------------------------------------------------------
    def _forbidden(self, state: TaskState) -> np.ndarray:
        """World polygon that no target block may reach (the line, or beyond it)."""
        raise NotImplementedError

    def _in_zone(self, state: TaskState, pts: np.ndarray) -> np.ndarray:
        """Per point: inside the goal zone."""
        return inside_rect(state, pts)

    def judge(self, state: TaskState) -> Verdict:
        p = state.episode.params
        w = state.world
        targets, distractors = p["target_indices"], p["distractor_indices"]
        fail = self.common_failure(state, targets)
        if fail:
            return fail
        prev = state.progress.get("footprints")
        if prev is None:  # first judgement: the footprints at reset (upright blocks)
            prev = {i: _box_polygon(state.initial_poses[i][:2], state.initial_poses[i][3],
                                    *(BLOCK_HALF * state.episode.objects[i].scale,) * 2) for i in targets}
        now = {i: footprint(w, i) for i in targets}
        state.progress["footprints"] = now
        bad = self._forbidden(state)
        for i in targets:
            if polygons_overlap(convex_hull(np.concatenate([prev[i], now[i]])), bad):
                return Verdict("failure", 0.0, f"{state.episode.objects[i].name} went {self.constraint_word} "
                                               f"the line")
        for d in distractors:
            if inside_rect(state, footprint(w, d)).any():
                return Verdict("failure", 0.0, f"distractor {state.episode.objects[d].name} is in the rectangle")
        inside = [i for i in targets if self._in_zone(state, now[i]).all()]
        if len(inside) > p["count"]:
            return Verdict("failure", 0.0, f"{len(inside)} blocks inside, {p['count']} asked")
        if len(inside) == p["count"]:
            return Verdict("success", 1.0)
        return Verdict("ongoing", len(inside) / p["count"])

    # -- oracle -------------------------------------------------------------------------
    def _route(self, state: TaskState, i: int, lane: float) -> Iterator[Action]:
        raise NotImplementedError

    def oracle(self, state: TaskState) -> Iterator[Action]:
        p = state.episode.params
        origin, yaw = rect_frame(state)
        side = p["side"]
        # outermost-first or innermost-first (see _order_key): the blade is lowered on the
        # side of the block away from its push, where the pile layout keeps it free
        blocks = sorted(p["target_indices"], key=lambda i: self._order_key(
            side * float(_to_local(state.xy(i), origin, yaw)[0, 1])))[: p["count"]]
        for i, lane in zip(blocks, LANES[p["count"]], strict=True):
            yield from self._route(state, i, side * lane)

    def _order_key(self, dy_toward_side: float) -> float:
        return dy_toward_side


def rect_frame(state: TaskState) -> tuple[np.ndarray, float]:
    x, y, _, yaw = state.world.pose(state.episode.params["rect_idx"])
    return np.array([x, y]), float(yaw)


def inside_rect(state: TaskState, pts: np.ndarray) -> np.ndarray:
    origin, yaw = rect_frame(state)
    q = _to_local(pts, origin, yaw)
    return (q[:, 0] >= INNER_X[0]) & (q[:, 0] <= INNER_X[1]) & (np.abs(q[:, 1]) <= INNER_Y)


def line_frame(state: TaskState) -> tuple[np.ndarray, float, float]:
    i = state.episode.params["line_idx"]
    x, y, _, yaw = state.world.pose(i)
    return np.array([x, y]), float(yaw), LINE_HALF_LEN * state.episode.objects[i].scale


def _pile(rng: np.random.Generator, n: int, xr: tuple[float, float], yr: float, side: int,
          dyr: tuple[float, float]) -> list[tuple[float, float]]:
    """n block centres with x in ``xr`` and y = yr + side * dy, dy in ``dyr``.

    Any two blocks are 0.075 m apart in x or 0.07 m apart in y, so the 10 cm blade, lowered
    beside one block and pushing it sideways, neither lands on nor sweeps another one.
    """
    for _ in range(50):
        pts: list[tuple[float, float]] = []
        for _ in range(200):
            q = (float(rng.uniform(*xr)), float(rng.uniform(*dyr)))
            if all(abs(q[0] - a[0]) >= 0.075 or abs(q[1] - a[1]) >= 0.07 for a in pts):
                pts.append(q)
                if len(pts) == n:
                    return [(x, yr + side * dy) for x, dy in pts]
    raise PlacementError("cannot spread the pile")


def _extent(pts: np.ndarray, centre: np.ndarray, direction: np.ndarray) -> float:
    return float(((pts - centre) @ direction).max())


def push_block(state: TaskState, i: int, axis: int, target: float, blade_other: float | None = None) -> Action:
    """Push block ``i`` along local ``axis`` (0 = x, 1 = y) so that its centre ends at ``target``.

    The blade is lowered just behind the block (clear of it) and stopped where the block's
    front face plus the measured slide puts the centre on ``target``. ``blade_other`` fixes
    the blade's coordinate on the other axis (default: the block's).
    """
    origin, yaw = rect_frame(state)
    pts = _to_local(footprint(state.world, i), origin, yaw)
    c = _to_local(state.xy(i), origin, yaw)[0]
    s = 1.0 if target >= c[axis] else -1.0
    d = np.zeros(2)
    d[axis] = s
    back = _extent(pts, c, -d)
    half = BLOCK_HALF * state.episode.objects[i].scale
    front = 0.5 * (half * 1.15 + _extent(pts, c, d))  # the push mostly squares the block up
    start, end = c.copy(), c.copy()
    start[axis] = c[axis] - s * (back + BLADE_THICK + CLEAR)
    end[axis] = target - s * (front + BLADE_THICK + OVERSHOOT)
    if blade_other is not None:
        start[1 - axis] = end[1 - axis] = blade_other
    a, b = _to_world(np.array([start, end]), origin, yaw)
    cfg = state.world.config
    lo, hi = (cfg.workspace_x[0], cfg.workspace_y[0]), (cfg.workspace_x[1], cfg.workspace_y[1])
    a, b = np.clip(a, lo, hi), np.clip(b, lo, hi)  # a block that drifted to the edge
    return Action("push", (float(a[0]), float(a[1])), (float(b[0]), float(b[1])))


def local_xy(state: TaskState, i: int) -> np.ndarray:
    origin, yaw = rect_frame(state)
    return _to_local(state.xy(i), origin, yaw)[0]


@register
class SweepWithoutExceeding(_SweepBase):
    """12. Sweep {det} {swept_obj} into {bounds} without exceeding {constraint}.

    Success: exactly the asked number of target blocks wholly inside the zone between the
    rectangle's opening and the line (the line lies inside the rectangle). Failure: a target
    block's footprint reached the line (or beyond), a distractor is in the rectangle, more
    blocks inside than asked, or a target left the workspace. Oracle: 2 pushes per block.
    """

    name = "sweep_without_exceeding"
    description = "Sweep {det} {swept_obj} into {bounds} without exceeding {constraint}."
    constraint_word = "exceeding"
    steps_per_block = 2
    LINE_DEPTH = (0.085, 0.11)  # line centre behind the opening (VIMA: 25-60 % of the depth)

    def _layout(self, rng):
        xr = float(rng.uniform(0.62, 0.65))
        yr = float(rng.uniform(-0.15, 0.15))
        depth = float(rng.uniform(*self.LINE_DEPTH))
        return {"rect": (xr, yr), "side": int(rng.choice([-1, 1])),
                "line": (xr - RECT_HX + depth, yr), "line_scale": 0.75,  # 0.30 m: the rectangle's width
                "target_x": (0.30, 0.40), "target_dy": (0.17, 0.31),
                "distractor_x": (0.30, 0.40), "distractor_dy": (0.17, 0.30)}

    def _forbidden(self, state):
        c, yaw, hl = line_frame(state)
        # from the line's near edge (toward the opening) to 1 m beyond, along its length
        far = 1.0
        return _box_polygon(_to_world([[(far - LINE_HALF_THICK) / 2, 0.0]], c, yaw)[0], yaw,
                            (far + LINE_HALF_THICK) / 2, hl)

    def _in_zone(self, state, pts):
        c, yaw, _ = line_frame(state)
        before = _to_local(pts, c, yaw)[:, 0] < -LINE_HALF_THICK
        return inside_rect(state, pts) & before

    def _order_key(self, dy):
        return dy  # innermost first: its sideways path to the lanes is free

    def _route(self, state, i, lane):
        line_c, _, _ = line_frame(state)
        origin, yaw = rect_frame(state)
        near_edge = _to_local(line_c, origin, yaw)[0, 0] - LINE_HALF_THICK
        # the middle of the zone, 3 mm toward the opening: the slide after a push has a long
        # tail forward (measured: centre error -6 .. +16 mm)
        goal_x = 0.5 * (INNER_X[0] + near_edge) - 0.003
        yield push_block(state, i, 1, lane)
        y = float(np.clip(local_xy(state, i)[1], -LANE_WINDOW, LANE_WINDOW))
        yield push_block(state, i, 0, goal_x, blade_other=y)


@register
class SweepWithoutTouching(_SweepBase):
    """13. Sweep {det} {swept_obj} into {bounds} without touching {constraint}.

    Success: exactly the asked number of target blocks wholly inside the rectangle.
    Failure: a target block's footprint overlapped the line at any time (the region swept
    between two judgements counts), a distractor is in the rectangle, more blocks inside
    than asked, or a target left the workspace. The line is a barrier in front of the
    opening; oracle: 4 pushes per block (sideways, forward past the line, sideways, in).
    """

    name = "sweep_without_touching"
    description = "Sweep {det} {swept_obj} into {bounds} without touching {constraint}."
    constraint_word = "touching"
    steps_per_block = 4
    LINE_GAP = 0.125  # line centre in front of the opening
    CORRIDOR = 0.065  # where blocks cross over between the line and the opening

    def _layout(self, rng):
        xr = float(rng.uniform(0.635, 0.65))
        yr = float(rng.uniform(-0.12, 0.12))
        return {"rect": (xr, yr), "side": int(rng.choice([-1, 1])),
                "line": (xr - RECT_HX - self.LINE_GAP, yr),
                # 0.33-0.38 m: longer than the opening, so every straight way in crosses it
                "line_scale": float(rng.uniform(0.825, 0.95)),
                "target_x": (0.30, 0.36), "target_dy": (-0.03, 0.14),
                "distractor_x": (0.30, 0.36), "distractor_dy": (0.17, 0.30)}

    def _forbidden(self, state):
        c, yaw, hl = line_frame(state)
        return _box_polygon(c, yaw, LINE_HALF_THICK, hl)

    def _order_key(self, dy):
        return -dy  # outermost first: its sideways path out past the line's end is free

    def _route(self, state, i, lane):
        side = state.episode.params["side"]
        _, _, hl = line_frame(state)
        corridor_x = INNER_X[0] - self.CORRIDOR
        yield push_block(state, i, 1, side * (hl + 0.05))  # out past the line's end
        yield push_block(state, i, 0, corridor_x)  # forward, beside the line
        # sideways in the corridor; the blade (spanning x +- 5 cm) stays off the walls' ends
        bx = min(float(local_xy(state, i)[0]), INNER_X[0] - BLADE_HALF - 0.012)
        yield push_block(state, i, 1, lane, blade_other=bx)
        y = float(np.clip(local_xy(state, i)[1], -LANE_WINDOW, LANE_WINDOW))
        yield push_block(state, i, 0, INNER_X[0] + 0.07, blade_other=y)
