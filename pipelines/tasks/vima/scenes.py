"""Tasks 2, 4, 5, 10 and 11: the tasks whose prompts show scene images.

- scene_understanding: a scene image plus texture names pick the dragged object and the base.
- rearrange / rearrange_then_restore: a scene image shows where the dragged objects go.
- follow_motion: three scene images show one object's successive poses on a circle.
- follow_order: three scene images show a stack growing, one object at a time.

Scene images show only the objects listed in their :class:`AssetSpec`; the others are hidden.
The single-modal (text-only) rendering of a scene placeholder names the objects it shows and
their table positions in metres, e.g. "the red block at (0.45, 0.10)".

Example:
    >>> from pipelines.tasks import get_task, load_suite
    >>> ep = get_task("vima", "follow_order").sample(load_suite().level("L1"), seed=0)
    >>> ep.prompt
    'Stack objects in this order {frame1} {frame2} {frame3}.'
    >>> [ep.assets[k].kind for k in ("frame1", "frame2", "frame3")]
    ['scene', 'scene', 'scene']
    >>> ep.n_oracle_steps, len(ep.params["order_indices"])
    (3, 3)
    >>> ep = get_task("vima", "rearrange").sample(load_suite().level("L2"), seed=4)
    >>> ep.n_oracle_steps == len(ep.params["dragged_indices"]) + (ep.params["blocker_idx"] is not None)
    True
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np

from pipelines.sim import textures as tex
from pipelines.sim.shapes import get_shape
from pipelines.sim.world import ObjectInstance, WorldConfig
from pipelines.tasks.base import (
    Action,
    AssetSpec,
    Episode,
    Level,
    PlacementError,
    TaskState,
    Verdict,
    footprint_radius,
    register,
    sample_positions,
)
from pipelines.tasks.common import choice, distractor_at, move_object, near, pick_objects, place
from pipelines.tasks.vima.base import VimaTask
from pipelines.tasks.vima.simple import VisualManipulation


# ------------------------------------------------------------------------------ helpers
def _radius(o: ObjectInstance) -> float:
    return footprint_radius(o.shape, o.scale)


def _height(o: ObjectInstance) -> float:
    """Height of the object's top above its bottom (for stacked poses in prompt images)."""
    return get_shape(o.shape).extent[2] * o.scale


def _wrap(a: float) -> float:
    """Angle in (-pi, pi]."""
    return (a + math.pi) % (2 * math.pi) - math.pi


def _at(xy) -> str:
    return f"({xy[0]:.2f}, {xy[1]:.2f})"


def _in_workspace(config: WorldConfig, x: float, y: float, margin: float) -> bool:
    (x0, x1), (y0, y1) = config.workspace_x, config.workspace_y
    return x0 + margin <= x <= x1 - margin and y0 + margin <= y <= y1 - margin


def _free_spot(state: TaskState, i: int, keep_off: list[tuple[float, float, float]]) -> np.ndarray:
    """A table point for object ``i`` clear of every other object and of the ``keep_off``
    circles (x, y, clearance from i's centre); the nearest such point to where ``i`` is now.

    Used by the rearrange oracles to move a distractor off a goal to somewhere harmless.
    """
    w, cfg = state.world, state.world.config
    r = footprint_radius(state.episode.objects[i].shape, state.episode.objects[i].scale)
    avoid = list(keep_off)
    for j, o in enumerate(state.episode.objects):
        if j != i:
            x, y = w.pose(j)[:2]
            avoid.append((float(x), float(y), r + footprint_radius(o.shape, o.scale) + 0.02))
    (x0, x1), (y0, y1) = cfg.workspace_x, cfg.workspace_y
    xs = np.arange(x0 + r + 0.01, x1 - r - 0.01 + 1e-9, 0.02)
    ys = np.arange(y0 + r + 0.01, y1 - r - 0.01 + 1e-9, 0.02)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    ok = np.ones(len(pts), bool)
    for ax, ay, c in avoid:
        ok &= np.hypot(pts[:, 0] - ax, pts[:, 1] - ay) >= c
    if not ok.any():  # pragma: no cover - the samplers leave plenty of room
        raise RuntimeError("no free spot on the table")
    cand = pts[ok]
    here = w.pose(i)[:2]
    return cand[int(np.argmin(np.hypot(cand[:, 0] - here[0], cand[:, 1] - here[1])))]


