"""Stage `demos`: oracle demonstrations of every task, with sub-instruction labels, as LeRobot v3.

For each (task, level) of the selection the task's oracle runs on seeds ``demos.seed_start``,
``+1`` ... until ``demos.episodes`` episodes succeeded (at most ``episodes * max_attempts``
seeds); only successful episodes are kept and the oracle's success rate is recorded. Frames
are recorded during the motions at ``demos.fps`` of sim time (see
:mod:`pipelines.datasets.demos` for the features and :mod:`pipelines.datasets.subgoals` for the
labels). Output, ``data/demos/``:

- ``lerobot/``: one LeRobot v3 dataset for the whole suite (repo id ``demos.repo_id``), with
  ``meta/subgoals.jsonl``: per episode the instruction, sub-instructions, frame ranges and
  positive / negative assertions;
- ``mcap/<task>__<level>__<seed>.mcap``: rollout logs (Foxglove schemas) of the first
  ``demos.mcap_per_task`` episodes of each (task, level);
- ``README.md``: what the folder holds, how big it is and how to load it;

and the metrics JSON ``demos.metrics`` (episodes, frames, bytes, oracle success rate, per task).

Everything is built in a sibling folder and moved into place at the end: a killed run leaves
the previous ``data/demos`` as it was (or none), never a half-written one.

Commands:
    python -m pipelines.demos
    python -m pipelines.demos demos.episodes=1 demos.tasks=[visual_manipulation,rotate]
    python -m pipelines.demos demos.levels=all demos.episodes=100       # paper sizes

Load (offline):
    >>> from pipelines.datasets.demos import load_demos  # doctest: +SKIP
    >>> ds, sub = load_demos("data/demos/lerobot")       # doctest: +SKIP

Example:
    >>> import tempfile
    >>> from pipelines.config import compose
    >>> out = tempfile.mkdtemp() + "/demos"
    >>> m = run(compose(["demos.episodes=1", "demos.tasks=[rotate]", f"demos.out_dir={out}",
    ...                  f"demos.metrics={out}.json"]))
    >>> m["episodes"], m["tasks"]["rotate"]["level"], m["tasks"]["rotate"]["oracle_success_rate"]
    (1, 'L1', 1.0)
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import shutil
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from pipelines.config import repo_path, stage_main, world_config

log = logging.getLogger("pipelines.demos")


_abs = repo_path  # one definition: pipelines.config.repo_path


def _list(x) -> list:
    return [x] if isinstance(x, str) else list(x)


def selection(cfg: DictConfig) -> list[tuple[str, str]]:
    """The (task, level) pairs to record, task-major in the suite's order."""
    from pipelines.tasks import task_names
    from pipelines.tasks.suite import suite_of

    suite = suite_of(cfg)
    names = task_names(cfg.suite.name)
    d = cfg.demos
    tasks = names if d.tasks in (None, "all") else _list(d.tasks)
    for t in tasks:
        if t not in names:
            raise ValueError(f"demos.tasks: unknown task {t!r}; valid tasks: {names}")
    lv = d.levels
    if lv not in ("first", "all"):
        for name in _list(lv):
            if name not in suite.levels:
                raise ValueError(f"demos.levels: unknown level {name!r}; valid: first, all, {suite.level_names()}")
    pairs = []
    for t in [n for n in names if n in tasks]:
        levels = suite.levels_of(t)
        if lv == "first":
            levels = levels[:1]
        elif lv != "all":
            levels = [x for x in levels if x in _list(lv)]
        pairs += [(t, x) for x in levels]
    if not pairs:
        raise ValueError(f"demos: no (task, level) pair in tasks={tasks} x levels={lv}")
    return pairs


