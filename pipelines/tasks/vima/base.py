"""The base class of every `vima` task: it names the suite (tasks never join one by default).

Example:
    >>> from pipelines.tasks import get_task
    >>> isinstance(get_task("vima", "rotate"), VimaTask)
    True
"""

from __future__ import annotations

from typing import ClassVar

from pipelines.tasks.base import Task


class VimaTask(Task):
    """A VIMA-Bench-style task: horizon = oracle steps + 2, success / failure rules per task."""

    suite: ClassVar[str] = "vima"