# ------------------------------------------------------------------------------ 2
@register
class SceneUnderstanding(VisualManipulation):
    """2. Put the {dragged texture} object in {scene} into the {base texture} object.

    The scene image shows the whole current arrangement; the prompt names only textures, and
    each named texture is on exactly one object, so the reference is unambiguous. Distractors
    share the dragged object's shape and the base's shape but never the named textures, so the
    shape alone does not identify the targets.
    Success: the dragged object within 0.1 m (xy) of the base.
    Failure: a distractor within 0.1 m of the base, or the dragged object leaves the workspace.
    """

    name = "scene_understanding"
    description = "Put the {dragged texture} object in {scene} into the {base texture} object."

    def _sample(self, rng: np.random.Generator, level: Level, seed: int) -> Episode:
        # four distinct textures: each object is named by its texture alone. At L3 both roles
        # share one 10-texture pool, so the exclusions keep them apart.
        dt = str(choice(rng, level.dragged_textures))
        bt = str(choice(rng, level.base_textures, exclude=[dt]))
        ddt = str(choice(rng, level.dragged_textures, exclude=[dt, bt]))
        bdt = str(choice(rng, level.base_textures, exclude=[dt, bt, ddt]))
        ds, bs = str(choice(rng, level.dragged_shapes)), str(choice(rng, level.base_shapes))
        objs = pick_objects(rng, level, ["dragged", "base", "distractor", "base_distractor"],
                            shapes=[ds, bs, ds, bs], textures=[dt, bt, ddt, bdt])
        place(rng, objs, self.config)
        dname, bname = tex.get_texture(dt).display, tex.get_texture(bt).display
        scene = AssetSpec("scene", {k: (o.x, o.y, o.yaw) for k, o in enumerate(objs)})  # as it is now
        return Episode(self.suite, self.name, level.name, seed, objs,
                       prompt=f"Put the {dname} object in {{scene}} into the {bname} object.",
                       assets={"scene": scene},
                       text_prompt=f"Put the {dname} object in the scene into the {bname} object.",
                       params={"dragged_idx": 0, "base_idx": 1, "distractor_indices": [2, 3],
                               "dragged_texture": dt, "base_texture": bt},
                       n_oracle_steps=1)

    # success / failure rule and oracle: visual_manipulation's (dragged into base, no distractor in it)


