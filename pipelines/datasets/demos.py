"""Demonstration episodes: record an env's frames during motion, label them, write LeRobot v3.

:class:`EpisodeTrace` hooks a :class:`~pipelines.tasks.env.TabletopEnv`: ``env.on_frame`` gives
frames at ``env.frame_fps`` of sim time while a primitive moves, and a wrapper around
``env.step`` adds the settled frame after every action (the observation the env returns) and
measures what the action did (:func:`pipelines.datasets.subgoals.describe_step`). The frame of
the reset observation comes first. The same trace feeds the LeRobot writer here and the MCAP
logs (:mod:`pipelines.datasets.mcap_log`).

Frames and features (one dataset row per frame; timestamps are ``frame_index / fps``, where
motion frames are 1/fps of sim time apart and each settled frame stands for the settling that
follows a motion):

- ``observation.images.top`` / ``observation.images.front``: (H, W, 3) video (PyAV encoded);
- ``observation.state`` float32 (5,): end effector (0 suction, 1 spatula), the active tool's
  x, y, z (from ``world.data.mocap_pos``), suction on (1 while an object is carried);
- ``action`` float32 (6,): primitive (0 pick_place, 1 push), x0, y0, x1, y1, rotation (rad),
  the action under way (the first action on the reset frame);
- ``subgoal_index`` int64 (1,): index of the current sub-instruction in the episode;
- ``task`` (LeRobot's per-frame string): the current sub-instruction.

Per episode, ``meta/subgoals.jsonl`` (one JSON line per episode, in episode order) holds the
instruction (single-modal text prompt and multimodal template), suite / task / level / seed,
the objects, and the ordered sub-instructions with their frame ranges [start, end) and their
positive / negative assertions. Task strings are registered per episode in order of first
appearance, so task indices are the same in every run.

Example:
    >>> import tempfile, pathlib
    >>> from pipelines.tasks.env import TabletopEnv
    >>> env = TabletopEnv("vima", "visual_manipulation", "L1", segmentation=False, render_assets=False)
    >>> ep = record_oracle_episode(env, seed=0)
    >>> ep.success, ep.subgoals[0].text.startswith("put the "), len(ep.frames) == ep.subgoals[-1].end
    (True, True, True)
    >>> root = pathlib.Path(tempfile.mkdtemp()) / "demos"
    >>> w = DemoWriter(root, fps=10, image_shape=(128, 256))
    >>> w.add_episode(ep)
    0
    >>> w.finalize()
    >>> ds, meta = load_demos(root)
    >>> ds.num_episodes, meta[0]["sub_instructions"][0]["text"] == ds[0]["task"]
    (1, True)
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipelines.datasets.subgoals import (
    StepFact,
    SubGoal,
    describe_step,
    frame_labels,
    planned_subgoals,
    subgoals_from_steps,
)

REPO_ID = "local/vima_demos"
CAMERAS = ("top", "front")
STATE_NAMES = ["end_effector", "tool_x", "tool_y", "tool_z", "suction_on"]
ACTION_NAMES = ["primitive", "x0", "y0", "x1", "y1", "rotation"]
PRIMITIVE_CODES = {"pick_place": 0, "push": 1}
SIDECAR = "meta/subgoals.jsonl"


def features(image_shape: tuple[int, int]) -> dict[str, dict]:
    """The LeRobot feature spec of a demo dataset with (H, W) images."""
    h, w = image_shape
    img = {"dtype": "video", "shape": (h, w, 3), "names": ["height", "width", "channels"]}
    return {
        "observation.images.top": dict(img),
        "observation.images.front": dict(img),
        "observation.state": {"dtype": "float32", "shape": (len(STATE_NAMES),), "names": list(STATE_NAMES)},
        "action": {"dtype": "float32", "shape": (len(ACTION_NAMES),), "names": list(ACTION_NAMES)},
        "subgoal_index": {"dtype": "int64", "shape": (1,), "names": None},
    }


@dataclass
class Frame:
    """One recorded frame: both camera images, the tool state, object poses, step and phase."""

    images: dict[str, np.ndarray]
    state: np.ndarray  # (5,) float32, see STATE_NAMES
    poses: np.ndarray  # (N, 4) object poses (x, y, z, yaw)
    step: int  # index of the action under way (the reset frame: 0)
    phase: str  # "reset", a motion phase ("approach", "push" ...) or "settled"


def action_vector(action: dict | None) -> np.ndarray:
    """[primitive, x0, y0, x1, y1, rotation] float32 (NaNs for no / an invalid action)."""
    if action is None:
        return np.full(len(ACTION_NAMES), np.nan, np.float32)
    return np.array([PRIMITIVE_CODES[action["primitive"]], *action["pose0"], *action["pose1"],
                     float(action.get("rotation", 0.0))], np.float32)


def tool_state(world, end_effector: str) -> np.ndarray:
    """[end effector code, tool x, y, z, suction on] of the world now."""
    mocap = world.suction_mocap if end_effector == "suction" else world.spatula_mocap
    x, y, z = (float(v) for v in world.data.mocap_pos[mocap])
    return np.array([0.0 if end_effector == "suction" else 1.0, x, y, z,
                     1.0 if world.held is not None else 0.0], np.float32)


class EpisodeTrace:
    """Records frames and step facts from a TabletopEnv (attach after ``reset``).

    ``keep_frames`` False drops frames once ``on_frame_cb`` has seen them (MCAP logging writes
    them as they come); ``on_step_cb(fact, info)`` is called after every step.
    """

    def __init__(self, keep_frames: bool = True, on_frame_cb: Callable[[Frame, int], None] | None = None,
                 on_step_cb: Callable[[StepFact, dict], None] | None = None):
        self.keep_frames = keep_frames
        self.on_frame_cb, self.on_step_cb = on_frame_cb, on_step_cb
        self.frames: list[Frame] = []
        self.facts: list[StepFact] = []
        self.actions: list[dict | None] = []
        self.n_frames = 0
        self.last_info: dict = {}
        self.env = None
        self._prev_on_frame = None
        self._step_no = 0

    # -- hooking ------------------------------------------------------------------------
    def attach(self, env, obs: dict) -> EpisodeTrace:
        """Start recording ``env`` (just reset; ``obs`` is the reset observation)."""
        if env.world is None:
            raise RuntimeError("attach the trace after env.reset()")
        self.env = env
        self.plan = list(env.episode.subgoals)  # the task's own sub-goal plan (ravens), if any
        self.tags: list[int | None] = []  # per step: the plan entry its action served
        self.initial = env.world.poses().copy()
        self.end_effector = env.episode.end_effector
        self._prev_on_frame = env.on_frame
        env.on_frame = self._on_frame
        self._prev_step = env.__dict__.get("step")  # another hook already on this env, if any
        orig_step = env.step

        def step(action):
            before = env.world.poses().copy()
            first = self.n_frames if self.facts else 0
            out = orig_step(action)
            info = out[4]
            valid = not str(info.get("reason", "")).startswith("invalid action")
            act = info.get("action") if valid else None
            fact = describe_step(env.world, act, info.get("picked") if valid else None, before, self.initial,
                                 self._step_no)
            self._emit(self._frame_from_obs(out[0], "settled"))
            fact.frames = (first, self.n_frames)
            self.facts.append(fact)
            served = env.last_action[0] if valid else None
            self.tags.append(getattr(served, "subgoal", None))
            self.actions.append(act)
            self.last_info = info
            self._step_no += 1
            if self.on_step_cb is not None:
                self.on_step_cb(fact, info)
            return out

        env.step = step
        self._emit(self._frame_from_obs(obs, "reset"))
        return self

    def detach(self) -> None:
        """Give the env its own ``step`` and ``on_frame`` back."""
        if self.env is not None:
            if self._prev_step is None:
                self.env.__dict__.pop("step", None)
            else:
                self.env.step = self._prev_step
            self.env.on_frame = self._prev_on_frame
            self.env = None

    def _on_frame(self, world, phase: str) -> None:
        imgs = {cam: world.render(cam) for cam in CAMERAS}
        self._emit(Frame(imgs, tool_state(world, self.end_effector), world.poses().copy(), self._step_no, phase))
        if self._prev_on_frame is not None:
            self._prev_on_frame(world, phase)

    def _frame_from_obs(self, obs: dict, phase: str) -> Frame:
        w = self.env.world
        return Frame({cam: obs[f"rgb_{cam}"] for cam in CAMERAS}, tool_state(w, self.end_effector),
                     w.poses().copy(), self._step_no, phase)

    def _emit(self, frame: Frame) -> None:
        if self.on_frame_cb is not None:
            self.on_frame_cb(frame, self.n_frames)
        if self.keep_frames:
            self.frames.append(frame)
        self.n_frames += 1

    # -- results ------------------------------------------------------------------------
    def subgoals(self) -> list[SubGoal]:
        """The sub-goals so far (a trace with no step yet has none).

        Tasks with a sub-goal plan (ravens) name their sub-goals; otherwise they are read off
        the actions (vima).
        """
        if getattr(self, "plan", None):
            return planned_subgoals(self.plan, self.facts, self.tags)
        return subgoals_from_steps(self.facts)


@dataclass
class RecordedEpisode:
    """A finished, labelled episode held in memory until it is written."""

    suite: str
    task: str
    level: str
    seed: int
    instruction: str  # single-modal text prompt
    prompt: str  # multimodal template with {placeholders}
    end_effector: str
    objects: list[dict[str, Any]]
    frames: list[Frame]
    actions: list[dict | None]
    subgoals: list[SubGoal]
    success: bool
    outcome: str
    reason: str = ""
    fps: float = 10.0
    labels: list[int] = field(default_factory=list)  # sub-goal index per frame

    def __post_init__(self) -> None:
        if not self.labels and self.frames:  # a trace that streamed its frames away keeps none
            self.labels = frame_labels(self.subgoals, len(self.frames))

    def metadata(self, episode_index: int) -> dict[str, Any]:
        """The sidecar line of this episode."""
        return {"episode_index": episode_index, "suite": self.suite, "task": self.task, "level": self.level,
                "seed": self.seed, "instruction": self.instruction, "prompt": self.prompt,
                "end_effector": self.end_effector, "length": len(self.frames), "fps": self.fps,
                "actions": self.actions, "outcome": self.outcome, "objects": self.objects,
                "sub_instructions": [g.to_dict() for g in self.subgoals]}


def record_oracle_episode(env, seed: int, fps: float = 10.0,
                          on_frame: Callable[[Frame, int], None] | None = None) -> RecordedEpisode:
    """Reset ``env`` with ``seed`` and record its task's oracle to the end of the episode.

    ``on_frame(frame, n)`` sees every frame as it is recorded.
    """
    env.frame_fps = fps
    obs, info = env.reset(seed=seed)
    trace = EpisodeTrace(on_frame_cb=on_frame).attach(env, obs)
    try:
        info = {"outcome": "ongoing", "reason": ""}
        for action in env.task.oracle(env.state):
            obs, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
    finally:
        trace.detach()
    return episode_from_trace(env, trace, seed, info, fps)


def episode_from_trace(env, trace: EpisodeTrace, seed: int, info: dict, fps: float) -> RecordedEpisode:
    """Package a finished trace with the episode's description."""
    ep = env.episode
    objects = [{"index": i, "description": o.description, "shape": o.shape, "texture": o.texture,
                "role": o.meta.get("role")} for i, o in enumerate(ep.objects) if not o.meta.get("asset_only")]
    outcome = info.get("outcome", "ongoing")
    return RecordedEpisode(ep.suite, ep.task, ep.level, int(seed), ep.text_prompt, ep.prompt, ep.end_effector,
                           objects, trace.frames, trace.actions, trace.subgoals(), outcome == "success",
                           outcome, str(info.get("reason", "")), float(fps))


