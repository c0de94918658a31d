"""What every task shares: levels, episodes, prompt assets, actions, verdicts and the registry.

A :class:`Task` samples an :class:`Episode` for a level and a seed, judges the scene after
every action (:meth:`Task.judge`, which may keep per-episode progress for ordered tasks) and
has a scripted oracle (:meth:`Task.oracle`) that solves it from ground truth. Tasks know the
world (``pipelines.sim``) and nothing above it.

Example:
    >>> from pipelines.tasks import get_task, load_suite
    >>> suite = load_suite("vima")
    >>> task = get_task("vima", "visual_manipulation")
    >>> ep = task.sample(suite.level("L1"), seed=3)
    >>> ep.prompt
    'Put the {dragged} into the {base}.'
    >>> ep.horizon == task.oracle_steps(ep) + 2
    True
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

import numpy as np

from pipelines.sim.shapes import get_shape
from pipelines.sim.world import ObjectInstance, World, WorldConfig

Pose = tuple[float, ...]  # (x, y, yaw) or (x, y, yaw, z): z = height of the object's bottom


# ------------------------------------------------------------------------------ levels
@dataclass(frozen=True)
class Level:
    """One generalisation level of a suite: which objects, textures and tasks it uses.

    ``dragged_textures`` / ``base_textures`` are the texture pools for the two roles; at L2
    they are swapped relative to L1 (combinations never seen in training).
    """

    name: str
    tasks: tuple[str, ...]
    dragged_shapes: tuple[str, ...]
    base_shapes: tuple[str, ...]
    dragged_textures: tuple[str, ...]
    base_textures: tuple[str, ...]
    description: str = ""

    @property
    def textures(self) -> tuple[str, ...]:
        """All textures of the level (both roles), in a fixed order."""
        return tuple(dict.fromkeys(self.dragged_textures + self.base_textures))


# ------------------------------------------------------------------------------ episodes
@dataclass
class AssetSpec:
    """A prompt placeholder's content, rendered by the env from the episode's own objects.

    kind "object": one object alone at the workspace centre (its image and metadata).
    kind "scene": the listed objects at the listed poses, the others hidden (a scene image).
    """

    kind: Literal["object", "scene"]
    poses: dict[int, Pose]  # object index -> pose shown in the image

    @property
    def objects(self) -> list[int]:
        return sorted(self.poses)


@dataclass
class Episode:
    """A sampled task instance: everything needed to build, prompt, judge and solve it."""

    suite: str
    task: str
    level: str
    seed: int
    objects: list[ObjectInstance]
    prompt: str  # multimodal template with {placeholders}
    assets: dict[str, AssetSpec]  # placeholder -> content
    text_prompt: str  # single-modal rendering: placeholders named in words
    params: dict[str, Any] = field(default_factory=dict)  # task-specific (targets, angle ...)
    end_effector: Literal["suction", "spatula"] = "suction"
    n_oracle_steps: int = 1
    #: a suite's own horizon rule (ravens: the benchmark's max steps, >= 1.5x the oracle's);
    #: None = vima's rule, the oracle's step count + 2
    horizon_steps: int | None = None
    #: the ordered sub-instructions an expert follows, when the task defines them (ravens):
    #: dicts with text, positive, negative, kind, objects; empty = read off the actions
    subgoals: list[dict[str, Any]] = field(default_factory=list)

    @property
    def horizon(self) -> int:
        """Maximum number of actions: ``horizon_steps``, else the oracle's step count + 2 (benchmark.md)."""
        return self.horizon_steps if self.horizon_steps is not None else self.n_oracle_steps + 2

    def role(self, role: str) -> list[int]:
        """Indices of the objects whose ``meta['role']`` is ``role``, in scene order."""
        return [i for i, o in enumerate(self.objects) if o.meta.get("role") == role]

    def one(self, role: str) -> int:
        """The single object of ``role`` (ValueError if there is not exactly one)."""
        idx = self.role(role)
        if len(idx) != 1:
            raise ValueError(f"episode {self.task}/{self.seed} has {len(idx)} objects of role {role!r}")
        return idx[0]

    def summary(self) -> dict[str, Any]:
        """JSON-friendly description (objects, poses, prompt) for logs and equality checks."""
        return {
            "suite": self.suite, "task": self.task, "level": self.level, "seed": self.seed,
            "prompt": self.prompt, "text_prompt": self.text_prompt,
            "objects": [{"name": o.name, "shape": o.shape, "texture": o.texture,
                         "pose": [round(o.x, 6), round(o.y, 6), round(o.yaw, 6), round(o.z, 6)],
                         "scale": round(o.scale, 6), "role": o.meta.get("role")} for o in self.objects],
            "assets": {k: {"kind": a.kind, "poses": {str(i): [round(v, 6) for v in p]
                                                     for i, p in a.poses.items()}}
                       for k, a in self.assets.items()},
            "params": _jsonable(self.params),
            "horizon": self.horizon,
            "subgoals": [g["text"] for g in self.subgoals],
        }


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, float):
        return round(x, 6)
    return x