# ------------------------------------------------------------------------------ 4, 5
class _RearrangeBase(VimaTask):
    """Shared sampler, goal checks and oracle moves of rearrange and rearrange_then_restore.

    1-3 dragged objects get goal poses (shown in the scene image, which shows ONLY the dragged
    objects at their goals: distractors are not in it, as in VIMA-Bench, where the goal image
    is rendered before the distractors are added; an object absent from the image is one to
    leave alone). One distractor is always on the table; in half of the episodes it sits on a
    goal and must be cleared first (one more oracle step).
    """

    prompt_template = ""
    text_template = ""  # the single-modal rendering: the scene as a list of objects and goals

    def _sample(self, rng: np.random.Generator, level: Level, seed: int) -> Episode:
        n = int(rng.integers(1, 4))
        objs = pick_objects(rng, level, ["dragged"] * n + ["distractor"])
        radii = [_radius(o) for o in objs]
        blocking = bool(rng.random() < 0.5)
        r_goal = max(radii)  # a goal slot must also fit the distractor that may sit on it
        slots = radii[:n] + [r_goal] * n + ([] if blocking else [radii[n]])
        # every current pose and every goal are disjoint: goals are > 0.1 m from the starting
        # poses (the task is never solved at reset, and restore differs from rearrange), and
        # the oracle can move the objects in any order without one landing on another
        xy = sample_positions(rng, slots, self.config, gap=0.03)
        for o, (x, y) in zip(objs[:n], xy[:n], strict=True):
            o.x, o.y, o.yaw = float(x), float(y), float(rng.uniform(-math.pi, math.pi))
        goals = [[float(x), float(y), float(rng.uniform(-math.pi, math.pi))] for x, y in xy[n:2 * n]]
        dis = objs[n]
        blocked = int(rng.integers(n)) if blocking else None
        gx, gy = (goals[blocked][:2] if blocked is not None else xy[2 * n])
        dis.x, dis.y, dis.yaw = float(gx), float(gy), float(rng.uniform(-math.pi, math.pi))
        dragged = list(range(n))
        scene = AssetSpec("scene", {i: tuple(goals[i]) for i in dragged})
        words = ", ".join(f"the {objs[i].description} at {_at(goals[i])}" for i in dragged)
        steps = n + (blocked is not None)
        return Episode(self.suite, self.name, level.name, seed, objs,
                       prompt=self.prompt_template.format(scene="{scene}"),
                       assets={"scene": scene},
                       text_prompt=self.text_template.format(scene=words),
                       params={"dragged_indices": dragged, "distractor_indices": [n], "goals": goals,
                               "blocker_idx": n if blocked is not None else None, "blocked_goal": blocked},
                       n_oracle_steps=self._steps(n, steps))

    def _steps(self, n: int, phase1: int) -> int:
        return phase1

    # -- judging
    def _failure(self, state: TaskState) -> Verdict | None:
        """Common rule plus: a distractor moved onto a goal it did not start on."""
        p = state.episode.params
        fail = self.common_failure(state, p["dragged_indices"])
        if fail:
            return fail
        for d in p["distractor_indices"]:
            start = state.initial_poses[d][:2]
            for g in p["goals"]:
                if near(state, d, g[:2], self.pos_threshold) and \
                        math.dist(start, g[:2]) >= self.pos_threshold:
                    return Verdict("failure", 0.0, f"distractor {state.episode.objects[d].name} was "
                                                   f"put on a goal")
        return None

    def _scene_reached(self, state: TaskState) -> tuple[bool, float]:
        """(every dragged at its goal and no distractor on a goal, fraction of dragged at goals)."""
        p = state.episode.params
        at = [near(state, i, g[:2], self.pos_threshold) for i, g in zip(p["dragged_indices"], p["goals"],
                                                                         strict=True)]
        clear = not any(near(state, d, g[:2], self.pos_threshold) for d in p["distractor_indices"]
                        for g in p["goals"])
        return all(at) and clear, sum(at) / len(at)

    # -- oracle
    def _rearrange_moves(self, state: TaskState) -> Iterator[Action]:
        p = state.episode.params
        if p["blocker_idx"] is not None:
            b = p["blocker_idx"]
            # off every goal (by the threshold plus a margin) and off every dragged object's
            # starting pose, so that a later restore finds its places free
            keep = [(g[0], g[1], self.pos_threshold + 0.05) for g in p["goals"]]
            rb = _radius(state.episode.objects[b])
            for i, g in zip(p["dragged_indices"], p["goals"], strict=True):
                ri = _radius(state.episode.objects[i])
                x0, y0 = state.initial_poses[i][:2]
                keep += [(g[0], g[1], rb + ri + 0.02), (float(x0), float(y0), rb + ri + 0.02)]
            yield move_object(state, b, _free_spot(state, b, keep))
        for i, g in zip(p["dragged_indices"], p["goals"], strict=True):
            yield move_object(state, i, g[:2], _wrap(g[2] - state.world.pose(i)[3]))


