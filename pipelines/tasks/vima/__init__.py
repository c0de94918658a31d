"""The `vima` suite: 17 VIMA-Bench-style tasks (benchmark.md), one module per task or family.

Every module in this package is imported, and its ``@register``-ed tasks join the suite;
``TASK_ORDER`` fixes the suite's order (benchmark.md's numbering) for tables and loops;
:func:`build_levels` is its level schema (L1-L4, :mod:`pipelines.tasks.vima.levels`).
"""

import importlib
import pkgutil

from pipelines.tasks.base import order_tasks
from pipelines.tasks.vima.levels import build_levels

TASK_ORDER = [
    "visual_manipulation", "scene_understanding", "rotate", "rearrange", "rearrange_then_restore",
    "novel_adj", "novel_noun", "novel_adj_and_noun", "twist", "follow_motion", "follow_order",
    "sweep_without_exceeding", "sweep_without_touching", "same_texture", "same_shape",
    "manipulate_old_neighbor", "pick_in_order_then_restore",
]
SCORING = "success"  # tables show success rates per task and level
LEVEL_LABEL = "level"

for _m in sorted(m.name for m in pkgutil.iter_modules(__path__)):
    importlib.import_module(f"{__name__}.{_m}")


order_tasks("vima", TASK_ORDER)

__all__ = ["LEVEL_LABEL", "SCORING", "TASK_ORDER", "build_levels"]