def validate(cfg: DictConfig) -> None:
    """Impossible settings fail here, naming the field."""
    d = cfg.demos
    for key in ("episodes", "max_attempts", "fps"):
        if not isinstance(d[key], int) or d[key] < 1:
            raise ValueError(f"demos.{key} must be a positive integer, got {d[key]!r}")
    last_seed = d.seed_start + d.episodes * d.max_attempts if isinstance(d.seed_start, int) else -1
    if not isinstance(d.seed_start, int) or d.seed_start < 0 or last_seed > 100000:
        raise ValueError(f"demos.seed_start={d.seed_start!r}: dataset seeds must lie in [0, 100000) "
                         "(evaluation uses 100000+)")
    if not isinstance(d.get("workers"), int) or isinstance(d.workers, bool) or d.workers < 0:
        raise ValueError(f"demos.workers must be a non-negative integer (0 = record in this process), "
                         f"got {d.get('workers')!r}")
    if not isinstance(d.get("pix_fmt"), str) or not d.pix_fmt:
        raise ValueError(f"demos.pix_fmt must be a pixel format name (yuv444p, yuv420p ...), got {d.get('pix_fmt')!r}")
    if not isinstance(d.mcap_per_task, int) or d.mcap_per_task < 0:
        raise ValueError(f"demos.mcap_per_task must be a non-negative integer, got {d.mcap_per_task!r}")
    for key in ("image_height", "image_width"):
        if d[key] is not None and (not isinstance(d[key], int) or d[key] < 16):
            raise ValueError(f"demos.{key} must be null or an integer >= 16, got {d[key]!r}")


def _world(cfg: DictConfig):
    wc = world_config(cfg)
    d = cfg.demos
    return dataclasses.replace(wc, image_height=d.image_height or wc.image_height,
                               image_width=d.image_width or wc.image_width)


def record(cfg: DictConfig, out: Path) -> dict:
    """Record the selection into the (new) folder ``out``; returns the metrics."""
    import pandas as pd

    from pipelines.datasets.demos import DemoWriter, folder_bytes

    d = cfg.demos
    wc = _world(cfg)
    pairs = selection(cfg)
    writer = DemoWriter(out / "lerobot", fps=d.fps, image_shape=(wc.image_height, wc.image_width),
                        repo_id=d.repo_id, vcodec=d.vcodec, crf=d.crf, gop=d.gop, preset=d.preset,
                        encoder_threads=d.encoder_threads, pix_fmt=d.pix_fmt)
    try:
        per_task = _record_pairs(cfg, pairs, wc, writer, out)
    except BaseException:
        writer.abort()
        raise
    writer.finalize()
    frames_total = sum(v["frames"] for v in per_task.values())
    n = sum(v["episodes"] for v in per_task.values())
    attempts = sum(v["attempts"] for v in per_task.values())
    ds_bytes = folder_bytes(out / "lerobot")
    tasks_parquet = out / "lerobot" / "meta" / "tasks.parquet"
    unique = int(len(pd.read_parquet(tasks_parquet))) if tasks_parquet.exists() else 0
    return {"suite": cfg.suite.name, "profile": cfg.profile, "episodes": n, "frames": frames_total,
            "bytes": ds_bytes, "bytes_per_episode": round(ds_bytes / n) if n else 0,
            "oracle_success_rate": round(n / attempts, 6) if attempts else 0.0,
            "unique_sub_instructions": unique, "fps": d.fps,
            "resolution": [wc.image_height, wc.image_width], "vcodec": d.vcodec, "crf": d.crf, "pix_fmt": d.pix_fmt,
            "mcap_files": len(list((out / "mcap").glob("*.mcap"))) if (out / "mcap").exists() else 0,
            "tasks": per_task}