@register
class Rearrange(_RearrangeBase):
    """4. Rearrange to this {scene}.

    Success: every dragged object within 0.1 m (xy) of its pose in the scene image and no
    distractor within 0.1 m of any goal. Failure: a dragged object leaves the workspace, or a
    distractor is put on a goal it did not start on (the one that starts on a goal is only
    "in the way": leaving it there is not a failure, but there is no success until it is moved).
    Oracle steps: the number of dragged objects, +1 when the distractor must be cleared.
    """

    name = "rearrange"
    description = "Rearrange to this {scene}."
    prompt_template = "Rearrange to this {scene}."
    text_template = "Rearrange to this scene: {scene}."

    def judge(self, state: TaskState) -> Verdict:
        fail = self._failure(state)
        if fail:
            return fail
        done, frac = self._scene_reached(state)
        return Verdict("success", 1.0) if done else Verdict("ongoing", frac)

    def oracle(self, state: TaskState) -> Iterator[Action]:
        yield from self._rearrange_moves(state)


@register
class RearrangeThenRestore(_RearrangeBase):
    """5. Rearrange objects to this setup {scene} and then restore.

    Phase 1 is rearrange's success condition (every dragged object at its goal, no distractor
    on a goal); ``state.progress["reached"]`` records the step it first held. Success: after
    phase 1, every dragged object back within 0.1 m of its starting pose (the distractor that
    was cleared off a goal need not go back: only the rearranged objects are restored).
    Restoring without having reached the scene is never a success. Failure: as rearrange.
    Oracle steps: twice the number of dragged objects, +1 when the distractor must be cleared.
    """

    name = "rearrange_then_restore"
    description = "Rearrange objects to this setup {scene} and then restore."
    prompt_template = "Rearrange objects to this setup {scene} and then restore."
    text_template = "Rearrange objects to this setup: {scene}, and then restore."

    def _steps(self, n: int, phase1: int) -> int:
        return phase1 + n

    def judge(self, state: TaskState) -> Verdict:
        fail = self._failure(state)
        if fail:
            return fail
        p = state.episode.params
        if "reached" not in state.progress:
            done, frac = self._scene_reached(state)
            if not done:
                return Verdict("ongoing", 0.5 * frac)
            state.progress["reached"] = state.steps
            return Verdict("ongoing", 0.5)
        back = [near(state, i, state.initial_poses[i][:2], self.pos_threshold) for i in p["dragged_indices"]]
        if all(back):
            return Verdict("success", 1.0)
        return Verdict("ongoing", 0.5 + 0.5 * sum(back) / len(back))

    def oracle(self, state: TaskState) -> Iterator[Action]:
        yield from self._rearrange_moves(state)
        for i in state.episode.params["dragged_indices"]:
            x0, y0, _, yaw0 = state.initial_poses[i]
            yield move_object(state, i, (x0, y0), _wrap(yaw0 - state.world.pose(i)[3]))