# ------------------------------------------------------------------------------ LeRobot
class DemoWriter:
    """Writes recorded episodes into a new LeRobot v3 dataset at ``root`` (which must not exist)."""

    def __init__(self, root: str | Path, fps: int, image_shape: tuple[int, int], repo_id: str = REPO_ID,
                 vcodec: str = "h264", crf: int | None = 18, gop: int | None = 2,
                 preset: str | int | None = None, encoder_threads: int | None = None, pix_fmt: str = "yuv444p"):
        import av
        from datasets.utils.logging import disable_progress_bar
        from lerobot.configs.video import RGBEncoderConfig
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        av.logging.set_libav_level(av.logging.ERROR)  # x264 / mp4 muxer chatter on every episode
        logging.getLogger("lerobot.configs.video").setLevel(logging.WARNING)  # "Using video codec" per encoder
        disable_progress_bar()  # a `datasets` bar per saved episode
        self.root = Path(root)
        if self.root.exists():
            raise FileExistsError(f"{self.root} already exists (LeRobot creates a new dataset folder)")
        if int(fps) != fps or fps <= 0:
            raise ValueError(f"fps must be a positive integer, got {fps!r}")
        self.fps = int(fps)
        self.image_shape = tuple(image_shape)
        try:
            enc = RGBEncoderConfig(vcodec=vcodec, crf=crf, g=gop, preset=preset, pix_fmt=pix_fmt)
        except ValueError as exc:   # name our keys: LeRobot's message names its own
            raise ValueError(f"demos.vcodec={vcodec!r} / demos.pix_fmt={pix_fmt!r} / demos.crf={crf!r}: {exc}") from exc
        self.ds = LeRobotDataset.create(repo_id, fps=self.fps, features=features(self.image_shape),
                                        root=self.root, robot_type="tabletop_suction_spatula", use_videos=True,
                                        video_backend="pyav", rgb_encoder=enc, streaming_encoding=True,
                                        encoder_threads=encoder_threads, encoder_queue_maxsize=512)
        self.lines: list[dict] = []

    def add_episode(self, ep: RecordedEpisode) -> int:
        """Append one recorded episode (frames, labels, actions); returns its episode index."""
        if not ep.frames:
            raise ValueError(f"episode {ep.task}/{ep.seed} has no frames")
        h, w = ep.frames[0].images["top"].shape[:2]
        if (h, w) != self.image_shape:
            raise ValueError(f"episode {ep.task}/{ep.seed} has {h}x{w} images, the dataset {self.image_shape}")
        texts = [g.text for g in ep.subgoals]
        # register in order of first appearance: task indices do not depend on hash order
        self.ds.meta.save_episode_tasks(list(dict.fromkeys(texts)))
        vecs = [action_vector(a) for a in ep.actions] or [action_vector(None)]
        for f, k in zip(ep.frames, ep.labels, strict=True):
            self.ds.add_frame({"observation.images.top": f.images["top"],
                               "observation.images.front": f.images["front"],
                               "observation.state": f.state, "action": vecs[min(f.step, len(vecs) - 1)],
                               "subgoal_index": np.array([k], np.int64), "task": texts[k]})
        self.ds.save_episode()
        index = len(self.lines)
        self.lines.append(ep.metadata(index))
        return index

    def abort(self) -> None:
        """Stop LeRobot's writers (encoder threads, parquet writers) without a sidecar.

        Called before an unfinished dataset folder is deleted: otherwise LeRobot's writer
        finalises itself when garbage collected and writes into the deleted folder again.
        """
        import contextlib

        with contextlib.suppress(Exception):
            self.ds.finalize()

    def finalize(self) -> None:
        """Close the LeRobot writers (parquet footers) and write the sub-goal sidecar."""
        self.ds.finalize()
        side = self.root / SIDECAR
        side.parent.mkdir(parents=True, exist_ok=True)
        side.write_text("".join(json.dumps(line, sort_keys=True) + "\n" for line in self.lines))