def _record_pairs(cfg: DictConfig, pairs: list[tuple[str, str]], wc, writer, out: Path) -> dict[str, dict]:
    """Record every (task, level) into ``writer``; MCAP logs into ``out/mcap``; per-task metrics."""
    from pipelines.datasets.demo_pool import OracleRecorder
    from pipelines.datasets.mcap_log import write_episode_mcap
    from pipelines.tasks.suite import suite_of

    d = cfg.demos
    suite = suite_of(cfg)
    per_task: dict[str, dict] = {}
    bar = tqdm(total=len(pairs) * d.episodes, desc="demos", unit="ep", file=sys.stderr,
               disable=bool(os.environ.get("PIPELINES_NO_PROGRESS")))
    with OracleRecorder(suite, wc, fps=d.fps, workers=d.workers) as recorder:
        for task, level in pairs:
            kept, tried, frames, subs, mcaps, failures = 0, 0, 0, 0, 0, {}
            seeds = range(d.seed_start, d.seed_start + d.episodes * d.max_attempts)
            for ep in recorder.episodes(task, level, seeds):
                seed = ep.seed
                bar.set_postfix_str(f"{task}/{level}/{seed}")
                tried += 1
                if not ep.success:
                    failures[str(seed)] = f"{ep.outcome}: {ep.reason}"
                    log.warning("oracle failed on %s/%s/%d (%s: %s): episode dropped", task, level, seed,
                                ep.outcome, ep.reason)
                    continue
                writer.add_episode(ep)
                if mcaps < d.mcap_per_task:
                    write_episode_mcap(out / "mcap" / f"{task}__{level}__{seed}.mcap", ep)
                    mcaps += 1
                kept += 1
                frames += len(ep.frames)
                subs += len(ep.subgoals)
                bar.update(1)
                if kept == d.episodes:
                    break
            if kept < d.episodes:
                log.warning("%s/%s: only %d of %d episodes succeeded in %d seeds", task, level, kept, d.episodes,
                            tried)
            entry = {"level": level, "episodes": kept, "attempts": tried,
                     "oracle_success_rate": round(kept / tried, 6),
                     "frames": frames, "sub_instructions": subs, "failed_seeds": failures}
            per_task[task] = _merge(per_task[task], entry) if task in per_task else entry
    bar.close()
    return per_task


def _merge(prev: dict, new: dict) -> dict:
    """Per-task metrics over several levels (demos.levels=all)."""
    out = {k: prev[k] + new[k] for k in ("episodes", "attempts", "frames", "sub_instructions")}
    out["level"] = f"{prev['level']},{new['level']}"
    out["oracle_success_rate"] = round(out["episodes"] / out["attempts"], 6)
    out["failed_seeds"] = {**prev["failed_seeds"], **{f"{new['level']}/{k}": v for k, v in new["failed_seeds"].items()}}
    return out


def readme(cfg: DictConfig, metrics: dict) -> str:
    """The README of data/demos: contents, sizes, layout, how to load."""
    rows = "\n".join(f"| {t} | {v['level']} | {v['episodes']} | {v['frames']} | {v['sub_instructions']} | "
                     f"{v['oracle_success_rate']:.2f} |" for t, v in metrics["tasks"].items())
    h, w = metrics["resolution"]
    codec = ", ".join(str(x) for x in (metrics["vcodec"], metrics.get("pix_fmt"),
                                      f"crf {metrics['crf']}" if metrics.get("crf") is not None else None) if x)
    return f"""# {cfg.demos.out_dir}: oracle demonstrations with sub-instruction labels (LeRobot v3)

Written by `python -m pipelines.demos` (stage `demos` of dvc.yaml) from the `{metrics['suite']}` suite,
profile `{metrics['profile']}`: {metrics['episodes']} successful oracle episodes, {metrics['frames']} frames,
{metrics['bytes'] / 1e6:.1f} MB ({metrics['bytes_per_episode'] / 1e3:.0f} kB per episode), oracle success rate
{metrics['oracle_success_rate']:.3f} (failed episodes are dropped; seeds from {cfg.demos.seed_start}).

Load it with one line (offline, no system FFmpeg):

```python
from lerobot.datasets.lerobot_dataset import LeRobotDataset
ds = LeRobotDataset("{cfg.demos.repo_id}", root="{cfg.demos.out_dir}/lerobot", video_backend="pyav")
```

and the labels with `pipelines.datasets.demos.load_demos("{cfg.demos.out_dir}/lerobot")` (or read
`lerobot/meta/subgoals.jsonl`, one JSON line per episode).

## Layout

- `lerobot/`: one LeRobot v3.0 dataset (`meta/info.json`, `meta/tasks.parquet`, `meta/episodes/`,
  `data/chunk-*/file-*.parquet`, `videos/observation.images.{{top,front}}/chunk-*/file-*.mp4`).
- `lerobot/meta/subgoals.jsonl`: per episode: `instruction` (the single-modal prompt), `prompt`
  (the multimodal template), `suite`, `task`, `level`, `seed`, `objects`, and `sub_instructions`:
  the ordered list of `{{index, kind, text, positive, negative, start, end, steps, objects}}`,
  `start`/`end` being the episode-relative frame range [start, end).
- `mcap/<task>__<level>__<seed>.mcap`: rollout logs of the first {cfg.demos.mcap_per_task} episode(s) per task
  (Foxglove schemas: CompressedImage, FrameTransforms, Log; actions as JSON).
- the numbers on this page are also in `{cfg.demos.metrics}` (`dvc metrics show`).

## Features (one row per frame, {metrics['fps']} fps of sim time)

| feature | type | meaning |
|---|---|---|
| observation.images.top | video {h}x{w} ({codec}) | top camera |
| observation.images.front | video {h}x{w} ({codec}) | oblique front camera |
| observation.state | float32 (5) | end effector (0 suction, 1 spatula), tool x, y, z (m), suction on |
| action | float32 (6) | primitive (0 pick_place, 1 push), x0, y0, x1, y1 (m), rotation (rad) |
| subgoal_index | int64 (1) | index of the current sub-instruction |
| task | string | the current sub-instruction ("put the red swirl block into the blue bowl") |

Frames are recorded while the tools move (1/fps of sim time apart), plus the reset frame and one
settled frame after each action. Task indices follow the first appearance of each sub-instruction.
Each sub-instruction has a positive and a negative assertion ("the red swirl block is in the blue
bowl" / "... is not in the blue bowl") for the reward model.

## Per task

| task | level | episodes | frames | sub-instructions | oracle success |
|---|---|---|---|---|---|
{rows}
"""


