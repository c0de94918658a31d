"""The stage modules (``python -m pipelines.<stage>`` in dvc.yaml) keep only their data and model wiring:
none imports another stage module; what they share lives in ``pipelines/config.py`` (repo paths,
config groups, the entry point) and ``pipelines/models/training.py`` (the phase loop)."""

from __future__ import annotations

import ast
import re

from pipelines.config import ROOT


def _stage_modules() -> set[str]:
    text = (ROOT / "dvc.yaml").read_text()
    return set(re.findall(r"python -m pipelines\.(\w+) --params", text))


def _imported_pipelines_modules(path) -> set[str]:
    """Top-level ``pipelines.<name>`` modules imported anywhere in the file (function bodies too)."""
    got = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            parts = node.module.split(".")
            if parts[0] == "pipelines" and len(parts) > 1:
                got.add(parts[1])
            elif node.module == "pipelines":
                got.update(a.name for a in node.names)
        elif isinstance(node, ast.Import):
            for a in node.names:
                parts = a.name.split(".")
                if parts[0] == "pipelines" and len(parts) > 1:
                    got.add(parts[1])
    return got


def test_dvc_yaml_names_the_stage_modules():
    stages = _stage_modules()
    assert {"scenes", "refexp", "pretrain_vision", "train_gcmp", "train_captioner", "train_reward",
            "train_actor", "evaluate", "report"} <= stages
    assert all((ROOT / "pipelines" / f"{s}.py").is_file() for s in stages)


def test_no_stage_module_imports_another_stage_module():
    stages = _stage_modules()
    offenders = {}
    for s in sorted(stages):
        others = (_imported_pipelines_modules(ROOT / "pipelines" / f"{s}.py") & stages) - {s}
        if others:
            offenders[s] = sorted(others)
    assert offenders == {}, f"stage modules importing other stage modules: {offenders}"


def test_the_import_scan_sees_imports_inside_functions(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from pipelines import scenes\n    import pipelines.refexp as r\n"
                 "from pipelines.models.training import Trainer\n")
    assert _imported_pipelines_modules(f) == {"scenes", "refexp", "models"}