# ------------------------------------------------------------------------------ 10
@register
class FollowMotion(VimaTask):
    """10. Follow this motion for {dragged}: {frame1} {frame2} {frame3}.

    The dragged object starts on a circle (radius 0.14-0.2 m); the frames show it at three
    successive points along the circle (steps of 70-100 degrees, either direction), the
    distractor at its own, unchanging pose. The starting point and the three frame points are
    all >= 0.2 m apart, so the 0.1 m discs around them are disjoint.
    Progress (``state.progress["frame"]``): a step that brings the dragged object within 0.1 m
    of the next frame's point advances it by one. Success: all three frames reached in order.
    Failure: the dragged object reaches a later frame's point before the next one (out of
    order), the distractor is put on a frame point not yet reached, or the dragged object
    leaves the workspace.
    """

    name = "follow_motion"
    description = "Follow this motion for {dragged}: {frame1} {frame2} {frame3}."
    n_frames = 3

    def _sample(self, rng: np.random.Generator, level: Level, seed: int) -> Episode:
        objs = pick_objects(rng, level, ["dragged", "distractor"])
        d, dis = objs
        rd = _radius(d)
        for _ in range(500):
            radius = rng.uniform(0.14, 0.2)
            step = math.radians(rng.uniform(70, 100)) * (1 if rng.random() < 0.5 else -1)
            cx, cy = rng.uniform(*self.config.workspace_x), rng.uniform(*self.config.workspace_y)
            a0 = rng.uniform(-math.pi, math.pi)
            pts = [(cx + radius * math.cos(a0 + k * step), cy + radius * math.sin(a0 + k * step))
                   for k in range(self.n_frames + 1)]
            if all(_in_workspace(self.config, x, y, rd + 0.01) for x, y in pts) and \
                    min(math.dist(a, b) for k, a in enumerate(pts) for b in pts[k + 1:]) >= 0.2:
                break
        else:
            raise PlacementError("no circle of frames fits the workspace")
        d.x, d.y, d.yaw = float(pts[0][0]), float(pts[0][1]), float(rng.uniform(-math.pi, math.pi))
        # the distractor is clear of every frame point (> 0.1 m from each)
        place(rng, [dis], self.config, fixed=[(x, y, rd) for x, y in pts], gap=0.03)
        frames = [[float(x), float(y), d.yaw] for x, y in pts[1:]]
        assets = {"dragged": AssetSpec("object", {0: (0.0, 0.0, 0.0)})}
        for k, f in enumerate(frames):
            assets[f"frame{k + 1}"] = AssetSpec("scene", {0: tuple(f), 1: (dis.x, dis.y, dis.yaw)})
        words = " ".join(f"{_at(f)}" + ("," if k < 2 else "") for k, f in enumerate(frames))
        return Episode(self.suite, self.name, level.name, seed, objs,
                       prompt="Follow this motion for {dragged}: {frame1} {frame2} {frame3}.",
                       assets=assets,
                       text_prompt=f"Follow this motion for {d.description}: move it to {words} in turn.",
                       params={"dragged_idx": 0, "distractor_indices": [1], "frames": frames,
                               "centre": [float(cx), float(cy)], "radius": float(radius)},
                       n_oracle_steps=self.n_frames)

    def judge(self, state: TaskState) -> Verdict:
        p = state.episode.params
        i, frames = p["dragged_idx"], p["frames"]
        fail = self.common_failure(state, [i])
        if fail:
            return fail
        k = state.progress.get("frame", 0)
        if k < len(frames) and near(state, i, frames[k][:2], self.pos_threshold):
            k += 1
        else:
            for j in range(k + 1, len(frames)):
                if near(state, i, frames[j][:2], self.pos_threshold):
                    return Verdict("failure", k / len(frames), f"reached frame {j + 1} before frame {k + 1}")
        state.progress["frame"] = k
        for j in range(k, len(frames)):
            fail = distractor_at(state, p["distractor_indices"], frames[j][:2], self.pos_threshold)
            if fail:
                return fail
        if k == len(frames):
            return Verdict("success", 1.0)
        return Verdict("ongoing", k / len(frames))

    def oracle(self, state: TaskState) -> Iterator[Action]:
        p = state.episode.params
        for f in p["frames"]:
            yield move_object(state, p["dragged_idx"], f[:2])


# ------------------------------------------------------------------------------ 11
#: flat-topped, flat-bottomed shapes that stay up when stacked three high (checked with the
#: physics over 200 seeds per level). Left out: letters, the ring and the L-shaped block (thin
#: strokes or a hollow centre give a poor seat for the object above).
STACKABLE = ("block", "shorter_block", "cross", "flower", "heart", "triangle", "pentagon", "hexagon", "round",
             "star", "diamond")


