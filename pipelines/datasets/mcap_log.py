"""Rollout logs as MCAP files with Foxglove's well-known schemas (they open in Foxglove as they are).

One file per episode. Topics and schemas:

==================  ==================================  ==============================================
topic               schema (encoding)                   content
==================  ==================================  ==============================================
/camera/top         foxglove.CompressedImage (protobuf)  every recorded frame of the top camera (JPEG)
/camera/front       foxglove.CompressedImage (protobuf)  the same for the oblique front camera
/tf                 foxglove.FrameTransforms (protobuf)  every frame: table -> obj_<i> and the tool pose
/action             pipelines.Action (json, jsonschema)  each action, at its first frame
/subinstruction     foxglove.Log (protobuf)              each sub-instruction (+ assertions), at its first frame
/outcome            foxglove.Log (protobuf)              how the episode ended, at the last frame
==================  ==================================  ==============================================

Log times are sim time from the episode start (frame n at n / fps seconds), so a log's bytes
depend only on the episode. The file also carries an ``episode`` metadata record (suite, task,
level, seed, agent, instruction, outcome, objects as JSON). Files are written aside and renamed
into place when finished: a killed run leaves no partial ``.mcap``.

Live logging, as ``evaluate`` does with ``eval.log_mcap=true``:

    >>> import tempfile, pathlib
    >>> from pipelines.agents.oracle import OracleAgent
    >>> from pipelines.tasks.env import TabletopEnv
    >>> env = TabletopEnv("vima", "rotate", "L1", segmentation=False, render_assets=False)
    >>> obs, info = env.reset(seed=0)
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "rotate_L1_0.mcap"
    >>> rec = McapRecorder(path, agent="oracle").attach(env, obs)
    >>> summary = rec.finish(OracleAgent().run_episode(env, obs, info))
    >>> read_mcap(path)["counts"] == summary["counts"], summary["counts"]["/outcome"]
    (True, 1)
"""

from __future__ import annotations

import io
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from pipelines.datasets.demos import CAMERAS, EpisodeTrace, Frame, RecordedEpisode, episode_from_trace

ACTION_SCHEMA = {
    "title": "pipelines.Action",
    "type": "object",
    "properties": {
        "step": {"type": "integer", "description": "action index in the episode"},
        "primitive": {"type": "string", "enum": ["pick_place", "push", "invalid"]},
        "pose0": {"type": "array", "items": {"type": "number"}, "description": "pick / push start (x, y), m"},
        "pose1": {"type": "array", "items": {"type": "number"}, "description": "place / push end (x, y), m"},
        "rotation": {"type": "number", "description": "yaw change, rad (counter-clockwise from the top)"},
    },
}


def _ns(frame: int, fps: float) -> int:
    return int(round(frame * 1e9 / fps))


def _quat_yaw(yaw: float):
    from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion

    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))


