"""Stage `evaluate`: run an agent on every (task, level) of a suite for `eval.episodes` seeds.

The suite is the one the composed config describes (``suite=ravens``; overrides such as
``suite.heldout_textures=[...]`` take effect). Writes one row per episode (architecture.md's
schema) to ``reports/eval/<suite>/<agent>/episodes.parquet`` and
``reports/eval/<suite>/<agent>/metrics.json`` shaped ``{"suite": ..., "success_rate": x,
"mean_score": y, "tasks": {task: {level: {"success_rate", "mean_score", "episodes"}}}}``
(``mean_score`` is the suite's partial credit in [0, 1]; vima's is 1 on success, else 0 or
the task's partial credit).
A crash inside one episode becomes that episode's failure (outcome ``execution_failure``,
reason ``crash: ...``) and the run goes on.

Sharding: any selection of tasks, levels and a seed range is a shard; with ``eval.shard=NAME``
its rows go to ``reports/eval/<suite>/<agent>/shards/NAME.parquet`` and ``eval.merge=true`` merges all
shards into the two outputs above (so a Hydra launcher can spread one evaluation out).

Commands:
    python -m pipelines.evaluate agent=oracle                      # the whole grid
    python -m pipelines.evaluate suite=ravens agent=oracle eval.episodes=20
    python -m pipelines.evaluate eval.episodes=2 eval.tasks=[rotate] eval.levels=[L1,L3]
    python -m pipelines.evaluate eval.shard=a eval.seed_start=100000 eval.episodes=50
    python -m pipelines.evaluate eval.shard=b eval.seed_start=100050 eval.episodes=50
    python -m pipelines.evaluate eval.merge=true

Example:
    >>> from pipelines.config import compose
    >>> import tempfile
    >>> out = tempfile.mkdtemp()
    >>> m = run(compose(["eval.episodes=1", "eval.tasks=[rotate]", "eval.levels=[L1]",
    ...                  f"eval.out_root={out}"]))
    >>> m["tasks"]["rotate"]["L1"]
    {'success_rate': 1.0, 'mean_score': 1.0, 'episodes': 1}
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import sys
import time
import traceback
from collections.abc import Sequence
from pathlib import Path

import pandas as pd
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from pipelines.config import ROOT, stage_main, world_config

log = logging.getLogger("pipelines.evaluate")

COLUMNS = ["suite", "task", "level", "seed", "agent", "success", "score", "steps", "outcome",
           "wall_time_s", "program_hash", "reason", "horizon", "prompt"]


def selection(cfg: DictConfig) -> list[tuple[str, str, int]]:
    """The (task, level, seed) triples of this run, in a fixed order."""
    from pipelines.tasks.suite import suite_of

    suite = suite_of(cfg)
    tasks = None if cfg.eval.tasks in (None, "all") else set(_list(cfg.eval.tasks))
    levels = None if cfg.eval.levels in (None, "all") else set(_list(cfg.eval.levels))
    seeds = range(int(cfg.eval.seed_start), int(cfg.eval.seed_start) + int(cfg.eval.episodes))
    return [(t, lv, s) for t, lv in suite.pairs()
            if (tasks is None or t in tasks) and (levels is None or lv in levels) for s in seeds]


def _list(x) -> list:
    return [x] if isinstance(x, str) else list(x)


def run_episodes(cfg: DictConfig, triples: Sequence[tuple[str, str, int]], agent=None) -> pd.DataFrame:
    """Run the agent on each (task, level, seed); one row per episode, crashes included."""
    from pipelines.agents import make_agent
    from pipelines.datasets.mcap_log import McapRecorder, episode_log_path
    from pipelines.tasks.env import TabletopEnv
    from pipelines.tasks.suite import suite_of

    agent = agent or make_agent(cfg.agent)
    suite = suite_of(cfg)
    wcfg = world_config(cfg)
    envs: dict[tuple[str, str], TabletopEnv] = {}
    rows = []
    bar = tqdm(triples, desc=f"evaluate {agent.name}", unit="ep", file=sys.stderr,
               disable=bool(os.environ.get("PIPELINES_NO_PROGRESS")))
    for task, level, seed in bar:
        bar.set_postfix_str(f"{task}/{level}/{seed}")
        rec = None
        t0 = time.perf_counter()
        row = {"suite": cfg.suite.name, "task": task, "level": level, "seed": seed, "agent": agent.name,
               "success": False, "score": 0.0, "steps": 0, "outcome": "execution_failure",
               "program_hash": "", "reason": "", "horizon": 0, "prompt": ""}
        try:
            key = (task, level)
            if key not in envs:
                envs[key] = TabletopEnv(suite, task, level, wcfg,
                                        segmentation=bool(cfg.eval.segmentation),
                                        render_assets=bool(cfg.eval.render_assets))
            env = envs[key]
            obs, info = env.reset(seed=seed)
            row["horizon"], row["prompt"] = env.episode.horizon, env.episode.text_prompt
            if cfg.eval.log_mcap:  # a Foxglove-readable rollout log per episode
                rec = McapRecorder(episode_log_path(Path(cfg.eval.out_root) / suite.name, agent.name, task,
                                                    level, seed),
                                   agent=agent.name).attach(env, obs)
            res = agent.run_episode(env, obs, info)
            if rec is not None:
                rec.finish(res)
            row.update(success=bool(res.success), score=float(res.score), steps=int(res.steps),
                       outcome=res.outcome, reason=res.reason, program_hash=res.program_hash)
        except Exception as exc:  # noqa: BLE001 - one broken episode must not end the run
            row["reason"] = f"crash: {type(exc).__name__}: {exc}"
            if rec is not None:
                rec.close(row["reason"])
            log.warning("episode %s/%s/%s crashed:\n%s", task, level, seed, traceback.format_exc())
            envs.pop((task, level), None)
        row["wall_time_s"] = time.perf_counter() - t0
        rows.append(row)
    for env in envs.values():
        env.close()
    return pd.DataFrame(rows, columns=COLUMNS)


def metrics_from_rows(df: pd.DataFrame, suite: str, agent: str, profile: str = "default") -> dict:
    """The metrics.json content: success rate, mean partial-credit score and count per task and
    level, and over the whole run."""
    tasks: dict[str, dict[str, dict]] = {}
    for (task, level), g in df.groupby(["task", "level"], sort=False):
        tasks.setdefault(task, {})[level] = {"success_rate": round(float(g["success"].mean()), 6),
                                             "mean_score": round(float(g["score"].mean()), 6),
                                             "episodes": int(len(g))}
    return {"suite": suite, "agent": agent, "profile": profile,
            "success_rate": round(float(df["success"].mean()), 6) if len(df) else 0.0,
            "mean_score": round(float(df["score"].mean()), 6) if len(df) else 0.0,
            "episodes": int(len(df)), "tasks": tasks}


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def write_outputs(df: pd.DataFrame, out_dir: Path, metrics: dict) -> None:
    """Write episodes.parquet and metrics.json atomically (write aside, then rename)."""
    import io

    buf = io.BytesIO()
    df.sort_values(["task", "level", "seed"], kind="stable").reset_index(drop=True).to_parquet(buf, index=False)
    _atomic_write_bytes(out_dir / "episodes.parquet", buf.getvalue())
    _atomic_write_bytes(out_dir / "metrics.json", (json.dumps(metrics, indent=1) + "\n").encode())


def merge_shards(out_dir: Path) -> pd.DataFrame:
    """All shard rows under ``out_dir/shards``, duplicates (same task, level, seed) rejected."""
    files = sorted((out_dir / "shards").glob("*.parquet"))
    if not files:
        raise FileNotFoundError(f"no shards to merge in {out_dir / 'shards'}")
    df = pd.concat([pd.read_parquet(f) for f in files], ignore_index=True)
    dup = df.duplicated(["task", "level", "seed"], keep=False)
    if dup.any():
        raise ValueError(f"shards overlap on {int(dup.sum())} episodes, e.g. "
                         f"{df[dup].iloc[0][['task', 'level', 'seed']].to_dict()}")
    return df


def run(cfg: DictConfig) -> dict:
    """Run (or merge) the evaluation described by ``cfg``; returns the metrics dict."""
    out_root = Path(cfg.eval.out_root)
    if not out_root.is_absolute():
        out_root = ROOT / out_root
    out_dir = out_root / cfg.suite.name / cfg.agent.name
    if cfg.eval.merge:
        df = merge_shards(out_dir)
    else:
        triples = selection(cfg)
        if not triples:
            raise ValueError("the selection of tasks, levels and seeds is empty")
        from pipelines.agents import make_agent

        agent = make_agent(cfg.agent)
        df = run_episodes(cfg, triples, agent=agent)
        if cfg.eval.shard:
            import io

            buf = io.BytesIO()
            df.to_parquet(buf, index=False)
            _atomic_write_bytes(out_dir / "shards" / f"{cfg.eval.shard}.parquet", buf.getvalue())
            return metrics_from_rows(df, cfg.suite.name, cfg.agent.name, cfg.profile)
    metrics = metrics_from_rows(df, cfg.suite.name, cfg.agent.name, cfg.profile)
    if not cfg.eval.merge and hasattr(agent, "describe"):
        metrics["agent_description"] = agent.describe()
    metrics["episodes_per_pair"] = int(df.groupby(["task", "level"]).size().min())
    metrics["config"] = {"eval": OmegaConf.to_container(cfg.eval), "agent": OmegaConf.to_container(cfg.agent)}
    metrics["config_hash"] = hashlib.sha256(json.dumps(metrics["config"], sort_keys=True).encode()).hexdigest()[:12]
    write_outputs(df, out_dir, metrics)
    crashed = df["reason"].str.startswith("crash:").sum()
    log.info("wrote %s (%d episodes, %d crashed)", out_dir, len(df), crashed)
    return metrics


def main(argv: Sequence[str] | None = None) -> int:
    return stage_main(run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
