"""Tasks 1 and 3: visual_manipulation and rotate (one pick-place each).

Example:
    >>> from pipelines.tasks import get_task, load_suite
    >>> ep = get_task("vima", "rotate").sample(load_suite().level("L1"), seed=1)
    >>> ep.params["angle"] in (30, 60, 90, 120, 150)
    True
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np

from pipelines.sim.shapes import get_shape
from pipelines.tasks.base import (
    Action,
    AssetSpec,
    Episode,
    Level,
    TaskState,
    Verdict,
    register,
    yaw_error,
)
from pipelines.tasks.common import distractor_at, move_object, near, pick_objects, place
from pipelines.tasks.vima.base import VimaTask


@register
class VisualManipulation(VimaTask):
    """1. Put the {dragged} into the {base}: dragged within 0.1 m of the base."""

    name = "visual_manipulation"
    description = "Put the {dragged} into the {base}."

    def _sample(self, rng: np.random.Generator, level: Level, seed: int) -> Episode:
        objs = pick_objects(rng, level, ["dragged", "base", "distractor"])
        place(rng, objs, self.config)
        d, b = objs[0], objs[1]
        return Episode(self.suite, self.name, level.name, seed, objs,
                       prompt="Put the {dragged} into the {base}.",
                       assets={"dragged": AssetSpec("object", {0: (0, 0, 0)}),
                               "base": AssetSpec("object", {1: (0, 0, 0)})},
                       text_prompt=f"Put the {d.description} into the {b.description}.",
                       params={"dragged_idx": 0, "base_idx": 1, "distractor_indices": [2]},
                       n_oracle_steps=1)

    def judge(self, state: TaskState) -> Verdict:
        p = state.episode.params
        fail = self.common_failure(state, [p["dragged_idx"]]) or distractor_at(
            state, p["distractor_indices"], p["base_idx"], self.pos_threshold)
        if fail:
            return fail
        if near(state, p["dragged_idx"], p["base_idx"], self.pos_threshold):
            return Verdict("success", 1.0)
        return Verdict("ongoing")

    def oracle(self, state: TaskState) -> Iterator[Action]:
        p = state.episode.params
        yield move_object(state, p["dragged_idx"], state.xy(p["base_idx"]))


@register
class Rotate(VimaTask):
    """3. Rotate the {dragged} {angle} degrees (counter-clockwise seen from the top camera)."""

    name = "rotate"
    description = "Rotate the {dragged} {angle} degrees."
    ANGLES = (30, 60, 90, 120, 150)
    yaw_tolerance = math.radians(15)

    def _sample(self, rng: np.random.Generator, level: Level, seed: int) -> Episode:
        asym = [s for s in level.dragged_shapes if get_shape(s).asymmetric]
        if not asym:
            raise ValueError(f"level {level.name} has no asymmetric dragged shape for rotate")
        objs = pick_objects(rng, level, ["dragged", "distractor"], shapes=[str(rng.choice(asym)), None])
        place(rng, objs, self.config)
        angle = int(rng.choice(self.ANGLES))
        d = objs[0]
        return Episode(self.suite, self.name, level.name, seed, objs,
                       prompt=f"Rotate the {{dragged}} {angle} degrees.",
                       assets={"dragged": AssetSpec("object", {0: (0, 0, 0)})},
                       text_prompt=f"Rotate the {d.description} {angle} degrees.",
                       params={"dragged_idx": 0, "distractor_indices": [1], "angle": angle},
                       n_oracle_steps=1)

    def judge(self, state: TaskState) -> Verdict:
        p = state.episode.params
        i = p["dragged_idx"]
        fail = self.common_failure(state, [i])
        if fail:
            return fail
        x0, y0, _, yaw0 = state.initial_poses[i]
        target = yaw0 + math.radians(p["angle"])
        sym = get_shape(state.episode.objects[i].shape).symmetry
        if near(state, i, (x0, y0), self.pos_threshold) and yaw_error(state.world.pose(i)[3], target, sym) \
                <= self.yaw_tolerance:
            return Verdict("success", 1.0)
        return Verdict("ongoing")

    def oracle(self, state: TaskState) -> Iterator[Action]:
        p = state.episode.params
        i = p["dragged_idx"]
        yield move_object(state, i, state.xy(i), math.radians(p["angle"]))