# ------------------------------------------------------------------------------ actions
@dataclass(frozen=True)
class Action:
    """One motion primitive. pick_place: ``pose0`` = pick (x, y), ``pose1`` = place (x, y),
    ``rotation`` = yaw change in radians. push: ``pose0`` = start, ``pose1`` = end."""

    primitive: Literal["pick_place", "push"]
    pose0: tuple[float, float]
    pose1: tuple[float, float]
    rotation: float = 0.0
    #: index into ``Episode.subgoals`` of the sub-instruction this action serves (oracles of
    #: tasks with a sub-goal plan set it; not part of the action itself)
    subgoal: int | None = field(default=None, compare=False)

    def to_dict(self) -> dict[str, Any]:
        return {"primitive": self.primitive, "pose0": list(self.pose0), "pose1": list(self.pose1),
                "rotation": self.rotation}


@dataclass(frozen=True)
class Verdict:
    """The judgement of the scene after an action."""

    status: Literal["ongoing", "success", "failure"]
    score: float = 0.0  # partial credit in [0, 1]
    reason: str = ""


ONGOING = Verdict("ongoing")


@dataclass
class TaskState:
    """What a task sees while judging or solving an episode: the world, the episode, the
    number of actions taken and a per-episode progress dict the task may use freely."""

    world: World
    episode: Episode
    steps: int = 0
    progress: dict[str, Any] = field(default_factory=dict)
    initial_poses: np.ndarray | None = None  # (N, 4) poses after the reset settled

    def xy(self, i: int) -> np.ndarray:
        return self.world.pose(i)[:2]

    def dist(self, i: int, target) -> float:
        """xy distance of object ``i`` to another object's centre (int) or a point."""
        t = self.xy(target) if isinstance(target, int | np.integer) else np.asarray(target, float)[:2]
        return float(np.linalg.norm(self.xy(i) - t))


# ------------------------------------------------------------------------------ helpers
def yaw_error(yaw: float, target: float, symmetry: float) -> float:
    """Smallest |yaw - target| in radians, modulo the shape's symmetry period (degrees)."""
    period = math.radians(symmetry) if symmetry > 0 else 0.0
    diff = yaw - target
    if period <= 0:
        return 0.0
    diff = (diff + period / 2) % period - period / 2
    return abs(diff)


def footprint_radius(shape: str, scale: float = 1.0) -> float:
    """Radius of the circle that encloses the shape's footprint (for collision-free placing)."""
    ex = get_shape(shape).extent
    return 0.5 * math.hypot(ex[0], ex[1]) * scale


class PlacementError(RuntimeError):
    """Raised when a sampler cannot place objects without overlap (retry with another seed)."""