class McapEpisodeWriter:
    """Low-level writer of one episode log (frames, actions, sub-instructions, outcome)."""

    def __init__(self, path: str | Path, fps: float = 10.0, jpeg_quality: int = 90):
        from mcap.writer import CompressionType, Writer
        from mcap_protobuf.schema import register_schema

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = self.path.with_name(f".{self.path.name}.tmp{os.getpid()}")
        self.fps, self.quality = float(fps), int(jpeg_quality)
        self._fh = open(self.tmp, "wb")  # noqa: SIM115 - closed in finish() / abort()
        self._w = Writer(self._fh, compression=CompressionType.ZSTD)
        self._w.start(profile="", library="pipelines.datasets.mcap_log")
        from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
        from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
        from foxglove_schemas_protobuf.Log_pb2 import Log

        self._register_schema = register_schema
        self._types = {"CompressedImage": CompressedImage, "FrameTransforms": FrameTransforms, "Log": Log}
        self._channels: dict[str, int] = {}
        self._schema_ids: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        self.schemas: dict[str, str] = {}
        self.last_frame = 0

    # -- channels -----------------------------------------------------------------------
    def _channel(self, topic: str, proto=None) -> int:
        if topic in self._channels:
            return self._channels[topic]
        if proto is not None:
            name = proto.DESCRIPTOR.full_name
            if name not in self._schema_ids:
                self._schema_ids[name] = self._register_schema(self._w, proto)
            cid = self._w.register_channel(topic=topic, message_encoding="protobuf",
                                           schema_id=self._schema_ids[name])
        else:
            name = ACTION_SCHEMA["title"]
            if name not in self._schema_ids:
                self._schema_ids[name] = self._w.register_schema(name=name, encoding="jsonschema",
                                                                 data=json.dumps(ACTION_SCHEMA).encode())
            cid = self._w.register_channel(topic=topic, message_encoding="json", schema_id=self._schema_ids[name])
        self._channels[topic] = cid
        self.schemas[topic] = name
        self.counts.setdefault(topic, 0)
        return cid

    def _write(self, topic: str, frame: int, data: bytes, proto=None) -> None:
        cid = self._channel(topic, proto)
        t = _ns(frame, self.fps)
        self._w.add_message(channel_id=cid, log_time=t, publish_time=t, data=data, sequence=self.counts[topic])
        self.counts[topic] += 1

    def _stamp(self, frame: int):
        from google.protobuf.timestamp_pb2 import Timestamp

        t = _ns(frame, self.fps)
        return Timestamp(seconds=t // 1_000_000_000, nanos=t % 1_000_000_000)

    # -- messages -----------------------------------------------------------------------
    def frame(self, n: int, frame: Frame, names: list[str], tool: str) -> None:
        """Both camera images and every object / tool pose of frame ``n``."""
        from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
        from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
        from PIL import Image

        CompressedImage, FrameTransforms = self._types["CompressedImage"], self._types["FrameTransforms"]
        for cam in CAMERAS:
            buf = io.BytesIO()
            Image.fromarray(np.asarray(frame.images[cam])).save(buf, format="JPEG", quality=self.quality)
            msg = CompressedImage(timestamp=self._stamp(n), frame_id=f"{cam}_camera", data=buf.getvalue(),
                                  format="jpeg")
            self._write(f"/camera/{cam}", n, msg.SerializeToString(), CompressedImage)
        tfs = []
        for i, name in enumerate(names):
            x, y, z, yaw = (float(v) for v in frame.poses[i])
            tfs.append(FrameTransform(timestamp=self._stamp(n), parent_frame_id="table", child_frame_id=name,
                                      translation=Vector3(x=x, y=y, z=z), rotation=_quat_yaw(yaw)))
        tx, ty, tz = (float(v) for v in frame.state[1:4])
        tfs.append(FrameTransform(timestamp=self._stamp(n), parent_frame_id="table", child_frame_id=tool,
                                  translation=Vector3(x=tx, y=ty, z=tz), rotation=_quat_yaw(0.0)))
        self._write("/tf", n, FrameTransforms(transforms=tfs).SerializeToString(), FrameTransforms)
        self.last_frame = max(self.last_frame, n)

    def action(self, n: int, step: int, action: dict | None) -> None:
        """One action (None: an invalid one), logged at frame ``n``."""
        body = {"step": int(step), "primitive": "invalid"} if action is None else {
            "step": int(step), "primitive": action["primitive"], "pose0": [float(v) for v in action["pose0"]],
            "pose1": [float(v) for v in action["pose1"]], "rotation": float(action.get("rotation", 0.0))}
        self._write("/action", n, json.dumps(body, sort_keys=True).encode())

    def json(self, topic: str, n: int, body: dict) -> None:
        """A JSON message on ``topic`` at frame ``n`` (Foxglove plots its numeric fields)."""
        self._write(topic, n, json.dumps(body, sort_keys=True).encode())

    def log(self, topic: str, n: int, message: str, name: str, level: str = "INFO") -> None:
        """A foxglove.Log message on ``topic`` at frame ``n``."""
        Log = self._types["Log"]
        msg = Log(timestamp=self._stamp(n), level=getattr(Log, level), message=message, name=name)
        self._write(topic, n, msg.SerializeToString(), Log)

    def finish(self, metadata: dict[str, str]) -> dict[str, Any]:
        """Write the metadata record, the index and the footer; move the file into place."""
        self._w.add_metadata("episode", {k: str(v) for k, v in metadata.items()})
        self._w.finish()
        self._fh.close()
        os.replace(self.tmp, self.path)
        return {"path": str(self.path), "counts": dict(self.counts), "schemas": dict(self.schemas)}

    def abort(self) -> None:
        """Drop the unfinished file."""
        if not self._fh.closed:
            self._fh.close()
        self.tmp.unlink(missing_ok=True)


def _names(objects: list[dict]) -> list[str]:
    return [f"obj_{o['index']}" for o in objects]


def _metadata(ep: RecordedEpisode, agent: str) -> dict[str, str]:
    return {"suite": ep.suite, "task": ep.task, "level": ep.level, "seed": str(ep.seed), "agent": agent,
            "instruction": ep.instruction, "prompt": ep.prompt, "outcome": ep.outcome, "reason": ep.reason,
            "fps": str(ep.fps), "objects": json.dumps(ep.objects, sort_keys=True)}


def _subgoal_logs(w: McapEpisodeWriter, ep_subgoals) -> None:
    for g in ep_subgoals:
        w.log("/subinstruction", g.start, f"{g.text} | positive: {g.positive} | negative: {g.negative}",
              name=f"subgoal {g.index}")


def _loop_logs(w: McapEpisodeWriter, steps: list[dict] | None, action_frame: list[int]) -> None:
    """A reason-act agent's steps on the timeline (MultiReAct, issue 11): each step as a foxglove.Log on
    ``/react/step`` ("Thought ... | Action ... | Observation ..."), and each ``get_reward`` result as JSON on
    ``/react/reward`` (``{"step", "subgoal", "reward", "score"}``, the sub-goal as the planner named it;
    Foxglove plots the numbers), at the frame where the robot stood when the step ended (after its
    ``env_steps``-th action; frame 0 before any)."""
    for s in steps or []:
        k = int(s.get("env_steps", 0))
        n = action_frame[min(k, len(action_frame)) - 1] if k and action_frame else 0
        text = (f"Thought: {s.get('thought', '')} | Action: {s.get('action', '')} | "
                f"Observation: {s.get('observation', '')}")
        w.log("/react/step", n, text[:2000], name=f"step {s.get('step')}", level="WARNING" if s.get("malformed")
              else "INFO")
        if s.get("tool") == "get_reward" and s.get("reward") is not None:
            body = {"step": int(s.get("step", 0)), "subgoal": str(s.get("arg", "")),
                    "reward": float(s["reward"]), "score": float(s.get("score", 0.0))}
            w.json("/react/reward", n, body)


def _outcome_log(w: McapEpisodeWriter, n: int, outcome: str, reason: str) -> None:
    w.log("/outcome", n, outcome + (f": {reason}" if reason else ""), name="outcome",
          level="INFO" if outcome == "success" else "WARNING")


def write_episode_mcap(path: str | Path, ep: RecordedEpisode, agent: str = "oracle",
                       jpeg_quality: int = 90) -> dict[str, Any]:
    """Write a recorded (demo) episode as an MCAP log; returns {path, counts, schemas}."""
    if not ep.frames:
        raise ValueError(f"episode {ep.task}/{ep.seed} has no frames to log")
    w = McapEpisodeWriter(path, ep.fps, jpeg_quality)
    try:
        names = _names(ep.objects)
        idx = [o["index"] for o in ep.objects]
        tool = "suction_cup" if ep.end_effector == "suction" else "spatula"
        first: dict[int, int] = {}
        for n, f in enumerate(ep.frames):
            w.frame(n, _select(f, idx), names, tool)
            first.setdefault(f.step, n)
        for k, a in enumerate(ep.actions):
            w.action(first.get(k, 0), k, a)
        _subgoal_logs(w, ep.subgoals)
        _outcome_log(w, len(ep.frames) - 1, ep.outcome, ep.reason)
        return w.finish(_metadata(ep, agent))
    except BaseException:
        w.abort()
        raise


def _select(frame: Frame, idx: list[int]) -> Frame:
    return Frame(frame.images, frame.state, frame.poses[idx], frame.step, frame.phase)


class McapRecorder:
    """Logs a live episode of a TabletopEnv to one MCAP file (frames as they come, labels at the end).

    Use: ``rec = McapRecorder(path, agent=name).attach(env, obs)`` right after ``env.reset``,
    let the agent run, then ``rec.finish(result)`` with its EpisodeResult (``finish(None,
    reason=...)`` for a crash, which logs outcome ``crash``). ``finish`` gives the env back its
    own ``step`` / ``on_frame``.
    """

    def __init__(self, path: str | Path, agent: str = "", fps: float | None = None, jpeg_quality: int = 90):
        self.path, self.agent, self.fps, self.quality = Path(path), agent, fps, jpeg_quality
        self.trace: EpisodeTrace | None = None
        self.writer: McapEpisodeWriter | None = None
        self.env = None
        self.summary: dict[str, Any] | None = None  # set by finish()

    def attach(self, env, obs: dict) -> McapRecorder:
        """Start logging ``env`` (already reset; ``obs`` is the reset observation)."""
        if self.fps is not None:
            env.frame_fps = float(self.fps)
        self.env = env
        self.writer = McapEpisodeWriter(self.path, env.frame_fps, self.quality)
        ep = env.episode
        self._idx = [i for i, o in enumerate(ep.objects) if not o.meta.get("asset_only")]
        self._names = [f"obj_{i}" for i in self._idx]
        self._tool = "suction_cup" if ep.end_effector == "suction" else "spatula"
        self._action_frame: list[int] = []

        def on_frame(frame: Frame, n: int) -> None:
            self.writer.frame(n, _select(frame, self._idx), self._names, self._tool)

        def on_step(fact, info) -> None:
            self.writer.action(fact.frames[0], fact.step, self.trace.actions[-1])
            self._action_frame.append(int(fact.frames[1]) - 1)  # the settled frame after action k

        self.trace = EpisodeTrace(keep_frames=False, on_frame_cb=on_frame, on_step_cb=on_step)
        try:
            self.trace.attach(env, obs)
        except BaseException:
            self.writer.abort()
            raise
        return self

    def finish(self, result=None, reason: str = "") -> dict[str, Any]:
        """Close the log with the episode's outcome; returns {path, counts, schemas}.

        A second call returns the first call's summary and writes nothing.
        """
        if self.summary is not None:
            return self.summary
        if self.trace is None or self.writer is None:
            raise RuntimeError("McapRecorder.finish() before attach()")
        trace, w, env = self.trace, self.writer, self.env
        trace.detach()
        try:
            if result is None:  # evaluate's reasons already say "crash: ..."
                outcome, why = "crash", reason.removeprefix("crash: ")
            else:
                outcome, why = result.outcome, result.reason or reason
            info = dict(trace.last_info, outcome=outcome, reason=why)
            seed = int(env.episode.seed)
            ep = episode_from_trace(env, trace, seed, info, w.fps)
            _subgoal_logs(w, trace.subgoals())
            _loop_logs(w, getattr(result, "trace", None), self._action_frame)
            _outcome_log(w, max(trace.n_frames - 1, 0), outcome, why)
            meta = _metadata(ep, self.agent)
            meta["outcome"] = outcome
            self.summary = w.finish(meta)
            return self.summary
        except BaseException:
            w.abort()
            raise
        finally:
            self.trace = self.writer = None

    def close(self, reason: str = "") -> None:
        """After a crash: log outcome ``crash`` with ``reason`` if the log is still open; never raises
        (a log that cannot be finished is dropped), so the caller's error handling goes on."""
        if self.summary is not None or self.writer is None:
            return
        try:
            self.finish(None, reason=reason)
        except Exception as exc:  # noqa: BLE001 - the episode already failed; keep the run going
            import logging

            logging.getLogger(__name__).warning("MCAP log %s dropped: %s", self.path, exc)


def episode_log_path(out_root: str | Path, agent: str, task: str, level: str, seed: int) -> Path:
    """Where ``evaluate`` logs an episode: ``<out_root>/<agent>/mcap/<task>__<level>__<seed>.mcap``
    (a relative ``out_root`` is taken from the repository root)."""
    from pipelines.config import ROOT

    root = Path(out_root)
    root = root if root.is_absolute() else ROOT / root
    return root / agent / "mcap" / f"{task}__{level}__{seed}.mcap"


def read_mcap(path: str | Path) -> dict[str, Any]:
    """Summary of an MCAP log read back with the mcap reader: schemas and message counts per
    topic, the episode metadata, and the decoded sub-instructions and outcome.

    A missing or corrupted file raises an error that names it.
    """
    from mcap.reader import make_reader

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist")
    counts: dict[str, int] = {}
    schemas: dict[str, str] = {}
    texts: dict[str, list] = {"/subinstruction": [], "/outcome": [], "/action": [], "/react/step": [],
                              "/react/reward": []}
    try:
        with open(path, "rb") as fh:
            reader = make_reader(fh)
            meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            for schema, channel, message, decoded in _iter(reader):
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
                schemas[channel.topic] = schema.name if schema else ""
                if channel.topic in ("/subinstruction", "/outcome", "/react/step"):
                    texts[channel.topic].append(decoded.message)
                elif channel.topic == "/action":
                    texts["/action"].append(json.loads(message.data))
                elif channel.topic == "/react/reward":
                    texts["/react/reward"].append({**json.loads(message.data), "log_time": int(message.log_time)})
    except Exception as exc:  # noqa: BLE001 - the mcap library raises many types on bad bytes
        raise ValueError(f"{path}: not a readable MCAP file ({type(exc).__name__}: {exc})") from None
    return {"path": str(path), "counts": counts, "schemas": schemas, "metadata": meta.get("episode", {}),
            "subinstructions": texts["/subinstruction"], "outcome": texts["/outcome"], "actions": texts["/action"],
            "react_steps": texts["/react/step"], "rewards": texts["/react/reward"]}


def _iter(reader):
    """(schema, channel, message, decoded) with JSON channels decoded as dicts."""
    from mcap_protobuf.decoder import DecoderFactory

    proto = DecoderFactory()
    decoders: dict[int, Any] = {}
    for schema, channel, message in reader.iter_messages(log_time_order=True):
        if channel.message_encoding == "json":
            yield schema, channel, message, json.loads(message.data)
            continue
        if channel.id not in decoders:
            decoders[channel.id] = proto.decoder_for(channel.message_encoding, schema)
        yield schema, channel, message, decoders[channel.id](message.data)
