"""Tasks 6-9, 14 and 15: novel concepts (made-up adjectives and nouns), twist, same texture / shape.

novel_adj, novel_noun and novel_adj_and_noun ground made-up words ("daxer", "dax") from prompt
images; twist learns a rotation angle from three before/after scene pairs; same_texture and
same_shape put every object that shares an attribute with a container into it.

Demonstration objects (the adjective demos, the twist demos, the novel-adjective "prototype")
are separate objects with ``meta["asset_only"] = True``: the world parks them out of view, so
they only appear in prompt images and are never judged or moved by the oracle.

Example:
    >>> from pipelines.tasks import get_task, load_suite
    >>> ep = get_task("vima", "novel_adj").sample(load_suite().level("L1"), seed=2)
    >>> ep.prompt.count("than"), ep.params["meaning"] in ("taller", "shorter", "lighter", "darker")
    (3, True)
    >>> sorted(k for k in ep.assets if not k.startswith("demo"))
    ['base', 'dragged']
    >>> ep = get_task("vima", "twist").sample(load_suite().level("L3"), seed=0)
    >>> ep.params["angle"] in (30, 60, 90, 120, 150), len(ep.params["target_indices"]) in (1, 2)
    (True, True)
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np

from pipelines.sim import textures as tex
from pipelines.sim.shapes import get_shape
from pipelines.sim.world import ObjectInstance
from pipelines.tasks.base import (
    Action,
    AssetSpec,
    Episode,
    Level,
    Task,
    TaskState,
    Verdict,
    register,
    yaw_error,
)
from pipelines.tasks.common import choice, distractor_at, move_object, near, place
from pipelines.tasks.vima.base import VimaTask

ADJECTIVES = ("daxer", "blicker", "modier", "kobar")
NOUNS = ("dax", "blicket", "wug", "zup")
OPPOSITE = {"taller": "shorter", "shorter": "taller", "lighter": "darker", "darker": "lighter"}
#: colours whose plain and dark_ textures both exist in the catalogue (the lighter / darker pairs)
HUES = ("red", "green", "blue", "yellow", "purple", "cyan", "orange", "pink")
#: object scales for "tall" and "short": scale also scales the footprint, so the tall object is
#: larger from above too; the ranges keep a >= 1.47x height ratio and a tall object fits a bowl
TALL_SCALE = (1.15, 1.25)
SHORT_SCALE = (0.65, 0.78)
TWIST_ANGLES = (30, 60, 90, 120, 150)


# ------------------------------------------------------------------------------ helpers
def _obj(shape: str, texture: str, role: str, scale: float = 1.0, **meta) -> ObjectInstance:
    return ObjectInstance(shape, texture, scale=scale, meta={"role": role, **meta})


def _scale(rng: np.random.Generator, lo_hi: tuple[float, float] = (0.9, 1.1)) -> float:
    return float(rng.uniform(*lo_hi))


def colour_pairs(textures: tuple[str, ...]) -> list[tuple[str, str]]:
    """(light, dark) texture pairs whose both members are in ``textures``."""
    return [(h, f"dark_{h}") for h in HUES if h in textures and f"dark_{h}" in textures]


def _meanings(level: Level) -> list[str]:
    # lighter / darker need a plain + dark_ pair in the level's dragged pool; L3's held-out pool
    # has none (only dark_cyan), so there the adjective always means taller / shorter
    return ["taller", "shorter"] + (["lighter", "darker"] if colour_pairs(level.dragged_textures) else [])


def _variant_pair(rng: np.random.Generator, level: Level, meaning: str, shape: str, role_more: str,
                  role_less: str, **meta) -> tuple[ObjectInstance, ObjectInstance]:
    """Two objects of ``shape``: the first has more of ``meaning`` than the second.

    Height: same texture, tall vs short scale. Colour: same scale, plain vs dark_ texture.
    """
    if meaning in ("taller", "shorter"):
        t = str(choice(rng, level.dragged_textures))
        tall = _obj(shape, t, "", _scale(rng, TALL_SCALE), **meta)
        short = _obj(shape, t, "", _scale(rng, SHORT_SCALE), **meta)
        more, less = (tall, short) if meaning == "taller" else (short, tall)
    else:
        light, dark = colour_pairs(level.dragged_textures)[int(rng.integers(len(colour_pairs(
            level.dragged_textures))))]
        s = _scale(rng)
        lo, hi = _obj(shape, light, "", s, **meta), _obj(shape, dark, "", s, **meta)
        more, less = (hi, lo) if meaning == "darker" else (lo, hi)
    more.meta["role"], less.meta["role"] = role_more, role_less
    return more, less


def _unique(rng: np.random.Generator, shapes, textures, role: str,
            taken: list[ObjectInstance]) -> ObjectInstance:
    """An object of ``role`` whose (shape, texture) differs from those ``taken`` (a unique description)."""
    used = {(o.shape, o.texture) for o in taken}
    for _ in range(100):
        o = _obj(str(choice(rng, shapes)), str(choice(rng, textures)), role, _scale(rng))
        if (o.shape, o.texture) not in used:
            return o
    return o


def _neutral_texture(rng: np.random.Generator, level: Level, exclude: tuple[str, ...]) -> str:
    """A texture that is neither plain nor dark, so a prototype image hints at no shade."""
    pool = [t for t in level.dragged_textures if t not in exclude
            and tex.get_texture(t).family not in ("plain", "dark")]
    return str(choice(rng, pool or [t for t in level.dragged_textures if t not in exclude]))


class _AdjectivePlan:
    """The per-episode adjective: made-up word, meaning, adverb, and the scene pair + demos."""

    def __init__(self, rng: np.random.Generator, level: Level, shape: str):
        self.word = str(choice(rng, ADJECTIVES))
        self.meaning = str(choice(rng, _meanings(level)))
        self.adv = "less " if rng.random() < 0.5 else ""
        #: the property the target has, in plain words ("less daxer" flips the meaning)
        self.plain = OPPOSITE[self.meaning] if self.adv else self.meaning
        more, less = _variant_pair(rng, level, self.meaning, shape, "more", "less")
        self.dragged, self.opposite = (less, more) if self.adv else (more, less)
        self.dragged.meta["role"], self.opposite.meta["role"] = "dragged", "opposite"
        # the {dragged} / {noun} image: the same shape, shown so that it reveals neither member
        # of the pair (height: the shared texture at scale 1; colour: a texture of no shade)
        proto_tex = (self.dragged.texture if self.meaning in ("taller", "shorter")
                     else _neutral_texture(rng, level, (self.dragged.texture, self.opposite.texture)))
        self.prototype = _obj(shape, proto_tex, "prototype", 1.0, asset_only=True)
        self.demos = [_variant_pair(rng, level, self.meaning, str(choice(rng, level.dragged_shapes)),
                                    "demo", "demo", asset_only=True) for _ in range(3)]

    def demo_objects(self) -> list[ObjectInstance]:
        return [o for pair in self.demos for o in pair]

    def demo_prompt(self, first: int) -> tuple[str, dict[str, AssetSpec]]:
        """The three "{demo_a} is {adj} than {demo_b}." lines; demo objects start at ``first``."""
        lines, assets = [], {}
        for k in range(3):
            a, b = f"demo_a{k + 1}", f"demo_b{k + 1}"
            lines.append(f"{{{a}}} is {self.word} than {{{b}}}.")
            assets[a] = AssetSpec("object", {first + 2 * k: (0, 0, 0)})
            assets[b] = AssetSpec("object", {first + 2 * k + 1: (0, 0, 0)})
        return " ".join(lines), assets

    def text_name(self, obj: ObjectInstance) -> str:
        """The dragged object as a single-modal prompt names it: height pairs share the
        description, colour pairs differ in it, so only the shape is named for colour."""
        return obj.description if self.meaning in ("taller", "shorter") else get_shape(obj.shape).display

    def params(self) -> dict:
        return {"adjective": self.word, "meaning": self.meaning, "adverb": self.adv.strip(),
                "plain": self.plain}


def _base(rng: np.random.Generator, level: Level, scale: float = 1.0, shape: str | None = None,
          texture: str | None = None) -> ObjectInstance:
    return _obj(shape or str(choice(rng, level.base_shapes)),
                texture or str(choice(rng, level.base_textures)), "base", scale)


def _into_base_verdict(task: Task, state: TaskState, targets: list[int], others: list[int], base: int,
                       threshold: float) -> Verdict:
    """Common judge: failure if a target left the workspace or a non-target is at the base;
    success when every target is within ``threshold`` of the base."""
    fail = task.common_failure(state, targets) or distractor_at(state, others, base, threshold)
    if fail:
        return fail
    inside = [near(state, i, base, threshold) for i in targets]
    if all(inside):
        return Verdict("success", 1.0)
    return Verdict("ongoing", sum(inside) / len(targets))


# ------------------------------------------------------------------------------ 6. novel_adj
@register
class NovelAdj(VimaTask):
    """6. Three "{demo_a} is daxer than {demo_b}." lines define a made-up adjective (taller,
    shorter, lighter or darker; "less" flips it), then "Put the {adv}{adj} {dragged} into the
    {base}."

    The scene has the base, the dragged object and one object of the same shape with the
    opposite adjective. Success: the dragged object within 0.1 m of the base. Failure: the
    opposite object within 0.1 m of the base, or the dragged object leaves the workspace.

    The text prompt (for single-modal agents, which cannot see the demos) states the resolved
    adjective in plain words: "Put the taller red block into the green bowl."
    """

    name = "novel_adj"
    description = "Put the {adv}{adj} {dragged} into the {base}."

    def _sample(self, rng: np.random.Generator, level: Level, seed: int) -> Episode:
        plan = _AdjectivePlan(rng, level, str(choice(rng, level.dragged_shapes)))
        base = _base(rng, level)
        objs = [base, plan.dragged, plan.opposite, plan.prototype, *plan.demo_objects()]
        place(rng, objs, self.config)
        demo_text, assets = plan.demo_prompt(first=4)
        assets |= {"dragged": AssetSpec("object", {3: (0, 0, 0)}),
                   "base": AssetSpec("object", {0: (0, 0, 0)})}
        return Episode(self.suite, self.name, level.name, seed, objs,
                       prompt=f"{demo_text} Put the {plan.adv}{plan.word} {{dragged}} into the {{base}}.",
                       assets=assets,
                       text_prompt=f"Put the {plan.plain} {plan.text_name(plan.dragged)} into the "
                                   f"{base.description}.",
                       params={"dragged_idx": 1, "base_idx": 0, "opposite_idx": 2, "distractor_indices": [2],
                               **plan.params()},
                       n_oracle_steps=1)

    def judge(self, state: TaskState) -> Verdict:
        p = state.episode.params
        return _into_base_verdict(self, state, [p["dragged_idx"]], p["distractor_indices"], p["base_idx"],
                                  self.pos_threshold)

    def oracle(self, state: TaskState) -> Iterator[Action]:
        p = state.episode.params
        yield move_object(state, p["dragged_idx"], state.xy(p["base_idx"]))


# ------------------------------------------------------------------------------ 7. novel_noun
@register
class NovelNoun(VimaTask):
    """7. "This is a dax {obj1}. This is a blicket {obj2}. Put a dax into a blicket."

    The made-up nouns name the scene's dragged object and base (their prompt images are those
    objects). Success: the dragged object within 0.1 m of the base. Failure: the distractor
    within 0.1 m of the base, or the dragged object leaves the workspace.
    """

    name = "novel_noun"
    description = "This is a {noun1} {obj1}. This is a {noun2} {obj2}. Put a {noun1} into a {noun2}."

    def _sample(self, rng: np.random.Generator, level: Level, seed: int) -> Episode:
        n1, n2 = (str(n) for n in rng.choice(NOUNS, size=2, replace=False))
        dragged = _obj(str(choice(rng, level.dragged_shapes)), str(choice(rng, level.dragged_textures)),
                       "dragged", _scale(rng))
        base = _base(rng, level)
        dis = _unique(rng, level.dragged_shapes, level.dragged_textures, "distractor", [dragged])
        objs = [dragged, base, dis]
        place(rng, objs, self.config)
        return Episode(self.suite, self.name, level.name, seed, objs,
                       prompt=f"This is a {n1} {{obj1}}. This is a {n2} {{obj2}}. Put a {n1} into a {n2}.",
                       assets={"obj1": AssetSpec("object", {0: (0, 0, 0)}),
                               "obj2": AssetSpec("object", {1: (0, 0, 0)})},
                       text_prompt=f"This is a {n1} {dragged.description}. This is a {n2} "
                                   f"{base.description}. Put a {n1} into a {n2}.",
                       params={"dragged_idx": 0, "base_idx": 1, "distractor_indices": [2],
                               "noun1": n1, "noun2": n2},
                       n_oracle_steps=1)

    judge = NovelAdj.judge
    oracle = NovelAdj.oracle


# ------------------------------------------------------------------------------ 8. novel_adj_and_noun
@register
class NovelAdjAndNoun(VimaTask):
    """8. Tasks 6 and 7 combined: "This is a dax {obj1}. This is a blicket {obj2}." + three
    adjective demo lines + "Put the {adv}{adj} dax into the blicket."

    {obj1} shows the dragged shape without revealing which of the two same-shape objects is
    meant (as novel_adj's {dragged}); {obj2} is the base. The scene has the base, the dragged
    object, the same-shape object of the opposite adjective and two distractors of other
    shapes. Success: the dragged object within 0.1 m of the base. Failure: any other object
    within 0.1 m of the base, or the dragged object leaves the workspace. An L4-only task.
    """

    name = "novel_adj_and_noun"
    description = ("This is a {noun1} {obj1}. This is a {noun2} {obj2}. ... "
                   "Put the {adv}{adj} {noun1} into the {noun2}.")

    def _sample(self, rng: np.random.Generator, level: Level, seed: int) -> Episode:
        n1, n2 = (str(n) for n in rng.choice(NOUNS, size=2, replace=False))
        shape = str(choice(rng, level.dragged_shapes))
        plan = _AdjectivePlan(rng, level, shape)
        base = _base(rng, level)
        # distractors have other shapes, so the noun (a shape) singles out the same-shape pair
        others = [s for s in level.dragged_shapes if s != shape] or list(level.dragged_shapes)
        dis: list[ObjectInstance] = []
        for _ in range(2):
            dis.append(_unique(rng, others, level.dragged_textures, "distractor", dis))
        objs = [base, plan.dragged, plan.opposite, *dis, plan.prototype, *plan.demo_objects()]
        place(rng, objs, self.config)
        demo_text, assets = plan.demo_prompt(first=6)
        assets |= {"obj1": AssetSpec("object", {5: (0, 0, 0)}), "obj2": AssetSpec("object", {0: (0, 0, 0)})}
        return Episode(self.suite, self.name, level.name, seed, objs,
                       prompt=f"This is a {n1} {{obj1}}. This is a {n2} {{obj2}}. {demo_text} "
                              f"Put the {plan.adv}{plan.word} {n1} into the {n2}.",
                       assets=assets,
                       text_prompt=f"This is a {n1} {plan.text_name(plan.dragged)}. This is a {n2} "
                                   f"{base.description}. Put the {plan.plain} {n1} into the {n2}.",
                       params={"dragged_idx": 1, "base_idx": 0, "opposite_idx": 2,
                               "distractor_indices": [2, 3, 4],
                               "noun1": n1, "noun2": n2, **plan.params()},
                       n_oracle_steps=1)

    judge = NovelAdj.judge
    oracle = NovelAdj.oracle


# ------------------------------------------------------------------------------ 9. twist
@register
class Twist(VimaTask):
    """9. '"Twist" is defined as rotating an object by a specific angle. For examples: From
    {before_1} to {after_1}. ... Now twist all {texture} objects.'

    Three before/after scene pairs (of demo objects) show one angle in 30..150 degrees
    (counter-clockwise seen from the top camera). The scene has 3 objects, 1-2 of them (the
    targets) share the named texture and have asymmetric shapes. Success: every target within
    0.05 m of its initial position and within 15 degrees of its initial yaw + the angle.
    Failure (our rule): a non-target moved (more than 0.05 m, or, for a shape whose rotation is
    visible, more than 15 degrees), or a target left the workspace.

    The text prompt describes each demo scene by its object and yaw in degrees, so a
    single-modal agent still has to infer the angle.
    """

    name = "twist"
    description = "Now twist all {texture} objects."
    pos_threshold = 0.05
    yaw_tolerance = math.radians(15)

    def _sample(self, rng: np.random.Generator, level: Level, seed: int) -> Episode:
        asym = [s for s in level.dragged_shapes if get_shape(s).asymmetric]
        if not asym:
            raise ValueError(f"level {level.name} has no asymmetric dragged shape for twist")
        angle = int(rng.choice(TWIST_ANGLES))
        n_t = int(rng.integers(1, 3))
        t = str(choice(rng, level.dragged_textures))
        # targets share the texture; at L3 the only asymmetric shape is letter_r, so two targets
        # may be the same letter (the texture, not the shape, singles out the targets)
        tshapes = [str(s) for s in rng.choice(asym, size=n_t, replace=len(asym) < n_t)]
        targets = [_obj(s, t, "target", _scale(rng)) for s in tshapes]
        others: list[ObjectInstance] = []
        for _ in range(3 - n_t):
            # a non-target often has a target's shape, so only the texture tells them apart
            shapes = [tshapes[0]] if rng.random() < 0.5 else list(level.dragged_shapes)
            others.append(_unique(rng, shapes, [x for x in level.dragged_textures if x != t], "distractor",
                                  others))
        demos = [_obj(str(choice(rng, asym)), str(choice(rng, level.dragged_textures)), "demo", _scale(rng),
                      asset_only=True) for _ in range(3)]
        objs = [*targets, *others, *demos]
        place(rng, objs, self.config)
        cfg = self.config
        assets, words = {}, []
        for k, d in enumerate(demos):
            i = 3 + k
            x = float(rng.uniform(cfg.workspace_x[0] + 0.12, cfg.workspace_x[1] - 0.12))
            y = float(rng.uniform(cfg.workspace_y[0] + 0.15, cfg.workspace_y[1] - 0.15))
            y0 = int(rng.integers(0, 360))
            y1 = (y0 + angle) % 360
            assets[f"before_{k + 1}"] = AssetSpec("scene", {i: (x, y, math.radians(y0), 0.0)})
            assets[f"after_{k + 1}"] = AssetSpec("scene", {i: (x, y, math.radians(y1), 0.0)})
            words.append(f"From the {d.description} at {y0} degrees to the {d.description} at {y1} degrees.")
        tname = tex.get_texture(t).display
        head = '"Twist" is defined as rotating an object by a specific angle. For examples:'
        demo_prompt = " ".join(f"From {{before_{k}}} to {{after_{k}}}." for k in (1, 2, 3))
        return Episode(self.suite, self.name, level.name, seed, objs,
                       prompt=f"{head} {demo_prompt} Now twist all {tname} objects.",
                       assets=assets,
                       text_prompt=f"{head} {' '.join(words)} Now twist all {tname} objects.",
                       params={"target_indices": list(range(n_t)), "distractor_indices": list(range(n_t, 3)),
                               "angle": angle, "texture": t},
                       n_oracle_steps=n_t)

    def _target_yaw(self, state: TaskState, i: int) -> float:
        return float(state.initial_poses[i][3]) + math.radians(state.episode.params["angle"])

    def judge(self, state: TaskState) -> Verdict:
        p = state.episode.params
        fail = self.common_failure(state, p["target_indices"])
        if fail:
            return fail
        w, init = state.world, state.initial_poses
        for i in p["distractor_indices"]:
            sym = get_shape(state.episode.objects[i].shape).symmetry
            if not near(state, i, init[i][:2], self.pos_threshold) or \
                    yaw_error(w.pose(i)[3], init[i][3], sym) > self.yaw_tolerance:
                return Verdict("failure", 0.0, f"non-target {state.episode.objects[i].name} was moved")
        done = [near(state, i, init[i][:2], self.pos_threshold)
                and yaw_error(w.pose(i)[3], self._target_yaw(state, i), 360.0) <= self.yaw_tolerance
                for i in p["target_indices"]]
        if all(done):
            return Verdict("success", 1.0)
        return Verdict("ongoing", sum(done) / len(done))

    def oracle(self, state: TaskState) -> Iterator[Action]:
        for i in state.episode.params["target_indices"]:
            # the remaining turn from the current yaw, wrapped to (-pi, pi]
            turn = self._target_yaw(state, i) - float(state.world.pose(i)[3])
            turn = math.atan2(math.sin(turn), math.cos(turn))
            yield move_object(state, i, state.initial_poses[i][:2], turn)


# ------------------------------------------------------------------------------ 14 / 15
#: bases are drawn 1.25x their nominal size in tasks 14 and 15 so that two objects fit side by
#: side inside (a 1.25x bowl's inside is ~0.2 m across), matching the 0.125 m threshold
BIG_BASE = 1.25
SMALL_DRAGGED = (0.8, 0.95)


class _AllIntoBase(VimaTask):
    """Shared judge and oracle of tasks 14 and 15: put the two matching objects into the base."""

    pos_threshold = 0.125

    def judge(self, state: TaskState) -> Verdict:
        p = state.episode.params
        return _into_base_verdict(self, state, p["target_indices"], p["distractor_indices"], p["base_idx"],
                                  self.pos_threshold)

    GAP = 0.006  # clearance between the two objects in the base

    def _plan(self, state: TaskState, i: int, placed: list[int]) -> tuple[np.ndarray, float]:
        """Where object ``i``'s centre goes and by how much to turn it: beside the objects
        already in the base.

        The first object goes to one side of the base centre (along the base's x axis), the
        next to the other side of where the first actually is. Each is turned (in 15 degree
        steps) so that it reaches least far from the base centre, and offset along that side by
        its own extent, so that the two do not overlap and both stay inside the walls.
        """
        w = state.world
        b = state.episode.params["base_idx"]
        c = w.pose(b)[:2]
        if placed:
            v = w.pose(placed[-1])[:2] - c
            s = -v / np.linalg.norm(v) if np.linalg.norm(v) > 0.01 else -self._axis(state, b)
            # how far the objects already placed reach into this side of the base
            start = max(float(((w.surface_points(j)[:, :2] - c) @ s).max()) for j in placed) + self.GAP
            start = max(start, self.GAP / 2)
        else:
            s, start = self._axis(state, b), self.GAP / 2
        pts = w.surface_points(i)[:, :2] - w.pose(i)[:2]
        best = None
        for turn in np.radians(np.arange(0, 180, 15)):
            cr, sr = math.cos(turn), math.sin(turn)
            q = pts @ np.array([[cr, sr], [-sr, cr]])
            off = start - float((q @ s).min())
            reach = float(np.linalg.norm(q + off * s, axis=1).max())
            if best is None or reach < best[0] - 1e-4:
                best = (reach, off, float(turn))
        _, off, turn = best
        return c + off * s, turn

    @staticmethod
    def _axis(state: TaskState, b: int) -> np.ndarray:
        yaw = state.world.pose(b)[3]
        return np.array([math.cos(yaw), math.sin(yaw)])

    def oracle(self, state: TaskState) -> Iterator[Action]:
        p = state.episode.params
        placed: list[int] = []
        for i in p["target_indices"]:
            xy, turn = self._plan(state, i, placed)
            yield move_object(state, i, xy, turn)
            placed.append(i)


@register
class SameTexture(_AllIntoBase):
    """14. Put all objects with the same texture as {base} into it.

    2 objects share the base's texture, 1 distractor has another (often the shape of one of the
    matching ones). Success: both matching objects within 0.125 m of the base. Failure: the
    distractor within 0.125 m of the base, or a matching object leaves the workspace. An
    L4-only task; the shared texture is drawn from the dragged pool (the base takes it too).
    """

    name = "same_texture"
    description = "Put all objects with the same texture as {base} into it."

    def _sample(self, rng: np.random.Generator, level: Level, seed: int) -> Episode:
        t = str(choice(rng, level.dragged_textures))
        base = _base(rng, level, BIG_BASE, texture=t)
        shapes = [str(s) for s in rng.choice(level.dragged_shapes, size=2,
                                               replace=len(level.dragged_shapes) < 2)]
        match = [_obj(s, t, "target", _scale(rng, SMALL_DRAGGED)) for s in shapes]
        ds = shapes[0] if rng.random() < 0.5 else str(choice(rng, level.dragged_shapes))
        dis = _obj(ds, str(choice(rng, level.dragged_textures, exclude=[t])), "distractor",
                   _scale(rng, SMALL_DRAGGED))
        objs = [base, *match, dis]
        place(rng, objs, self.config)
        return Episode(self.suite, self.name, level.name, seed, objs,
                       prompt="Put all objects with the same texture as {base} into it.",
                       assets={"base": AssetSpec("object", {0: (0, 0, 0)})},
                       text_prompt=f"Put all objects with the same texture as the {base.description} "
                                   "into it.",
                       params={"base_idx": 0, "target_indices": [1, 2], "distractor_indices": [3],
                               "texture": t},
                       n_oracle_steps=2)


@register
class SameShape(_AllIntoBase):
    """15. Put all objects with the same profile as {base} into it.

    Profile is the shapes' ``profile`` ("square" or "round"; shapes with none are never used).
    2 dragged objects share the base's profile, 1 distractor has the other. Success: both
    matching objects within 0.125 m of the base. Failure: the distractor within 0.125 m of the
    base, or a matching object leaves the workspace.
    """

    name = "same_shape"
    description = "Put all objects with the same profile as {base} into it."

    def _sample(self, rng: np.random.Generator, level: Level, seed: int) -> Episode:
        by_profile = {p: [s for s in level.dragged_shapes if get_shape(s).profile == p]
                      for p in ("square", "round")}
        bases = [s for s in level.base_shapes if get_shape(s).profile in by_profile
                 and by_profile[get_shape(s).profile]
                 and by_profile["round" if get_shape(s).profile == "square" else "square"]]
        if not bases:
            raise ValueError(f"level {level.name} lacks the shapes of both profiles for same_shape")
        # the profile first (half square, half round where both have bases), then the base: most
        # base shapes are square, and a policy must not win by always assuming "square"
        prof = str(choice(rng, sorted({get_shape(b).profile for b in bases})))
        base = _base(rng, level, BIG_BASE, shape=str(choice(rng, [b for b in bases
                                                                   if get_shape(b).profile == prof])))
        same, other = by_profile[prof], by_profile["round" if prof == "square" else "square"]
        # at L3 the only square dragged shape is the diamond: then both matching objects are
        # diamonds, told apart by texture
        shapes = [str(s) for s in rng.choice(same, size=2, replace=len(same) < 2)]
        textures = [str(x) for x in rng.choice(level.dragged_textures, size=2, replace=False)]
        match = [_obj(s, x, "target", _scale(rng, SMALL_DRAGGED))
                 for s, x in zip(shapes, textures, strict=True)]
        # the distractor often shares a matching object's texture, so only the shape tells
        dt = textures[0] if rng.random() < 0.5 else str(choice(rng, level.dragged_textures))
        dis = _obj(str(choice(rng, other)), dt, "distractor", _scale(rng, SMALL_DRAGGED))
        objs = [base, *match, dis]
        place(rng, objs, self.config)
        return Episode(self.suite, self.name, level.name, seed, objs,
                       prompt="Put all objects with the same profile as {base} into it.",
                       assets={"base": AssetSpec("object", {0: (0, 0, 0)})},
                       text_prompt=f"Put all objects with the same profile as the {base.description} "
                                   "into it.",
                       params={"base_idx": 0, "target_indices": [1, 2], "distractor_indices": [3],
                               "profile": prof},
                       n_oracle_steps=2)
