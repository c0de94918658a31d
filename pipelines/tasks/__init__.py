"""Task suites: samplers, success rules, oracles, levels, and their gymnasium environments.

Each sub-package is one suite (``vima``: 17 VIMA-Bench tasks at levels L1-L4; ``ravens``: 7
CLIPort tasks with partial credit, splits seen / unseen); see :mod:`pipelines.tasks.suite`.
Importing the package registers every task and one gymnasium id per task, ``<suite>/<task>-v0``.

Example:
    >>> from pipelines.tasks import suites, task_names, load_suite
    >>> suites(), len(task_names("vima")), len(task_names("ravens"))
    (['ravens', 'vima'], 17, 7)
    >>> load_suite("vima").level("L4").tasks
    ('sweep_without_touching', 'novel_adj_and_noun', 'follow_motion', 'same_texture')
"""

from pipelines.tasks.base import (
    Action,
    AssetSpec,
    Episode,
    Level,
    Task,
    TaskState,
    Verdict,
    get_task,
    register,
    suites,
    task_names,
)
from pipelines.tasks.env import TabletopEnv, register_envs
from pipelines.tasks.suite import Suite, load_suite

ENV_IDS = register_envs()

__all__ = ["Action", "AssetSpec", "ENV_IDS", "Episode", "Level", "Suite", "TabletopEnv", "Task",
           "TaskState", "Verdict", "get_task", "load_suite", "register", "suites", "task_names"]
