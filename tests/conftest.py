"""Shared fixtures. Progress bars are off in tests; GPU tests skip without CUDA."""

import os

import pytest

os.environ.setdefault("PIPELINES_NO_PROGRESS", "1")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MUJOCO_GL", "egl")


def pytest_collection_modifyitems(config, items):
    try:
        import torch

        has_gpu = torch.cuda.is_available()
    except Exception:  # noqa: BLE001
        has_gpu = False
    skip = pytest.mark.skip(reason="needs a CUDA GPU")
    for item in items:
        if "gpu" in item.keywords and not has_gpu:
            item.add_marker(skip)


@pytest.fixture
def report_overrides(tmp_path):
    """Overrides that keep every output of the report stage (tables, figures, summary, HTML page) and its
    optional inputs in ``tmp_path``, reading the runs from ``tmp_path / "eval"``."""
    none = tmp_path / "none.json"
    return [f"report.eval_root={tmp_path / 'eval'}", f"report.tables_dir={tmp_path / 't'}",
            f"report.figures_dir={tmp_path / 'f'}", f"report.summary={tmp_path / 's.json'}",
            f"report.index_metrics={none}", f"report.html={tmp_path / 'index.html'}",
            f"report.enriched_metrics={none}", f"report.gcmp_metrics={none}"]


@pytest.fixture
def episode():
    """Factory: (env, api) for a vima task, level and seed (the ground-truth perceptor unless given);
    every env is closed afterwards."""
    import gymnasium as gym

    import pipelines.tasks  # noqa: F401  (registers the environments)
    from pipelines.perception import make_perceptor
    from pipelines.planning.api import ProgramAPI

    envs = []

    def make(task: str, seed: int = 0, level: str = "L1", perceptor=None):
        env = gym.make(f"vima/{task}-v0", level=level)
        envs.append(env)
        obs, info = env.reset(seed=seed)
        return env.unwrapped, ProgramAPI(env, perceptor or make_perceptor("ground_truth"), obs, info)

    yield make
    for env in envs:
        env.close()