def sample_positions(rng: np.random.Generator, radii: list[float], config: WorldConfig,
                     fixed: list[tuple[float, float, float]] | None = None, gap: float = 0.01,
                     tries: int = 2000, margin: float = 0.0) -> list[tuple[float, float]]:
    """Non-overlapping xy positions (circles of ``radii`` plus ``gap``) inside the workspace.

    ``fixed`` are (x, y, radius) circles already taken. Objects stay ``margin`` + radius
    inside the workspace edges, so they are wholly on it.
    """
    taken = list(fixed or [])
    out = []
    (x0, x1), (y0, y1) = config.workspace_x, config.workspace_y
    for r in radii:
        for _ in range(tries):
            x = rng.uniform(x0 + r + margin, x1 - r - margin)
            y = rng.uniform(y0 + r + margin, y1 - r - margin)
            if all(math.hypot(x - a, y - b) >= r + rb + gap for a, b, rb in taken):
                taken.append((x, y, r))
                out.append((x, y))
                break
        else:
            raise PlacementError(f"could not place {len(radii)} objects without overlap")
    return out


# ------------------------------------------------------------------------------ task
class Task:
    """Base class: subclasses set the class attributes and implement the three methods."""

    suite: ClassVar[str] = ""  # every task names its suite; register() refuses one that does not
    name: ClassVar[str] = ""
    description: ClassVar[str] = ""  # benchmark.md's one-line meaning
    end_effector: ClassVar[Literal["suction", "spatula"]] = "suction"
    #: xy distance under which an object counts as "at" / "in" a target (benchmark.md)
    pos_threshold: ClassVar[float] = 0.1

    def __init__(self, config: WorldConfig | None = None):
        self.config = config or WorldConfig()

    # -- to implement ---------------------------------------------------------------
    def _sample(self, rng: np.random.Generator, level: Level, seed: int) -> Episode:
        raise NotImplementedError

    def judge(self, state: TaskState) -> Verdict:
        """Success / failure / ongoing after the latest action (called after every step)."""
        raise NotImplementedError

    def oracle(self, state: TaskState) -> Iterator[Action]:
        """Scripted expert: yields actions computed from ground truth at the time of yielding."""
        raise NotImplementedError

    # -- shared -----------------------------------------------------------------------
    def oracle_steps(self, episode: Episode) -> int:
        """How many actions the oracle needs for ``episode`` (sets the horizon)."""
        return episode.n_oracle_steps

    def sample(self, level: Level, seed: int) -> Episode:
        """The episode for ``seed`` at ``level``: the same seed gives the same episode.

        Object order in the scene is shuffled so that no policy can rely on it.
        """
        if self.name not in level.tasks:
            raise ValueError(f"task {self.name!r} is not part of level {level.name}; "
                             f"that level has {list(level.tasks)}")
        ss = np.random.SeedSequence([int(seed), _stable(self.name), _stable(level.name)])
        for attempt in range(50):
            rng = np.random.default_rng(ss.spawn(attempt + 1)[-1])
            try:
                ep = self._sample(rng, level, seed)
            except PlacementError:
                continue
            order = rng.permutation(len(ep.objects))
            return _reorder(ep, order)
        raise PlacementError(f"{self.name}: no valid placement for seed {seed} after 50 attempts")

    def common_failure(self, state: TaskState, targets: list[int]) -> Verdict | None:
        """benchmark.md's common rule: a target left the workspace (failure), else None."""
        for i in targets:
            if not state.world.in_workspace(i, margin=0.02):
                return Verdict("failure", 0.0, f"{state.episode.objects[i].name} left the workspace")
        return None


def _stable(text: str) -> int:
    import zlib

    return zlib.crc32(text.encode())


def _reorder(ep: Episode, order: np.ndarray) -> Episode:
    """Permute the episode's objects; asset and param indices are remapped."""
    new_index = {int(old): new for new, old in enumerate(order)}
    ep.objects = [ep.objects[int(i)] for i in order]
    for k, o in enumerate(ep.objects):
        o.name = f"obj_{k}"
    for a in ep.assets.values():
        a.poses = {new_index[i]: p for i, p in a.poses.items()}
    ep.params = _remap(ep.params, new_index)
    ep.subgoals = _remap(ep.subgoals, new_index)
    return ep