@register
class FollowOrder(VimaTask):
    """11. Stack objects in this order {frame1} {frame2} {frame3}.

    Three stackable dragged objects and one distractor. The stack is built on a free spot of
    the table: frame 1 shows the first object moved there, frame 2 the second on top of it,
    frame 3 the third on top (the objects not yet moved are shown where they are).
    Progress (``state.progress["stacked"]``): the number of objects, counted from the bottom in
    the shown order, that are within 0.1 m (xy) of the spot, each resting above the previous.
    Success: all three stacked in order. Failure: an object reaches the spot before its turn
    (out of order), the distractor is put on the spot, the stack loses a level it had reached,
    or a dragged object leaves the workspace.
    """

    name = "follow_order"
    description = "Stack objects in this order {frame1} {frame2} {frame3}."

    def _sample(self, rng: np.random.Generator, level: Level, seed: int) -> Episode:
        stackable = [s for s in level.dragged_shapes if s in STACKABLE]
        if not stackable:
            raise ValueError(f"level {level.name} has no stackable dragged shape for follow_order")
        # at L3 only diamond, hexagon, round and star stack: repeated shapes are told apart by
        # texture (pick_objects keeps every (shape, texture) pair distinct)
        shapes = [str(choice(rng, stackable)) for _ in range(3)]
        objs = pick_objects(rng, level, ["dragged"] * 3 + ["distractor"], shapes=shapes + [None])
        radii = [_radius(o) for o in objs]
        xy = sample_positions(rng, radii + [max(radii[:3])], self.config, gap=0.03)
        for o, (x, y) in zip(objs, xy[:4], strict=True):
            o.x, o.y, o.yaw = float(x), float(y), float(rng.uniform(-math.pi, math.pi))
        spot = [float(xy[4][0]), float(xy[4][1])]
        order = [0, 1, 2]  # the object order is shuffled by Task.sample, so this is random
        assets, z = {}, 0.0
        stacked: dict[int, tuple[float, ...]] = {}
        for k, i in enumerate(order):
            stacked[i] = (spot[0], spot[1], objs[i].yaw, z)  # z = bottom of the object
            z += _height(objs[i])
            poses = {j: (o.x, o.y, o.yaw) for j, o in enumerate(objs)} | stacked
            assets[f"frame{k + 1}"] = AssetSpec("scene", dict(poses))
        a, b, c = (objs[i].description for i in order)
        return Episode(self.suite, self.name, level.name, seed, objs,
                       prompt="Stack objects in this order {frame1} {frame2} {frame3}.",
                       assets=assets,
                       text_prompt=(f"Stack objects in this order: the {a} at {_at(spot)}, then the {b} "
                                    f"on top of it, then the {c} on top of the {b}."),
                       params={"order_indices": order, "distractor_indices": [3], "spot": spot},
                       n_oracle_steps=3)

    def _stacked(self, state: TaskState) -> int:
        """How many objects of the order, from the bottom, sit at the spot, each on the last."""
        p = state.episode.params
        count, prev = 0, None
        for i in p["order_indices"]:
            if not near(state, i, p["spot"], self.pos_threshold):
                break
            z = state.world.pose(i)[2]
            if prev is not None:
                pz, ph = state.world.pose(prev)[2], _height(state.episode.objects[prev])
                if z < pz + 0.5 * ph:  # beside the lower object, not on it
                    break
            count, prev = count + 1, i
        return count

    def judge(self, state: TaskState) -> Verdict:
        p = state.episode.params
        order = p["order_indices"]
        fail = self.common_failure(state, order) or distractor_at(
            state, p["distractor_indices"], p["spot"], self.pos_threshold)
        if fail:
            return fail
        count, before = self._stacked(state), state.progress.get("stacked", 0)
        if count < before:
            return Verdict("failure", count / 3, f"the stack lost level {count + 1}")
        for j in order[count:]:
            if near(state, j, p["spot"], self.pos_threshold):
                return Verdict("failure", count / 3,
                               f"{state.episode.objects[j].name} was stacked out of order")
        state.progress["stacked"] = count
        if count == len(order):
            return Verdict("success", 1.0)
        return Verdict("ongoing", count / 3)

    def oracle(self, state: TaskState) -> Iterator[Action]:
        p = state.episode.params
        prev = None
        for i in p["order_indices"]:
            # aim at the top of the stack as it stands (where the last object really landed)
            target = p["spot"] if prev is None else state.xy(prev)
            yield move_object(state, i, target)
            prev = i