def _swap_into_place(staging: Path, out: Path) -> None:
    """Replace ``out`` by ``staging`` (two renames); files DVC keeps there (.gitignore) carry over."""
    if out.exists():
        for p in out.iterdir():
            if p.name.startswith(".") and not (staging / p.name).exists():
                shutil.move(str(p), staging / p.name)
        old = out.with_name(f".{out.name}.old{os.getpid()}")
        os.replace(out, old)
        os.replace(staging, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(staging, out)


def _write_json(path: Path, obj: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(json.dumps(obj, indent=1) + "\n")
    os.replace(tmp, path)


def run(cfg: DictConfig) -> dict:
    """Record the demonstrations described by ``cfg.demos``; returns the metrics."""
    validate(cfg)
    out = _abs(cfg.demos.out_dir)
    out.parent.mkdir(parents=True, exist_ok=True)
    for stale in out.parent.glob(f".{out.name}.staging*"):  # left by a killed run
        shutil.rmtree(stale, ignore_errors=True)
    staging = out.with_name(f".{out.name}.staging{os.getpid()}")
    t0 = time.perf_counter()
    try:
        staging.mkdir()
        metrics = record(cfg, staging)
        metrics["config"] = OmegaConf.to_container(cfg.demos)
        (staging / "README.md").write_text(readme(cfg, metrics))
        _swap_into_place(staging, out)
        _write_json(_abs(cfg.demos.metrics), metrics)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    dt = time.perf_counter() - t0
    log.info("wrote %s: %d episodes, %d frames, %.1f MB in %.1f s (%.2f episodes/s)", out, metrics["episodes"],
             metrics["frames"], metrics["bytes"] / 1e6, dt, metrics["episodes"] / dt if dt else 0.0)
    return metrics


def headline(cfg: DictConfig, metrics: dict):
    """``<name>.episodes`` and ``<name>.oracle_success`` (rate), ``<name>`` the headline file's stem (demos,
    demos_heldout, demos_ravens: one per demos stage); per task: ``demos.metrics``."""
    from pipelines.headline import Headline, rnd

    path = cfg.demos.get("headline")
    return Headline(path, Path(path).stem if path else "demos",
                    {"episodes": metrics.get("episodes"),
                     "oracle_success": rnd(metrics.get("oracle_success_rate"))})


def main(argv: Sequence[str] | None = None) -> int:
    return stage_main(run, argv, headline=headline)


if __name__ == "__main__":
    raise SystemExit(main())