def _remap(x: Any, m: dict[int, int]) -> Any:
    """Object indices in params live under keys ending in '_idx' / '_indices' (int or lists)."""
    if isinstance(x, dict):
        out = {}
        for k, v in x.items():
            if isinstance(k, str) and (k.endswith("_idx") or k.endswith("_indices")):
                out[k] = _map_idx(v, m)
            else:
                out[k] = _remap(v, m)
        return out
    if isinstance(x, list):
        return [_remap(v, m) for v in x]
    return x


def _map_idx(v: Any, m: dict[int, int]) -> Any:
    if isinstance(v, int | np.integer):
        return m[int(v)]
    if isinstance(v, list | tuple):
        return [_map_idx(w, m) for w in v]
    if isinstance(v, dict):
        return {(m[int(k)] if isinstance(k, int | np.integer) else k): _map_idx(w, m) for k, w in v.items()}
    return v


# ------------------------------------------------------------------------------ registry
_REGISTRY: dict[str, dict[str, type[Task]]] = {}


def register(cls: type[Task]) -> type[Task]:
    """Class decorator: make a task available as ``get_task(cls.suite, cls.name)``.

    A task must name its suite and itself (no task silently joins a default suite), and a
    (suite, name) pair is registered once.
    """
    if not cls.suite or not cls.name:
        raise ValueError(f"task class {cls.__qualname__} must set both `suite` and `name` "
                         f"(got suite={cls.suite!r}, name={cls.name!r})")
    prev = _REGISTRY.get(cls.suite, {}).get(cls.name)
    if prev is not None and prev is not cls and prev.__qualname__ != cls.__qualname__:
        raise ValueError(f"task {cls.suite}/{cls.name} is registered twice: {prev.__qualname__} and "
                         f"{cls.__qualname__}")
    _REGISTRY.setdefault(cls.suite, {})[cls.name] = cls
    return cls


def suites() -> list[str]:
    """Names of the registered suites."""
    _load_all()
    return sorted(_REGISTRY)


def task_names(suite: str) -> list[str]:
    """Task names of ``suite`` in registration order; unknown suite -> KeyError naming the valid."""
    _load_all()
    if suite not in _REGISTRY:
        raise KeyError(f"unknown suite {suite!r}; valid suites: {sorted(_REGISTRY)}")
    return list(_REGISTRY[suite])


def get_task(suite: str, name: str, config: WorldConfig | None = None) -> Task:
    """An instance of task ``name`` of ``suite``; unknown names list the valid ones."""
    names = task_names(suite)
    if name not in names:
        close = difflib.get_close_matches(name, names, n=3)
        raise KeyError(f"unknown task {name!r} in suite {suite!r}; did you mean {close}? "
                       f"valid tasks: {names}")
    return _REGISTRY[suite][name](config)


def order_tasks(suite: str, order: list[str]) -> None:
    """Put ``suite``'s registered tasks in ``order`` (a suite package's TASK_ORDER); others go last."""
    rank = {n: k for k, n in enumerate(order)}
    reg = _REGISTRY.get(suite, {})
    _REGISTRY[suite] = dict(sorted(reg.items(), key=lambda kv: rank.get(kv[0], len(rank))))


def suite_packages() -> list[str]:
    """The suite packages under ``pipelines/tasks/`` (each sub-package is one suite plug-in)."""
    import pkgutil

    import pipelines.tasks as pkg

    return sorted(m.name for m in pkgutil.iter_modules(pkg.__path__) if m.ispkg)


def _load_all() -> None:
    # importing the suite packages registers their tasks; a new suite is a new sub-package
    import importlib

    for name in suite_packages():
        importlib.import_module(f"pipelines.tasks.{name}")
