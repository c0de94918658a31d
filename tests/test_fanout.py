"""Shards, Ray fan-out and Hydra launchers: the same rows as one local run, on existing engines."""

import subprocess
import sys

import pandas as pd
import pytest

from pipelines import evaluate
from pipelines.config import CONF_DIR, ROOT, compose

SEL = ["eval.episodes=2", "eval.tasks=[rotate,twist,follow_order]", "eval.levels=[L1,L2]", "eval.keyframes=0"]


def _serial():
    return evaluate.run_episodes(compose([*SEL, "eval.workers=0"]), evaluate.selection(compose(SEL)))


def test_shards_k_of_n_partition_the_selection():
    whole = evaluate.selection(compose(SEL))
    parts = [evaluate.selection(compose([*SEL, "eval.shard_count=3", f"eval.shard_index={k}"])) for k in range(3)]
    assert sorted(t for p in parts for t in p) == sorted(whole) and sum(map(len, parts)) == len(whole)
    assert max(map(len, parts)) - min(map(len, parts)) <= 1
    assert evaluate.shard_name(compose([*SEL, "eval.shard_count=3", "eval.shard_index=2"])) == "2-of-3"
    with pytest.raises(ValueError, match="need 0 <= index < count"):
        evaluate.selection(compose([*SEL, "eval.shard_count=2", "eval.shard_index=2"]))


def test_ray_fan_out_returns_the_local_rows(tmp_path):
    m = evaluate.run(compose([*SEL, "eval.engine=ray", "eval.ray.num_cpus=2", f"eval.out_root={tmp_path}"]))
    rows = pd.read_parquet(tmp_path / "vima" / "oracle" / "episodes.parquet")
    assert m["episodes"] == 12 and not list((tmp_path / "vima" / "oracle").glob(".rows-*"))
    want = _serial().sort_values(["task", "level", "seed"], kind="stable").reset_index(drop=True)
    assert rows.drop(columns="wall_time_s").equals(want.drop(columns="wall_time_s"))


def test_joblib_launcher_runs_shards_that_merge_into_the_local_rows(tmp_path):
    out = tmp_path / "eval"
    p = subprocess.run([sys.executable, "-m", "pipelines.evaluate", "-m", "hydra/launcher=joblib",
                        "hydra.launcher.n_jobs=2", "eval.shard_count=2", "eval.shard_index=0,1", *SEL,
                        f"eval.out_root={out}", "eval.workers=0", f"hydra.sweep.dir={tmp_path / 'hydra'}"],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    shards = out / "vima" / "oracle" / "shards"
    assert sorted(f.name for f in shards.glob("*.parquet")) == ["0-of-2.parquet", "1-of-2.parquet"]
    m = evaluate.run(compose([*SEL, f"eval.out_root={out}", "eval.merge=true"]))
    assert m["episodes"] == 12
    rows = pd.read_parquet(out / "vima" / "oracle" / "episodes.parquet")
    want = _serial().sort_values(["task", "level", "seed"], kind="stable").reset_index(drop=True)
    assert rows.drop(columns="wall_time_s").equals(want.drop(columns="wall_time_s"))


def test_submitit_slurm_launcher_config_composes():
    from hydra import compose as hcompose
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = hcompose("config", overrides=["hydra/launcher=submitit_slurm", "hydra.launcher.partition=gpu",
                                            "hydra.launcher.timeout_min=120", "eval.shard_count=8"],
                       return_hydra_config=True)
    GlobalHydra.instance().clear()
    assert cfg.hydra.launcher._target_.endswith("SlurmLauncher")
    assert cfg.hydra.launcher.partition == "gpu" and cfg.hydra.launcher.timeout_min == 120
    assert cfg.hydra.job.chdir is False and cfg.eval.shard_count == 8