def read_sidecar(root: str | Path) -> list[dict]:
    """The per-episode sub-goal lines of a demo dataset (errors name the file and line)."""
    path = Path(root) / SIDECAR
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist: not a demo dataset written by pipelines.demos")
    out = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        try:
            row = json.loads(line)
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}:{n}: corrupted sidecar line ({exc})") from None
        if row.get("episode_index") != len(out):
            raise ValueError(f"{path}:{n}: expected episode_index {len(out)}, got {row.get('episode_index')!r}")
        out.append(row)
    return out


def load_demos(root: str | Path, repo_id: str = REPO_ID):
    """``(LeRobotDataset, sidecar lines)`` of a demo dataset on disk, offline (pyav decoding)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = Path(root)
    info = root / "meta" / "info.json"
    if not info.exists():
        raise FileNotFoundError(f"{info} does not exist: {root} is not a LeRobot dataset")
    try:
        json.loads(info.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{info}: corrupted JSON ({exc})") from None
    meta = read_sidecar(root)
    try:
        ds = LeRobotDataset(repo_id, root=root, video_backend="pyav")
    except Exception as exc:  # noqa: BLE001 - lerobot / pyarrow raise many types; name the folder
        raise ValueError(f"cannot load the LeRobot dataset at {root}: {type(exc).__name__}: {exc}") from exc
    if ds.num_episodes != len(meta):
        raise ValueError(f"{root / SIDECAR} has {len(meta)} episodes, the dataset {ds.num_episodes}")
    return ds, meta


def folder_bytes(path: str | Path) -> int:
    """Total size of the files under ``path``."""
    return sum(p.stat().st_size for p in Path(path).rglob("*") if p.is_file())


def bench_demos(n: int = 20, task: str = "visual_manipulation", level: str = "L1", seed_start: int = 300000,
                image_shape: tuple[int, int] = (128, 256), fps: int = 10, vcodec: str = "h264",
                preset: str | int | None = None, encoder_threads: int | None = None, crf: int | None = 18,
                pix_fmt: str = "yuv444p") -> dict[str, Any]:
    """Recorded demo episodes per second, everything a user pays for included: sampling, building
    and settling the scene, the oracle's motions with both cameras rendered at ``fps``, the
    sub-goal labels, LeRobot writing with video encoding, and ``finalize``; plus bytes per episode.

    One warm-up episode (first GL context, imports) is not timed. Seeds from 300000 (benchmarks
    use neither dataset nor evaluation seeds).
    """
    import tempfile
    import time

    from pipelines.sim.world import WorldConfig
    from pipelines.tasks.env import TabletopEnv

    wc = WorldConfig(image_height=image_shape[0], image_width=image_shape[1])
    env = TabletopEnv("vima", task, level, wc, segmentation=False, render_assets=False)
    with tempfile.TemporaryDirectory() as tmp:
        opts = {"vcodec": vcodec, "preset": preset, "encoder_threads": encoder_threads, "crf": crf, "pix_fmt": pix_fmt}
        warm = DemoWriter(Path(tmp) / "warm", fps, image_shape, **opts)
        warm.add_episode(record_oracle_episode(env, seed_start - 1, fps))
        warm.finalize()
        root = Path(tmp) / "demos"
        c0 = time.process_time()  # CPU seconds of every thread (encoders included): robust to a busy machine
        t0 = time.perf_counter()
        writer = DemoWriter(root, fps, image_shape, **opts)
        kept = frames = 0
        t_record = 0.0
        for seed in range(seed_start, seed_start + n):
            t1 = time.perf_counter()
            ep = record_oracle_episode(env, seed, fps)
            t_record += time.perf_counter() - t1
            if ep.success:
                writer.add_episode(ep)
                kept += 1
                frames += len(ep.frames)
        writer.finalize()
        wall = time.perf_counter() - t0
        cpu = time.process_time() - c0
        size = folder_bytes(root)
    env.close()
    return {"task": task, "level": level, "episodes": n, "kept": kept, "resolution": list(image_shape),
            "fps": fps, "vcodec": vcodec, "preset": preset, "encoder_threads": encoder_threads, "crf": crf,
            "pix_fmt": pix_fmt,
            "episodes_per_s": round(n / wall, 3),
            "frames_per_episode": round(frames / max(kept, 1), 1),
            "record_s_per_episode": round(t_record / n, 4),  # sampling, simulation, rendering, labels
            "save_s_per_episode": round((wall - t_record) / n, 4),  # LeRobot: video encoding, stats, parquet
            "cpu_s_per_episode": round(cpu / n, 4), "episodes_per_cpu_s": round(n / cpu, 3),
            "bytes_per_episode": round(size / max(kept, 1)), "wall_s": round(wall, 2),
            "load_average_1min": round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None}
