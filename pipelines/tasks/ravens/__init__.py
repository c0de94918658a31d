"""The `ravens` suite: CLIPort's long-horizon tasks (MultiReAct's benchmark) with partial credit.

Seven tasks (benchmark.md, "Suite `ravens`"): packing-shapes, put-block-in-bowl,
stack-block-pyramid, towers-of-hanoi, assembling-kits, separating-piles and align-rope, in the
same world, cameras, effectors and action space as `vima`. Each episode has an *abstract*
instruction (``Episode.prompt``: "move the tower from the left peg to the right peg") and the
ordered sub-instructions an expert follows (``Episode.subgoals``); the score is the task's partial
credit in [0, 1] after every action, and an episode succeeds when its score reaches 0.99.
Splits (``conf/suite/ravens.yaml``): ``seen`` (training colours) and ``unseen`` (evaluation
colours), as CLIPort.

Task names use snake case in code and configs (``stack_block_pyramid``); gymnasium ids are
``ravens/<task>-v0``.

Example:
    >>> import gymnasium as gym, pipelines.tasks
    >>> from pipelines.tasks import task_names
    >>> task_names("ravens")[:3]
    ['packing_shapes', 'put_block_in_bowl', 'stack_block_pyramid']
    >>> env = gym.make("ravens/towers_of_hanoi-v0", level="unseen")
    >>> obs, info = env.reset(seed=0)
    >>> info["prompt"].startswith("move the tower from the")
    True
    >>> len(info["episode"]["subgoals"])
    7
    >>> env.close()
"""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Mapping, Sequence
from typing import Any

from pipelines.sim import textures as tex
from pipelines.sim.shapes import get_shape
from pipelines.tasks.base import Level, order_tasks

TASK_ORDER = ["packing_shapes", "put_block_in_bowl", "stack_block_pyramid", "towers_of_hanoi",
              "assembling_kits", "separating_piles", "align_rope"]
SCORING = "partial_credit"  # tables lead with the mean score (x100), success beside it
LEVEL_LABEL = "split"


def build_levels(cfg: Mapping[str, Any], tasks: Sequence[str], source: str) -> dict[str, Any]:
    """The seen / unseen splits: every task in each, with the split's colours and shapes."""
    splits = cfg.get("splits")
    if not splits:
        raise ValueError(f"{source}: no splits defined (expected splits: {{seen: ..., unseen: ...}})")
    levels = {}
    for name, spec in splits.items():
        colours = tuple(spec.get("colours", ()))
        shapes = tuple(spec.get("shapes", ()))
        if len(colours) < 6:
            raise ValueError(f"{source}: split {name} needs at least 6 colours (a pyramid has 6 blocks), "
                             f"got {list(colours)}")
        if len(shapes) < 5:
            raise ValueError(f"{source}: split {name} needs at least 5 shapes (packing and kits use 5), "
                             f"got {list(shapes)}")
        for c in colours:
            if c not in tex.texture_names():
                raise ValueError(f"{source}: split {name} names unknown colour {c!r}")
        for s in shapes:
            try:
                kind = get_shape(s).kind
            except KeyError:
                raise ValueError(f"{source}: split {name} names unknown shape {s!r}") from None
            if kind != "dragged":
                raise ValueError(f"{source}: split {name}: shape {s!r} cannot be picked (kind {kind})")
        levels[name] = Level(name, tuple(tasks), shapes, (), colours, colours, spec.get("description", ""))
    return {"levels": levels}


for _m in sorted(m.name for m in pkgutil.iter_modules(__path__)):
    importlib.import_module(f"{__name__}.{_m}")

order_tasks("ravens", TASK_ORDER)

__all__ = ["LEVEL_LABEL", "SCORING", "TASK_ORDER", "build_levels"]
