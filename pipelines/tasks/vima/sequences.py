"""Tasks 16 and 17: manipulate_old_neighbor and pick_in_order_then_restore (memory tasks).

Both are pick-place sequences whose later steps refer to the scene as it *was*.

* manipulate_old_neighbor: five objects stand in a 3 x 2 grid (3 rows along the top image's
  vertical, 2 columns along its horizontal; one of the six cells is empty) and a base stands
  beside the grid. Directions are top-camera image directions: north = image up = +x,
  south = image down = -x, west = image left = +y, east = image right = -y. "The object
  that was previously at its north" is the object in the grid cell north of the dragged
  object's cell; once the dragged object has gone into the base that cell must be recalled.
* pick_in_order_then_restore: one dragged object starts inside one of three containers; it
  must visit two named containers in order and then return to the first one, which the
  prompt does not show.

Example:
    >>> from pipelines.tasks import get_task, load_suite
    >>> ep = get_task("vima", "manipulate_old_neighbor").sample(load_suite().level("L1"), seed=0)
    >>> ep.params["direction"] in ("north", "south", "east", "west"), ep.n_oracle_steps
    (True, 2)
    >>> ep = get_task("vima", "pick_in_order_then_restore").sample(load_suite().level("L3"), seed=0)
    >>> len(ep.params["sequence_indices"]), ep.n_oracle_steps
    (3, 3)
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
    footprint_radius,
    register,
)
from pipelines.tasks.common import distractor_at, move_object, near, pick_objects, place
from pipelines.tasks.vima.base import VimaTask

#: grid cell offset (rows along +x, columns along +y) of each image direction
DIRECTIONS = {"north": (1, 0), "south": (-1, 0), "west": (0, 1), "east": (0, -1)}
ROWS, COLS = 3, 2
ROW_PITCH = 0.13  # m between rows (x): objects are at most ~0.1 m across, upright (yaw 0)
COL_PITCH = 0.17  # m between columns (y)


@register
class ManipulateOldNeighbor(VimaTask):
    """16. First put {dragged} into {base} then put the object that was previously at its
    {direction} into the same {base}.

    Success: the dragged object reached the base (within 0.1 m) first, then its old
    neighbour is within 0.1 m of the base while the dragged object still is. Failure: the
    neighbour moved (more than 0.05 m from its cell) or reached the base before the dragged
    object was in the base; another grid object is at the base; a target left the workspace.
    """

    name = "manipulate_old_neighbor"
    description = ("First put {dragged} into {base} then put the object that was previously at its "
                   "{direction} into the same {base}.")
    moved_threshold = 0.05  # a neighbour further than this from its cell has been moved

    def _sample(self, rng: np.random.Generator, level: Level, seed: int) -> Episode:
        cells = [(r, c) for r in range(ROWS) for c in range(COLS)]
        d_cell = cells[int(rng.integers(len(cells)))]
        dirs = [k for k, (dr, dc) in DIRECTIONS.items()
                if 0 <= d_cell[0] + dr < ROWS and 0 <= d_cell[1] + dc < COLS]
        direction = str(rng.choice(dirs))
        dr, dc = DIRECTIONS[direction]
        n_cell = (d_cell[0] + dr, d_cell[1] + dc)
        free = [c for c in cells if c not in (d_cell, n_cell)]
        empty = free[int(rng.integers(len(free)))]
        others = [c for c in free if c != empty]
        # five distinct grid objects (at L3: 5 dragged shapes x 10 textures) and the base
        objs = pick_objects(rng, level, ["dragged", "neighbor", "distractor", "distractor", "distractor",
                                         "base"])
        # the grid on one side of the workspace (its columns toward +y or -y), the base beside it
        side = int(rng.choice([-1, 1]))
        x0 = 0.5 - ROW_PITCH + float(rng.uniform(-0.01, 0.01))
        y_outer = side * float(rng.uniform(0.27, 0.33))
        for o, (r, c) in zip(objs[:5], [d_cell, n_cell, *others], strict=True):
            # column 1 lies toward +y (image left) of column 0
            o.x = x0 + r * ROW_PITCH
            o.y = y_outer - (COL_PITCH if side > 0 else 0.0) + c * COL_PITCH
            o.yaw = 0.0
            o.meta["fixed_pose"] = True
            o.meta["cell"] = (r, c)
        place(rng, objs, self.config)  # only the base is free
        d, b = objs[0], objs[5]
        prompt = ("First put {dragged} into {base} then put the object that was previously at its "
                  f"{direction} into the same {{base}}.")
        text = (f"First put the {d.description} into the {b.description} then put the object that was "
                f"previously at its {direction} into the same {b.description}.")
        return Episode(self.suite, self.name, level.name, seed, objs, prompt=prompt,
                       assets={"dragged": AssetSpec("object", {0: (0, 0, 0)}),
                               "base": AssetSpec("object", {5: (0, 0, 0)})},
                       text_prompt=text,
                       params={"dragged_idx": 0, "neighbor_idx": 1, "base_idx": 5,
                               "distractor_indices": [2, 3, 4], "direction": direction,
                               "dragged_cell": list(d_cell), "empty_cell": list(empty)},
                       n_oracle_steps=2)

    def judge(self, state: TaskState) -> Verdict:
        p = state.episode.params
        d, nb, base = p["dragged_idx"], p["neighbor_idx"], p["base_idx"]
        fail = self.common_failure(state, [d, nb]) or distractor_at(
            state, p["distractor_indices"], base, self.pos_threshold)
        if fail:
            return fail
        d_in = near(state, d, base, self.pos_threshold)
        if not state.progress.get("dragged_done"):
            if state.dist(nb, state.initial_poses[nb][:2]) > self.moved_threshold:
                return Verdict("failure", 0.0, "the old neighbour moved before the dragged object was "
                                               "in the base")
            if d_in:
                state.progress["dragged_done"] = True
            return Verdict("ongoing", 0.5 if d_in else 0.0)
        if d_in and near(state, nb, base, self.pos_threshold):
            return Verdict("success", 1.0)
        return Verdict("ongoing", 0.5)

    def oracle(self, state: TaskState) -> Iterator[Action]:
        p = state.episode.params
        yield move_object(state, p["dragged_idx"], state.xy(p["base_idx"]))
        yield move_object(state, p["neighbor_idx"], state.xy(p["base_idx"]))


def floor_height(shape: str, scale: float = 1.0, radius: float = 0.03) -> float:
    """Height of what an object at a container's centre rests on (its floor, boards or the table).

    The top of the highest part whose footprint box comes within ``radius`` of the centre
    (walls and rims are further out).
    """
    top = 0.0
    for part in get_shape(shape).parts(scale):
        if part.kind == "prism":
            reach = max(math.hypot(*v) for v in part.polygon)
            ext = (reach, reach)
        elif part.kind == "cylinder":
            ext = (part.size[0], part.size[0])
        else:
            c, s = abs(math.cos(part.yaw)), abs(math.sin(part.yaw))
            ext = (c * part.size[0] + s * part.size[1], s * part.size[0] + c * part.size[1])
        if abs(part.pos[0]) - ext[0] <= radius and abs(part.pos[1]) - ext[1] <= radius:
            top = max(top, part.pos[2] + part.size[2])
    return top


@register
class PickInOrderThenRestore(VimaTask):
    """17. Put {dragged} into {base1} then {base2}. Finally restore it into its original container.

    The dragged object starts inside one of three containers (the original, not shown in the
    prompt). Success: it reaches base1, then base2, then the original (each within 0.05 m of
    the container's centre), in that order. Failure on any deviation: after an action the
    object is within 0.1 m of a container that is neither the one it is in nor the next one
    of the sequence (a wrong container, or the right one out of order); or it left the
    workspace. Putting it down outside every container is allowed (it is no progress).
    """

    name = "pick_in_order_then_restore"
    description = "Put {dragged} into {base1} then {base2}. Finally restore it into its original container."
    reach_threshold = 0.05  # benchmark.md: the order is checked at 0.05 m

    def _sample(self, rng: np.random.Generator, level: Level, seed: int) -> Episode:
        # three containers with distinct (shape, texture): at L3 the pool has two base shapes
        # (pan, pallet), so two of them may share a shape and differ by texture
        objs = pick_objects(rng, level, ["dragged", "base", "base", "base"])
        place(rng, objs[1:], self.config, gap=0.03)
        # the dragged object starts in container 1 (the original), at its centre, on its floor
        d, orig = objs[0], objs[1]
        d.x, d.y = orig.x, orig.y
        d.yaw = float(rng.uniform(-math.pi, math.pi))
        d.z = floor_height(orig.shape, orig.scale) + 0.002
        if footprint_radius(d.shape, d.scale) > 0.08:  # pragma: no cover - catalogue sizes keep it inside
            raise ValueError(f"{d.shape} is too large to start inside a container")
        b1, b2 = objs[2], objs[3]
        text = (f"Put the {d.description} into the {b1.description} then the {b2.description}. "
                "Finally restore it into its original container.")
        return Episode(self.suite, self.name, level.name, seed, objs,
                       prompt="Put {dragged} into {base1} then {base2}. Finally restore it into its "
                              "original container.",
                       assets={"dragged": AssetSpec("object", {0: (0, 0, 0)}),
                               "base1": AssetSpec("object", {2: (0, 0, 0)}),
                               "base2": AssetSpec("object", {3: (0, 0, 0)})},
                       text_prompt=text,
                       params={"dragged_idx": 0, "original_idx": 1, "sequence_indices": [2, 3, 1],
                               "base_indices": [1, 2, 3]},
                       n_oracle_steps=3)

    def judge(self, state: TaskState) -> Verdict:
        p = state.episode.params
        d, seq = p["dragged_idx"], p["sequence_indices"]
        fail = self.common_failure(state, [d])
        if fail:
            return fail
        stage = state.progress.get("stage", 0)
        current = p["original_idx"] if stage == 0 else seq[stage - 1]
        nxt = seq[stage]
        if near(state, d, nxt, self.reach_threshold):
            stage += 1
            state.progress["stage"] = stage
            if stage == len(seq):
                return Verdict("success", 1.0)
            return Verdict("ongoing", stage / len(seq))
        for b in p["base_indices"]:
            if b not in (current, nxt) and near(state, d, b, self.pos_threshold):
                return Verdict("failure", stage / len(seq),
                               f"{state.episode.objects[d].name} went into {state.episode.objects[b].name} "
                               f"out of order")
        return Verdict("ongoing", stage / len(seq))

    def oracle(self, state: TaskState) -> Iterator[Action]:
        p = state.episode.params
        for b in p["sequence_indices"]:
            yield move_object(state, p["dragged_idx"], state.xy(b))
