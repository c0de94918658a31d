"""Suites as plug-ins: each is a package ``pipelines/tasks/<suite>/`` with its own level schema.

A suite package registers its tasks (``@register``), fixes their order (``TASK_ORDER``) and
builds its levels from its config with ``build_levels(cfg, tasks, source)`` (vima: L1-L4 from
texture pools and held-out lists; ravens: seen / unseen colour splits). ``SCORING`` says whether
its tables lead with success or with partial credit, ``LEVEL_LABEL`` what a level is called.
Nothing outside the package names a suite: evaluate, report and dvc.yaml iterate over them.

The config is ``conf/suite/<name>.yaml``; :func:`load_suite` reads that file, and
:func:`suite_from_config` builds a suite from an already composed config (a stage's
``cfg.suite``), so Hydra overrides such as ``suite.heldout_textures=[...]`` take effect.

Example:
    >>> from pipelines.tasks.suite import load_suite, suite_from_config
    >>> load_suite("vima").level_names()
    ['L1', 'L2', 'L3', 'L4']
    >>> load_suite("ravens").level_names()
    ['seen', 'unseen']
    >>> s = suite_from_config({"name": "vima", "heldout_shapes": ["star"], "heldout_textures": [],
    ...                        "levels": {"L1": {"shapes": "seen", "texture_pools": ["A", "B"]}}})
    >>> "star" in s.level("L1").dragged_shapes
    False
"""

from __future__ import annotations

import importlib
import json
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from pipelines.tasks.base import Level, suite_packages, task_names

CONF_DIR = Path(__file__).resolve().parents[2] / "conf"


@dataclass(frozen=True)
class Suite:
    """A named suite: its tasks (registered in code) and its levels (from config)."""

    name: str
    levels: dict[str, Level]
    heldout_shapes: tuple[str, ...] = ()
    heldout_textures: tuple[str, ...] = ()
    #: "success" (vima: tables of success rates) or "partial_credit" (ravens: mean score first)
    scoring: str = "success"
    #: what the suite calls a level in tables ("level" / "split")
    level_label: str = "level"

    def level_names(self) -> list[str]:
        return list(self.levels)

    def level(self, name: str) -> Level:
        """The level called ``name``; unknown names raise KeyError listing the valid ones."""
        if name not in self.levels:
            raise KeyError(f"unknown {self.level_label} {name!r} for suite {self.name!r}; valid "
                           f"{self.level_label}s: {self.level_names()}")
        return self.levels[name]

    def levels_of(self, task: str) -> list[str]:
        """The levels a task belongs to."""
        return [n for n, lv in self.levels.items() if task in lv.tasks]

    def pairs(self) -> list[tuple[str, str]]:
        """Every (task, level) pair of the suite, task-major in registration order."""
        return [(t, lv) for t in task_names(self.name) for lv in self.levels_of(t)]

    @property
    def task_order(self) -> list[str]:
        """The suite's declared task order (its benchmark numbering)."""
        return _declared_tasks(self.name) or task_names(self.name)


def _package(name: str):
    if name not in suite_packages():
        raise KeyError(f"unknown suite {name!r}; valid suites: {suite_packages()}")
    return importlib.import_module(f"pipelines.tasks.{name}")


def _declared_tasks(suite: str) -> list[str]:
    """The suite package's declared task order (TASK_ORDER), if it has one."""
    try:
        return list(_package(suite).TASK_ORDER)
    except (KeyError, AttributeError):
        return []


def suite_from_config(cfg: Mapping[str, Any] | DictConfig, source: str | None = None) -> Suite:
    """The suite a (composed) config describes; errors name ``source`` and the bad field."""
    if isinstance(cfg, DictConfig):
        cfg = OmegaConf.to_container(cfg, resolve=True)
    if "name" not in cfg:
        raise ValueError(f"{source or 'suite config'}: has no `name`")
    return _build(json.dumps(cfg, sort_keys=True, default=list), source or f"suite config {cfg['name']!r}")


@lru_cache(maxsize=32)
def _build(cfg_json: str, source: str) -> Suite:
    cfg = json.loads(cfg_json)
    name = cfg["name"]
    pkg = _package(name)
    if not hasattr(pkg, "build_levels"):
        raise TypeError(f"suite package pipelines.tasks.{name} has no build_levels(cfg, tasks, source)")
    tasks = _declared_tasks(name) or task_names(name)
    built = pkg.build_levels(cfg, tasks, source)
    return Suite(name, built["levels"], tuple(built.get("heldout_shapes", ())),
                 tuple(built.get("heldout_textures", ())), getattr(pkg, "SCORING", "success"),
                 getattr(pkg, "LEVEL_LABEL", "level"))


def load_suite(name: str = "vima", conf_dir: str | None = None) -> Suite:
    """The suite as ``conf/suite/<name>.yaml`` defines it (no overrides)."""
    path = Path(conf_dir or CONF_DIR) / "suite" / f"{name}.yaml"
    if not path.exists():
        valid = sorted(p.stem for p in path.parent.glob("*.yaml"))
        raise KeyError(f"unknown suite {name!r} (no {path}); valid suites: {valid}")
    cfg = OmegaConf.to_container(OmegaConf.load(path), resolve=True)
    if cfg.get("name") != name:
        raise ValueError(f"{path}: name is {cfg.get('name')!r}, expected {name!r}")
    return suite_from_config(cfg, str(path))


def suite_of(cfg: DictConfig) -> Suite:
    """The suite of a stage's composed config (``cfg.suite``), overrides included."""
    if "suite" not in cfg:
        raise ValueError("config has no `suite` group")
    return suite_from_config(cfg.suite)
