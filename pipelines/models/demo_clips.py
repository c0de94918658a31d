"""Demonstration videos as inputs of the MultiReAct models: decoded frames, key frames, splits, examples.

Reads a demo dataset written by the ``demos`` stage (LeRobot v3 + ``meta/subgoals.jsonl``) without
the simulator: the episodes' metadata comes from :class:`lerobot.datasets.lerobot_dataset.LeRobotDatasetMetadata`,
the frames from the dataset's MP4 files decoded once, in order, with PyAV (about 1,300 frames/s
here; ``LeRobotDataset[i]`` decodes one frame at a time, ~25 ms each). Only the frames the models
use are kept: the key frames (:func:`pipelines.models.captioner.keyframe_indices`, what the
captioner sees, found from the pixels alone exactly as at inference) and the sub-goal boundary
frames (the frame 0 and the settled frame ``end - 1`` of every sub-goal, from the labels: what
the reward model is trained and evaluated on).

Examples built here:

- :func:`caption_examples`: (key frames, sub-instructions) of whole episodes and, optionally, of
  every contiguous run of sub-goals inside one (a clip from the boundary before sub-goal i to the
  boundary after sub-goal j, captioned with sub-instructions i..j renumbered) - the same video
  statistics, several times the examples;
- :func:`reward_examples`: (start frame, current frame, sub-goal sentence and assertions, holds)
  for every sub-goal and every pair of boundaries at which its truth is known from the labels
  (see the function).

And :func:`estimate_rotation`: how far the object that changed between two frames turned in place, read
from the pixels (the captioner replaces the number its decoder wrote before "degrees" in "rotate the ... 120
degrees" by this turn: :meth:`pipelines.models.captioner.Captioner.decode_slots` with ``frames``).

Example:
    >>> ep = DemoEpisode(index=0, task="t", level="L1", seed=1, length=30,
    ...                  sub_instructions=[{"text": "a", "positive": "p", "negative": "n", "start": 0, "end": 30,
    ...                                     "objects": ["x"]}], keyframes=[0, 29], frames={})
    >>> ep.boundaries, [(e.start, e.frame, e.holds) for e in reward_examples([ep])]
    ([0, 29], [(0, 29, True), (0, 0, False)])
"""

from __future__ import annotations

import json
import logging
from collections import Counter, defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger("pipelines.models.demo_clips")

SIDECAR = "meta/subgoals.jsonl"   # written by pipelines.datasets.demos (same relative path)
CAMERA_KEY = "observation.images.{camera}"


@dataclass
class DemoEpisode:
    """One demonstration: labels, key frames and the decoded frames the models need."""

    index: int
    task: str
    level: str
    seed: int
    length: int
    sub_instructions: list[dict[str, Any]]   # the sidecar's ordered sub-goals (text, positive, negative, start, end)
    keyframes: list[int]                     # frame indices found from the pixels (captioner input)
    frames: dict[int, np.ndarray] = field(default_factory=dict)  # frame index -> (H, W, 3) uint8
    objects: list[dict[str, Any]] = field(default_factory=list)  # the sidecar's objects (description, shape, texture)

    @property
    def texts(self) -> list[str]:
        return [s["text"] for s in self.sub_instructions]

    @property
    def boundaries(self) -> list[int]:
        """Frame 0 and the settled last frame of every sub-goal (n + 1 frames for n sub-goals)."""
        return [0] + [int(s["end"]) - 1 for s in self.sub_instructions]


def read_sidecar(root: str | Path) -> list[dict[str, Any]]:
    """The per-episode lines of ``meta/subgoals.jsonl`` (errors name the file and the line)."""
    path = Path(root) / SIDECAR
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist: not a demo dataset written by the demos stage")
    out = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}:{n}: corrupted sidecar line ({exc})") from None
    return out


def _decode_frames(path: Path):
    """Yield ``(index, frame)`` for every frame of one MP4 file, in order (index = presentation time x fps)."""
    import av

    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        fps = float(stream.average_rate or stream.guessed_rate)
        for frame in container.decode(stream):
            t = float(frame.pts * stream.time_base) if frame.pts is not None else float(frame.time)
            yield int(round(t * fps)), frame.to_ndarray(format="rgb24")


def _decode_file(path: Path) -> dict[int, np.ndarray]:
    """Every frame of one MP4 file, keyed by its index (presentation time x fps, rounded)."""
    return dict(_decode_frames(path))


def iter_episode_videos(root: str | Path, camera: str = "top", repo_id: str = "local/vima_demos"):
    """Yield ``(episode_index, frames (T, H, W, 3) uint8)`` for every episode, in order.

    The MP4 files (LeRobot v3 packs many episodes into one) are decoded as a stream: only the frames of
    the episodes not yet complete are held (a whole file decoded at once held ~3 GB for 544 episodes).
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    root = Path(root)
    meta = LeRobotDatasetMetadata(repo_id, root=root)
    key = CAMERA_KEY.format(camera=camera)
    if key not in meta.video_keys:
        raise ValueError(f"{root}: no video {key!r}; videos: {meta.video_keys}")
    eps = meta.episodes
    fps = float(meta.fps)
    spans = []
    for k in range(meta.total_episodes):
        first = int(round(float(eps[f"videos/{key}/from_timestamp"][k]) * fps))
        spans.append((root / meta.get_video_file_path(k, key), first, int(eps["length"][k])))
    k = 0
    while k < len(spans):
        path = spans[k][0]
        group = [k]                                   # consecutive episodes stored in this file
        while group[-1] + 1 < len(spans) and spans[group[-1] + 1][0] == path:
            group.append(group[-1] + 1)
        wanted = {j: {} for j in group}
        owner = {spans[j][1] + i: j for j in group for i in range(spans[j][2])}
        pending = list(group)
        for idx, img in _decode_frames(path):
            j = owner.get(idx)
            if j is None:
                continue
            wanted[j][idx] = img
            while pending and len(wanted[pending[0]]) == spans[pending[0]][2]:   # complete: hand it out
                e = pending.pop(0)
                _, first, n = spans[e]
                got = wanted.pop(e)
                yield e, np.stack([got[first + i] for i in range(n)])
            if not pending:
                break
        for e in pending:
            _, first, n = spans[e]
            missing = sorted(set(range(first, first + n)) - set(wanted[e]))
            raise ValueError(f"{path}: episode {e} needs frame {missing[0]} (frames {first}..{first + n - 1}), "
                             f"which the video does not have")
        k = group[-1] + 1


def load_demo_episodes(root: str | Path, camera: str = "top", keyframe_options: dict[str, Any] | None = None,
                       repo_id: str = "local/vima_demos", keep: str = "keyframes+boundaries") -> list[DemoEpisode]:
    """Every episode of the demo dataset at ``root`` (a ``lerobot/`` folder) with its key frames.

    ``keep``: which decoded frames to hold in memory: ``keyframes+boundaries`` (default),
    ``keyframes``, ``boundaries`` or ``all``.
    """
    from pipelines.models.captioner import keyframe_indices

    lines = read_sidecar(root)
    out: list[DemoEpisode] = []
    for k, frames in iter_episode_videos(root, camera, repo_id):
        if k >= len(lines):
            raise ValueError(f"{Path(root) / SIDECAR} has {len(lines)} episodes, the dataset more")
        m = lines[k]
        kf = keyframe_indices(frames, **(keyframe_options or {}))
        ep = DemoEpisode(int(m["episode_index"]), m["task"], m["level"], int(m["seed"]), len(frames),
                         list(m["sub_instructions"]), kf, objects=list(m.get("objects", [])))
        wanted: set[int] = set()
        if "keyframes" in keep or keep == "all":
            wanted |= set(kf)
        if "boundaries" in keep or keep == "all":
            wanted |= {min(max(b, 0), len(frames) - 1) for b in ep.boundaries}
        if keep == "all":
            wanted = set(range(len(frames)))
        ep.frames = {i: frames[i].copy() for i in sorted(wanted)}  # copies: a view would keep the whole video
        out.append(ep)
    if len(out) != len(lines):
        raise ValueError(f"{root}: the sidecar lists {len(lines)} episodes, the videos hold {len(out)}")
    return out


def split_by_task(episodes: Sequence[DemoEpisode], test_per_task: int) -> tuple[list[DemoEpisode], list[DemoEpisode]]:
    """(train, test): the last ``test_per_task`` episodes of every (task, level), by seed, are held out."""
    groups: dict[tuple[str, str], list[DemoEpisode]] = defaultdict(list)
    for ep in episodes:
        groups[(ep.task, ep.level)].append(ep)
    train, test = [], []
    for key in sorted(groups):
        eps = sorted(groups[key], key=lambda e: e.seed)
        n_test = min(test_per_task, max(0, len(eps) - 1))  # keep at least one episode of each task to train on
        train += eps[: len(eps) - n_test]
        test += eps[len(eps) - n_test:]
    return sorted(train, key=lambda e: e.index), sorted(test, key=lambda e: e.index)


# ------------------------------------------------------------------------------ captioner examples
@dataclass(frozen=True)
class CaptionExample:
    episode: int            # position of the episode in the list given to caption_examples
    frames: tuple[int, ...]  # frame indices (key frames of the clip)
    texts: tuple[str, ...]   # its sub-instructions, in order
    subgoals: tuple[int, ...] = ()  # their indices in the episode's sub_instructions


def caption_examples(episodes: Sequence[DemoEpisode], clips: bool = False) -> list[CaptionExample]:
    """Whole episodes (and, with ``clips``, every contiguous run of sub-goals) with their key frames.

    A clip of sub-goals i..j starts at the key frame nearest the boundary before sub-goal i and
    ends at the one nearest the boundary after j; clips whose boundaries have no key frame of
    their own (sweeps, where the spatula never leaves the view) are skipped.
    """
    out: list[CaptionExample] = []
    for e, ep in enumerate(episodes):
        out.append(CaptionExample(e, tuple(ep.keyframes), tuple(ep.texts), tuple(range(len(ep.texts)))))
        n = len(ep.sub_instructions)
        if not clips or n < 2:
            continue
        kf = np.asarray(ep.keyframes)
        # key frame position of each boundary (None when no key frame lies in the rest period after it)
        pos: list[int | None] = [0]
        for b in ep.boundaries[1:]:
            near = np.nonzero((kf >= b - 1) & (kf <= b + 12))[0]
            pos.append(int(near[0]) if len(near) else None)
        pos[-1] = len(kf) - 1
        for i in range(n):
            for j in range(i, n):
                if (i, j) == (0, n - 1) or pos[i] is None or pos[j + 1] is None or pos[j + 1] <= pos[i]:
                    continue
                out.append(CaptionExample(e, tuple(int(v) for v in kf[pos[i]:pos[j + 1] + 1]),
                                          tuple(ep.texts[i:j + 1]), tuple(range(i, j + 1))))
    return out


# ------------------------------------------------------------------------------ reward examples
@dataclass(frozen=True)
class RewardExample:
    episode: int     # position of the episode in the list given to reward_examples
    subgoal: int     # sub-goal index in the episode (whose sentence and assertions are judged)
    frame: int       # frame index (a boundary frame): the current frame
    positive: str
    negative: str
    holds: bool      # the positive assertion holds in the frame
    direct: bool     # the frame is the sub-goal's own before / after frame (the evaluation pairs)
    start: int = 0   # frame where the judged change started (the sub-goal's start; "other": another's)
    text: str = ""   # the sub-instruction sentence
    pair: str = ""   # after | before (direct) | later | other (see reward_examples)


def reward_examples(episodes: Sequence[DemoEpisode], extended: bool = False,
                    others: bool = False) -> list[RewardExample]:
    """(start frame, current frame, sub-goal, truth) at sub-goal boundaries, with the truth known from the labels.

    Direct pairs (start = the boundary before sub-goal i): ``after`` - the positive holds in the
    settled frame after sub-goal i (the simulator checked it when labelling); ``before`` - it does
    not hold in the start frame itself, unless the episode asserted the same positive earlier
    (``follow_motion`` repeating a move, two sweeps of identically described blocks): those are
    ambiguous and skipped.

    ``extended`` adds ``later`` pairs: the positive keeps holding after sub-goal i until a later
    sub-goal moves the same object (start: still the boundary before i). ``others`` adds pairs
    where something else happened: for every earlier sub-goal k back to the last one that moved
    sub-goal i's object (included: it moved the object, but not to this goal), the change from the
    boundary before k to the one after it, judged against sub-goal i's sentence, which does not
    hold yet (not for repeated positives). They need the start frame to tell "it did not happen"
    from "it happened before".
    """
    out: list[RewardExample] = []
    for e, ep in enumerate(episodes):
        subs = ep.sub_instructions
        b = ep.boundaries
        for i, s in enumerate(subs):
            obj = (s.get("objects") or [None])[0]
            pos, neg, text = s["positive"], s["negative"], s.get("text", "")
            ex = lambda start, frame, holds, direct, pair: RewardExample(  # noqa: E731
                e, i, frame, pos, neg, holds, direct, start, text, pair)
            out.append(ex(b[i], b[i + 1], True, True, "after"))
            repeated = any(t["positive"] == pos for t in subs[:i])
            if not repeated:
                out.append(ex(b[i], b[i], False, True, "before"))
            if extended:
                for k in range(i + 1, len(subs)):          # later: until the object moves again
                    if (subs[k].get("objects") or [None])[0] == obj:
                        break
                    out.append(ex(b[i], b[k + 1], True, False, "later"))
            if others and not repeated:
                for k in range(i - 1, -1, -1):             # another sub-goal's change: not this one yet
                    out.append(ex(b[k], b[k + 1], False, False, "other"))
                    if (subs[k].get("objects") or [None])[0] == obj:
                        break
    return out


#: word swaps that move a place to another one ("the left peg" -> "the right peg", "top left" -> "bottom left")
_PLACE_SWAPS = (("left", "right"), ("right", "left"), ("top", "bottom"), ("bottom", "top"))


def swapped_examples(episodes: Sequence[DemoEpisode]) -> list[RewardExample]:
    """Counterfactual sentences on the frames after each sub-goal (start: the boundary before it),
    which do not hold: the moved object or the reference replaced by another object of the scene,
    a place word swapped (left / right, top / bottom), or another angle. Only the sentence differs
    from a pair that holds, so a model that ignores what the sentence says cannot tell them apart.
    A swap that gives a sentence of the same episode is skipped (it may hold), and so are object
    swaps of "back where it was" (an object that never moved is where it was).

    >>> ep = DemoEpisode(index=0, task="t", level="L1", seed=1, length=30, keyframes=[0, 29],
    ...                  sub_instructions=[{"text": "put the red block into the blue bowl", "kind": "put_in",
    ...                                     "positive": "p", "negative": "n", "start": 0, "end": 30,
    ...                                     "objects": ["red block", "blue bowl"]}],
    ...                  objects=[{"description": d} for d in ("red block", "blue bowl", "green star")])
    >>> sorted(e.text for e in swapped_examples([ep]))
    ['put the green star into the blue bowl', 'put the red block into the green star']
    """
    out: list[RewardExample] = []
    for e, ep in enumerate(episodes):
        b = ep.boundaries
        texts = {s.get("text", "") for s in ep.sub_instructions}
        names = sorted({str(o.get("description")) for o in ep.objects if o.get("description")})
        for i, s in enumerate(ep.sub_instructions):
            text, objs = s.get("text", ""), list(s.get("objects") or [])
            rng = np.random.default_rng([ep.seed, ep.index, i, 5])
            cands: list[str] = []
            for k, obj in enumerate(objs[:2]):
                if k == 0 and s.get("kind") == "put_back":
                    continue
                others = [n for n in names if n not in objs]
                if f"the {obj} " in f"{text} " and others:
                    new = str(rng.choice(others))
                    cands.append(f"{text} ".replace(f"the {obj} ", f"the {new} ", 1).strip())
            words = text.split()
            for j, w in enumerate(words):
                for a, c in _PLACE_SWAPS:
                    if w == a:
                        cands.append(" ".join(words[:j] + [c] + words[j + 1:]))
                if w.isdigit() and j + 1 < len(words) and words[j + 1] == "degrees":
                    angles = [d for d in range(30, 181, 30) if abs(d - int(w)) >= 30]
                    cands.append(" ".join(words[:j] + [str(rng.choice(angles))] + words[j + 1:]))
            for t in dict.fromkeys(cands):
                if t not in texts and t != text:
                    # no assertion pair: the labels' pair is the original sentence's (condition: sentence only)
                    out.append(RewardExample(e, i, b[i + 1], "", "", False, False, b[i], t, "swapped"))
    return out


# ------------------------------------------------------------------------------ batching
@dataclass(frozen=True)
class BucketSampler:
    """Batches whose examples all have the same length (frames per video): no padding frames.

    Each epoch shuffles every length bucket with a seeded generator, cuts it into batches (a
    bucket's last, partial batch wraps around it) and shuffles the batch order; step ``s`` of
    process ``rank`` out of ``world`` takes batch ``s * world + rank``, so the order depends only
    on (seed, step, rank, world), as with :class:`pipelines.models.training.EpochSampler`.

    >>> lengths = (2, 2, 3, 3, 3)
    >>> s = BucketSampler(lengths, 2, seed=0)
    >>> s.batches_per_epoch, all(len({lengths[i] for i in s.indices(k)}) == 1 for k in range(10))
    (3, True)
    """

    lengths: tuple[int, ...]
    batch_size: int
    seed: int = 0

    @property
    def batches_per_epoch(self) -> int:
        return sum(-(-n // self.batch_size) for n in Counter(self.lengths).values())

    def epoch(self, e: int) -> list[np.ndarray]:
        """The batches (index arrays) of epoch ``e``, in order."""
        return _epoch(self, int(e))

    def indices(self, step: int, rank: int = 0, world: int = 1) -> np.ndarray:
        if not self.lengths:
            raise ValueError("BucketSampler: the dataset is empty")
        e, j = divmod(step * world + rank, self.batches_per_epoch)
        return self.epoch(e)[j]


@lru_cache(maxsize=4)
def _epoch(sampler: BucketSampler, e: int) -> list[np.ndarray]:
    rng = np.random.default_rng([sampler.seed, e])
    lengths = np.asarray(sampler.lengths)
    batches = []
    for length in sorted(set(sampler.lengths)):
        idx = rng.permutation(np.nonzero(lengths == length)[0])
        for s in range(0, len(idx), sampler.batch_size):
            batches.append(np.resize(np.roll(idx, -s), sampler.batch_size))
    return [batches[k] for k in rng.permutation(len(batches))]


# ------------------------------------------------------------------------------ cached model inputs
class FrameCache:
    """Model inputs of single frames, computed once per frame (a frozen tower's features, say).

    ``prepare(images (B, 3, H, W) in [0, 1]) -> (B, ...)`` runs in batches under ``no_grad``;
    results are kept as float16 when ``half`` (half the memory; float32 again on the way out).
    Keys are (set name, episode position in that set, frame index).
    """

    def __init__(self, episodes_by_set: dict[str, Sequence[DemoEpisode]], prepare, batch_size: int = 32,
                 half: bool = True):
        import time

        import torch

        self.items: dict[tuple[str, int, int], Any] = {}
        keys, frames = [], []
        for name, eps in episodes_by_set.items():
            for e, ep in enumerate(eps):
                for i, img in ep.frames.items():
                    keys.append((name, e, i))
                    frames.append(img)
        t0 = time.perf_counter()
        with torch.no_grad():
            for s in range(0, len(frames), batch_size):
                x = torch.from_numpy(np.stack(frames[s:s + batch_size])).permute(0, 3, 1, 2).float().div_(255.0)
                y = prepare(x)
                y = y.half() if half else y
                for k, v in zip(keys[s:s + batch_size], y, strict=True):
                    self.items[k] = v
        self.seconds = time.perf_counter() - t0
        log.info("frame cache: %d frames prepared in %.1f s", len(frames), self.seconds)

    def __len__(self) -> int:
        return len(self.items)

    def get(self, name: str, episode: int, frame: int):
        try:
            return self.items[(name, episode, frame)].float()
        except KeyError:
            raise KeyError(f"frame cache: no frame {frame} of episode {episode} in set {name!r}") from None

    def stack(self, name: str, episode: int, frames: Sequence[int]):
        """(K, ...) for the given frames of one episode."""
        import torch

        return torch.stack([self.get(name, episode, i) for i in frames])


# ------------------------------------------------------------------------------ run identity
# the one list of runtime keys lives with the training loop (re-exported for the stages that import it here)
from pipelines.models.training import RUNTIME_KEYS, schedule_fields  # noqa: E402,F401


def sidecar_hash(root: str | Path) -> str:
    """Identifies a demo dataset (its sub-goal sidecar) in checkpoint fingerprints."""
    import hashlib

    p = Path(root) / SIDECAR
    return hashlib.sha256(p.read_bytes()).hexdigest()[:16] if p.exists() else ""


def dataset_hash(root: str | Path) -> str:
    """Identifies a LeRobot dataset by the bytes of every file under ``root`` (videos included) in checkpoint
    fingerprints. The sub-goal sidecar alone (``sidecar_hash``) does not change when the same episodes are
    re-encoded: after ``demos.crf`` / ``demos.pix_fmt`` changed, ``train_actor`` resumed its finished
    checkpoint of the old frames and called it trained (2026-12-24). Every stage that trains on demos
    (captioner, reward, actor) keeps it in its fingerprint.

    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as d:
    ...     _ = (Path(d) / "a.mp4").write_bytes(b"x")
    ...     h1 = dataset_hash(d)
    ...     _ = (Path(d) / "a.mp4").write_bytes(b"y")
    ...     h1 != dataset_hash(d), len(h1)
    (True, 16)
    """
    import hashlib

    h = hashlib.sha256()
    base = Path(root)
    for f in sorted(q for q in base.rglob("*") if q.is_file()):
        h.update(f.relative_to(base).as_posix().encode())
        with f.open("rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()[:16]


def tower_hash(source: str | Path) -> str:
    """Identifies a frozen vision tower in checkpoint fingerprints: the bytes of a local tower directory
    (``models/vision``: its config and weights), else the source string itself (a hub id, "scratch").
    After ``pretrain_vision`` writes another tower, a stage that trains on it starts afresh instead of
    resuming (or declaring finished) a run made on the old one."""
    import hashlib

    from pipelines.config import repo_path

    p = repo_path(str(source)) if str(source) not in ("", "scratch") else None
    if p is None or not p.is_dir():
        return str(source)
    h = hashlib.sha256()
    for f in sorted(q for q in p.rglob("*") if q.is_file() and q.name != "metrics.json"):
        h.update(f.relative_to(p).as_posix().encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def code_hash(*modules: Any) -> str:
    """Identifies the source of ``modules`` in checkpoint fingerprints: after a code change a stage
    trains afresh instead of resuming (or declaring finished) a run of the old code."""
    import hashlib
    import inspect

    h = hashlib.sha256()
    for m in modules:
        h.update(Path(inspect.getfile(m)).read_bytes())
    return h.hexdigest()[:16]


# ------------------------------------------------------------------------------ object tags
def object_words(episodes: Sequence[DemoEpisode]) -> dict[str, dict[str, str]]:
    """How the sub-instructions name each shape and texture, read off the episodes' objects.

    An object's description is "<texture words> <shape words>" ("yellow and green stripe letter
    G"); a shape's words are the longest word suffix shared by the descriptions of its objects of
    different textures, the texture's words what precedes them. Returns {"shape": {name: words},
    "texture": {name: words}} for the names seen (a shape seen with one texture only is skipped).
    """
    by_shape: dict[str, set[tuple[str, ...]]] = defaultdict(set)
    for ep in episodes:
        for o in ep.objects:
            by_shape[o["shape"]].add(tuple(str(o["description"]).split()))
    shapes: dict[str, str] = {}
    for name, descs in by_shape.items():
        if len(descs) < 2:
            continue
        d = sorted(descs)
        n = 0
        while all(len(x) > n for x in d) and len({x[len(x) - 1 - n] for x in d}) == 1:
            n += 1
        if n:
            shapes[name] = " ".join(d[0][len(d[0]) - n:])
    textures: dict[str, str] = {}
    for ep in episodes:
        for o in ep.objects:
            words = str(o["description"]).split()
            sw = shapes.get(o["shape"], "").split()
            if sw and words[len(words) - len(sw):] == sw and len(words) > len(sw):
                textures.setdefault(o["texture"], " ".join(words[: len(words) - len(sw)]))
    return {"shape": shapes, "texture": textures}


def object_tags(vision_dir: str | Path, heads: Sequence[str], episodes: Sequence[DemoEpisode]
                ) -> dict[str, list[str]]:
    """Per tower head in ``heads`` (texture, shape), the words of each of the tower's classes as the
    sub-instructions say them (:func:`object_words`; a class the episodes never show falls back to
    its name with spaces: "red_swirl" -> "red swirl"); "" for background. Empty when the tower has no
    classes file (scratch, published towers) or ``heads`` is empty."""
    p = Path(vision_dir) / "config.json"
    if not heads or not p.exists():
        return {}
    classes = json.loads(p.read_text()).get("classes", {})
    words = object_words(episodes)
    out = {}
    for h in heads:
        if h not in classes or h not in words:
            raise ValueError(f"tag_heads: {h!r} is not a tower head with class words (tower heads: {sorted(classes)}; "
                             f"nameable: {sorted(words)})")
        out[h] = ["" if i == 0 else words[h].get(n, n.replace("_", " ")) for i, n in enumerate(classes[h])]
    return out


def renamable_classes(vision_dir: str | Path, head: str, episodes: Sequence[DemoEpisode]) -> list[int]:
    """The tower's classes of ``head`` whose names can be swapped without changing what a caption
    says: every texture; for shapes, those never seen as a base ("into" / "on" follow the base's
    shape, so renaming a bowl as a square would change the sentence, not just a name)."""
    p = Path(vision_dir) / "config.json"
    names = json.loads(p.read_text()).get("classes", {}).get(head, []) if p.exists() else []
    bases = {o.get("shape") for ep in episodes for o in ep.objects if o.get("role") == "base"}
    return [i for i, n in enumerate(names) if i > 0 and not (head == "shape" and n in bases)]


# ------------------------------------------------------------------------------ slot captions
POINTER_TEX, POINTER_SHP = "[TEX]", "[SHP]"   # = pipelines.models.captioner.POINTER_WORDS
POINTER_POS = "[POS]"                          # = pipelines.models.captioner.PLACE_POINTER
POINTER_REG = "[REG]"                          # = pipelines.models.captioner.REGION_POINTER


def place_word(text: str, place_words: Sequence[str], place_nouns: Sequence[str]) -> tuple[int, str] | None:
    """(word position, word) of the first place word of ``place_words`` followed by a noun of
    ``place_nouns`` in ``text`` ("to the left peg" -> left), or None.

    >>> place_word("move the small red disk to the left peg", ["left", "middle", "right"], ["peg"])
    (7, 'left')
    >>> place_word("the disk is left of the peg", ["left", "middle", "right"], ["peg"]) is None
    True
    """
    words = text.split()
    for i, w in enumerate(words[:-1]):
        if w in place_words and words[i + 1] in place_nouns:
            return i, w
    return None


def region_phrase(text: str, regions: Sequence[str]) -> tuple[int, int, str] | None:
    """(word position, word count, region) of the first table region of ``regions`` said as "the <region> of
    the table" in ``text``, the longest name first ("top left" before "left"), or None.

    >>> region_phrase("move the red block to the top left of the table", ["top left", "left", "top"])
    (6, 2, 'top left')
    >>> region_phrase("put the red block on the left bowl", ["left"]) is None
    True
    """
    words = text.split()
    for name in sorted(regions, key=lambda r: -len(r.split())):
        rw = name.split()
        n = len(rw)
        for i in range(1, len(words) - n - 2):
            if words[i - 1] == "the" and words[i:i + n] == rw and words[i + n:i + n + 3] == ["of", "the", "table"]:
                return i, n, name
    return None


def subgoal_transitions(frames: Sequence[int], ends: Sequence[int]) -> list[int]:
    """For each sub-goal (its settled frame ``end - 1`` in ``ends``), the position t >= 1 of the first of
    ``frames`` (the video's key frames, in order) at or after it (one frame of slack): the key-frame
    transition (t - 1 -> t) that shows it; the last when none; never before the previous sub-goal's.

    >>> subgoal_transitions([0, 20, 41, 60], [21, 40, 59])
    [1, 2, 3]
    >>> subgoal_transitions([0, 41], [21, 40])
    [1, 1]
    """
    out: list[int] = []
    f = list(frames)
    for e in ends:
        t = next((k for k in range(1, len(f)) if f[k] >= e - 1), max(len(f) - 1, 1))
        out.append(max(t, out[-1] if out else 1))
    return out


def _find(words: list[str], phrase: list[str], used: set[int]) -> int:
    n = len(phrase)
    for i in range(len(words) - n + 1):
        if words[i:i + n] == phrase and not used & set(range(i, i + n)):
            return i
    return -1


def delexicalize(text: str, names: Sequence[tuple[str, str] | None], slots: Sequence[int],
                 place_words: Sequence[str] = (), place_nouns: Sequence[str] = (),
                 regions: Sequence[str] = ()) -> tuple[str, list[int]]:
    """``text`` with the names of the objects it refers to replaced by pointer words, and their slots.

    ``names[r]``: (texture words, shape words) of the sub-goal's object of role r (0 moved, 1 base) as
    the tower's tags name them ("" for a part the tower has no class for; None: no such object);
    ``slots[r]``: that object's slot index. Full names are replaced first ("blue swirl L-shaped
    block" -> "[TEX] [SHP]"), then a lone texture ("the small red disk" -> "the small [TEX] disk").
    With ``place_words`` (ordered as they run along the image's columns, e.g. left, middle, right) a place
    word followed by one of ``place_nouns`` ("the left peg") becomes the place pointer ``[POS]`` on the
    moved object's slot: the word is read from where that object went, relative to the span of the video's
    moves, not generated. With ``regions`` (the table regions' names) "the <region> of the table" becomes
    "the [REG] of the table" on the moved object's slot: the region is read from where that object is in the
    image (:func:`~pipelines.models.captioner.region_index`). Returns (text, the slot of every pointer word in
    order).

    >>> delexicalize("put the red swirl letter A into the blue bowl", [("red swirl", "letter A"), ("blue", "bowl")],
    ...              [2, 3])
    ('put the [TEX] [SHP] into the [TEX] [SHP]', [2, 2, 3, 3])
    >>> delexicalize("move the small red disk to the left peg", [("red", ""), None], [4, 5])
    ('move the small [TEX] disk to the left peg', [4])
    >>> delexicalize("move the small red disk to the left peg", [("red", ""), None], [4, 5], ["left", "right"],
    ...              ["peg"])
    ('move the small [TEX] disk to the [POS] peg', [4, 4])
    >>> delexicalize("move the red block to the top left of the table", [("red", "block"), None], [2, 3],
    ...              regions=["top left", "left"])
    ('move the [TEX] [SHP] to the [REG] of the table', [2, 2, 2])
    """
    words = text.split()
    used: set[int] = set()
    marks: dict[int, tuple[int, str]] = {}   # word position -> (span length, pointer word) at its start
    slot_at: dict[int, int] = {}
    done = set()
    for r, nm in enumerate(names):          # full names first
        if nm is None or not nm[0] or not nm[1]:
            continue
        tw, sw = nm[0].split(), nm[1].split()
        i = _find(words, tw + sw, used)
        if i >= 0:
            marks[i], slot_at[i] = (len(tw), POINTER_TEX), slots[r]
            marks[i + len(tw)], slot_at[i + len(tw)] = (len(sw), POINTER_SHP), slots[r]
            used |= set(range(i, i + len(tw) + len(sw)))
            done.add(r)
    for r, nm in enumerate(names):          # then a lone texture (a shape the tower does not know)
        if nm is None or r in done or not nm[0]:
            continue
        tw = nm[0].split()
        i = _find(words, tw, used)
        if i >= 0:
            marks[i], slot_at[i] = (len(tw), POINTER_TEX), slots[r]
            used |= set(range(i, i + len(tw)))
    found = place_word(text, place_words, place_nouns) if place_words else None
    if found is not None and found[0] not in used:   # where the moved object went
        marks[found[0]], slot_at[found[0]] = (1, POINTER_POS), slots[0]
    region = region_phrase(text, regions) if regions and names and names[0] is not None else None
    if region is not None and not used & set(range(region[0], region[0] + region[1])):   # the table region it is in
        marks[region[0]], slot_at[region[0]] = (region[1], POINTER_REG), slots[0]
    out, ptr, i = [], [], 0
    while i < len(words):
        if i in marks:
            n, w = marks[i]
            out.append(w)
            ptr.append(slot_at[i])
            i += n
        else:
            out.append(words[i])
            i += 1
    return " ".join(out), ptr


def tower_names(vision_dir: str | Path, tags: dict[str, list[str]]) -> dict[str, dict[str, str]]:
    """{"texture": {sidecar texture name: tag words}, "shape": {...}}: the words the tower's tags give each
    class it knows (``tags``: :func:`object_tags`); a sidecar name the tower lacks is absent."""
    p = Path(vision_dir) / "config.json"
    classes = json.loads(p.read_text()).get("classes", {}) if p.exists() else {}
    return {h: {n: tags[h][i] for i, n in enumerate(classes.get(h, [])) if i > 0 and h in tags}
            for h in ("texture", "shape")}


def subgoal_names(ep: DemoEpisode, sub: dict[str, Any], known: dict[str, dict[str, str]]
                  ) -> list[tuple[str, str] | None]:
    """(texture words, shape words) of a sub-goal's moved object and base (its ``objects`` [0], [1]) by the
    labels, in the tower's words (``known``: :func:`tower_names`; "" for a class the tower lacks)."""
    by_desc: dict[str, dict[str, Any]] = {}
    for o in ep.objects:
        by_desc.setdefault(str(o.get("description")), o)
    out: list[tuple[str, str] | None] = []
    for r in range(2):
        descs = sub.get("objects") or []
        o = by_desc.get(str(descs[r])) if r < len(descs) else None
        out.append(None if o is None else (known["texture"].get(str(o.get("texture")), ""),
                                           known["shape"].get(str(o.get("shape")), "")))
    return out


def slot_caption_targets(ep: DemoEpisode, subgoals: Sequence[int], frames: Sequence[int],
                         known: dict[str, dict[str, str]], place_words: Sequence[str] = (),
                         place_nouns: Sequence[str] = (), regions: Sequence[str] = ()
                         ) -> tuple[list[str], list[int]]:
    """Delexicalised sub-instructions of ``subgoals`` of ``ep`` read from ``frames`` (the selected key
    frames) and the slot of each pointer word (slot 2 t + role of key-frame transition t); place words
    and table regions as :func:`delexicalize` makes them pointers.

    A name the sentence gives beyond its moved object and base points at the moved slot of the latest
    earlier transition that moved that object ("put the brown block on the red and cyan blocks": red and
    cyan were put down before, each alone in its own moved slot), so it is copied as well, not guessed."""
    subs = [ep.sub_instructions[i] for i in subgoals]
    ts = subgoal_transitions(frames, [int(s["end"]) - 1 for s in subs])
    names = [subgoal_names(ep, s, known) for s in subs]
    texts, ptrs = [], []
    for i, (s, t) in enumerate(zip(subs, ts, strict=True)):
        earlier = [(names[j][0], 2 * ts[j]) for j in range(i - 1, -1, -1) if names[j][0] is not None and ts[j] != t]
        text, p = delexicalize(s["text"], [*names[i], *(n for n, _ in earlier)],
                               [2 * t, 2 * t + 1, *(slot for _, slot in earlier)], place_words, place_nouns,
                               regions)
        texts.append(text)
        ptrs += p
    return texts, ptrs


def oracle_slot_names(ep: DemoEpisode, frames: Sequence[int], known: dict[str, dict[str, str]],
                      place_words: Sequence[str] = (), place_nouns: Sequence[str] = (), regions: Sequence[str] = ()
                      ) -> list[tuple[str, str, str, str]]:
    """Slot -> (texture words, shape words, place word, table region) from the labels (what perfect tags on
    the right object would say): slot 2 t + r names the role-r object of the last sub-goal that key-frame
    transition t shows; the moved slot's place word and region are the ones its sub-goal names
    (:func:`place_word`, :func:`region_phrase`; "" if none)."""
    subs = ep.sub_instructions
    ts = subgoal_transitions(frames, [int(s["end"]) - 1 for s in subs])
    out = [("", "", "", "")] * (2 * len(frames))
    for s, t in zip(subs, ts, strict=True):
        found = place_word(s["text"], place_words, place_nouns) if place_words else None
        region = region_phrase(s["text"], regions) if regions else None
        for r, nm in enumerate(subgoal_names(ep, s, known)):
            if nm is not None:
                out[2 * t + r] = (*nm, found[1] if found is not None and r == 0 else "",
                                  region[2] if region is not None and r == 0 else "")
    return out


# ------------------------------------------------------------------------------ turns read from the pixels
# How far an object turned in place between two top-camera frames, from the pixels alone.
#
# The captioner writes "rotate the dark red L-shaped block 90 degrees" for the rotate and twist tasks,
# and an angle is the one thing in those sentences its decoder cannot copy from the tower's tags: it
# wrote the angle itself and got none of the 10 held-out rotations right (README, "Models"). This
# module is the measurement a copy pointer for the angle (like ``[REG]`` for the table region) would
# read: the object's silhouette in the frame before (``before``) turned by each candidate angle and
# laid over its silhouette after (``after``), the best overlap wins.
#
# 1. What moved: the largest blob of pixels that changed by more than ``change_threshold`` (sum over
#    R, G, B; an opening drops the codec's speckle).
# 2. The object: the pixels around that blob that differ from the table (the frame's median colour)
#    by more than ``object_threshold``, the connected component nearest the blob's centre, in a
#    window of ``2 * half`` pixels in each frame.
# 3. The angle: each silhouette centred on its own centroid (so a small slide does not matter); the
#    ``candidates`` angle whose rotation of the before-silhouette has the highest IoU with the
#    after-silhouette. Angles are counter-clockwise as the top camera shows them, the convention of
#    the sub-instructions (:mod:`pipelines.datasets.subgoals`: "... 30 degrees clockwise" when negative).
#
# A shape with a symmetry (a square block) gives tied angles; the rotate task only turns asymmetric
# shapes. :func:`snap_angle` rounds an estimate to the angles a vocabulary knows (those the training
# sub-instructions say). Measured on the demos (``python -m pipelines.bench rotation``,
# ``reports/bench/rotation.json``).
#


#: every 5 degrees, as the sub-instructions round them, one full turn (-175 .. 180)
DEFAULT_CANDIDATES: tuple[int, ...] = tuple(range(-175, 181, 5))


@dataclass(frozen=True)
class RotationEstimate:
    """An in-place turn seen from the top camera."""

    degrees: int                   # counter-clockwise in the image, one of the candidates
    iou: float                     # overlap of the turned before-silhouette with the after one (0..1)
    centre: tuple[float, float]    # (row, col) of the changed blob, pixels
    changed_pixels: int            # size of that blob


def _check_frames(before: np.ndarray, after: np.ndarray, caller: str) -> tuple[np.ndarray, np.ndarray]:
    a, z = np.asarray(before), np.asarray(after)
    if a.shape != z.shape or a.ndim != 3 or a.shape[-1] != 3:
        raise ValueError(f"{caller} needs two (H, W, 3) frames of one size, got {a.shape} and {z.shape}")
    return a.astype(np.float32), z.astype(np.float32)


def _component_near(mask: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """The connected component of ``mask`` nearest ``centre`` (ties: the larger)."""
    from scipy import ndimage

    lab, n = ndimage.label(ndimage.binary_dilation(mask))   # thin strokes the codec broke stay one object
    lab = lab * mask
    if n == 0:
        return mask
    idx = range(1, n + 1)
    sizes = np.asarray(ndimage.sum(mask, lab, idx))
    cents = np.asarray(ndimage.center_of_mass(mask, lab, idx), dtype=float).reshape(n, 2)
    cents[sizes == 0] = 1e6  # a label whose pixels were all dilation
    dist = np.hypot(*(cents - centre).T)
    return lab == 1 + int(np.argmin(dist - 0.02 * sizes))


def estimate_rotation(before: np.ndarray, after: np.ndarray, candidates: Sequence[int] = DEFAULT_CANDIDATES,
                      half: int = 16, change_threshold: float = 40.0, object_threshold: float = 60.0,
                      min_pixels: int = 5) -> RotationEstimate | None:
    """The angle (degrees, counter-clockwise in the image) the object that changed between ``before`` and
    ``after`` (two (H, W, 3) uint8 frames of one camera) turned by, or None when nothing changed or no
    object silhouette of ``min_pixels`` pixels is found (the steps: the comment above).

    >>> import numpy as np
    >>> before = np.full((64, 64, 3), 200, np.uint8); before[20:44, 28:34] = (150, 20, 20)  # a bar ...
    >>> before[38:44, 28:44] = (150, 20, 20)                                                # ... with a foot: an L
    >>> after = np.rot90(before).copy()                                                     # turned 90 degrees ccw
    >>> est = estimate_rotation(before, after)
    >>> est.degrees, est.iou > 0.7  # the interpolation of sub-pixel shifts and turns keeps it below 1
    (90, True)
    >>> snap_angle(85, [30, 60, 90, 120, 150]), snap_angle(-170, [30, 60, 90, 120, 150, -90]), snap_angle(7, [])
    (90, 150, 7)
    """
    from scipy import ndimage

    if not candidates:
        raise ValueError("estimate_rotation needs at least one candidate angle")
    if half < 4:
        raise ValueError(f"estimate_rotation: half (the window's half size in pixels) must be >= 4, got {half}")
    a, z = _check_frames(before, after, "estimate_rotation")
    changed = ndimage.binary_opening(np.abs(a - z).sum(-1) > change_threshold)
    blobs, n = ndimage.label(ndimage.binary_dilation(changed, iterations=2))
    if n == 0:
        return None
    sizes = np.asarray(ndimage.sum(changed, blobs, range(1, n + 1)))
    big = 1 + int(np.argmax(sizes))
    cy, cx = (float(v) for v in ndimage.center_of_mass(blobs == big))
    table = np.median(a.reshape(-1, 3), axis=0)
    r0, c0 = int(round(cy)), int(round(cx))

    def window(img: np.ndarray) -> np.ndarray:   # 2 half x 2 half around the blob, the frame's edge repeated
        p = np.pad(img, ((half, half), (half, half)) + ((0, 0),) * (img.ndim - 2), mode="edge")
        return p[r0:r0 + 2 * half, c0:c0 + 2 * half]

    mid = np.array([half, half], dtype=float)
    sil = []
    for img in (a, z):
        m = _component_near(window(np.abs(img - table).sum(-1) > object_threshold), mid)
        if m.sum() < min_pixels:
            return None
        shift = mid - np.asarray(ndimage.center_of_mass(m))
        sil.append(ndimage.shift(m.astype(np.float32), shift, order=1))
    sa, sz = sil
    best, best_iou = int(candidates[0]), -1.0
    for deg in candidates:
        r = ndimage.rotate(sa, float(deg), reshape=False, order=1)
        iou = float(np.minimum(r, sz).sum() / (np.maximum(r, sz).sum() + 1e-6))
        if iou > best_iou + 1e-9:
            best, best_iou = int(deg), iou
    return RotationEstimate(best, round(best_iou, 4), (round(cy, 2), round(cx, 2)), int(sizes[big - 1]))


def angle_distance(a: float, b: float) -> float:
    """Smallest difference between two angles in degrees (0..180).

    >>> angle_distance(170, -170), angle_distance(30, 90)
    (20.0, 60.0)
    """
    d = abs(float(a) - float(b)) % 360.0
    return min(d, 360.0 - d)


def snap_angle(degrees: int, allowed: Sequence[int]) -> int:
    """The angle of ``allowed`` nearest ``degrees`` on the circle (``degrees`` itself when ``allowed`` is empty;
    ties: the first of ``allowed``)."""
    if not allowed:
        return int(degrees)
    return int(min(allowed, key=lambda v: angle_distance(degrees, v)))


# ------------------------------------------------------------------------------ colours read from the pixels
# Which plain colour the object that moved between two top-camera frames has, and the colour of what it now
# rests on, from the pixels alone. The renderer paints a plain texture flat: the frames show the catalogue's
# RGB (measured on the ravens demos: every pick-and-place object within 3 of it per channel, median), so a
# pixel is named by the nearest colour of a ``palette`` (name -> RGB) within ``tolerance`` (sum over R, G, B).
#
# Of the pixels that changed (by more than ``change_threshold``):
# - the moved object's colour shows in both frames: before, where it stood; after, where it went. Score: the
#   fewer of its changed pixels in the two frames, less ``ring_weight`` times its pixels in the unchanged ring
#   around the change (a background the object uncovered - the peg stand under the bottom disk - continues
#   outside the change; the object does not; half weight, as the rest of a pile of blocks of the object's colour
#   lies beside the ones pushed). The table itself is in no palette of plain colours.
# - its base's colour shows before, where the object went (the bowl it now covers), and after in that ring
#   (the bowl's rim stays in view): score, the fewer of those two counts.
# A name needs ``min_pixels`` pixels of score; else None (a rotation of a patterned object, a push of a rope
# the size of a few pixels).


@dataclass(frozen=True)
class SlotColours:
    """Plain colours read from two frames: of the object that moved and of what it now rests on (None: no
    colour of the palette found), with the pixel scores behind them."""

    moved: str | None
    base: str | None
    moved_pixels: int
    base_pixels: int


def slot_colours(before: np.ndarray, after: np.ndarray, palette: dict[str, Sequence[int]],
                 tolerance: float = 60.0, change_threshold: float = 40.0, min_pixels: int = 5,
                 ring: int = 3, ring_weight: float = 0.5) -> SlotColours | None:
    """The palette colours of the object that changed between ``before`` and ``after`` (two (H, W, 3) uint8
    frames of one camera) and of its base (see the comment above); None when no pixel changed or the palette
    is empty.

    >>> import numpy as np
    >>> table = np.full((40, 60, 3), (198, 184, 159), np.uint8)
    >>> before, after = table.copy(), table.copy()
    >>> before[10:20, 30:50] = after[10:20, 30:50] = (240, 210, 40)       # a yellow bowl ...
    >>> before[10:16, 5:11] = (220, 40, 40); after[12:18, 37:43] = (220, 40, 40)  # ... a red block put into it
    >>> c = slot_colours(before, after, {"red": (220, 40, 40), "yellow": (240, 210, 40), "blue": (40, 80, 220)})
    >>> c.moved, c.base
    ('red', 'yellow')
    """
    from scipy import ndimage

    if not palette:
        return None
    a, z = _check_frames(before, after, "slot_colours")
    changed = ndimage.binary_opening(np.abs(a - z).sum(-1) > change_threshold)
    if not changed.any():
        return None
    around = ndimage.binary_dilation(changed, iterations=ring) & ~ndimage.binary_dilation(changed)
    names = list(palette)
    ref = np.asarray([palette[n] for n in names], dtype=np.float32)            # (P, 3)

    def labels(img: np.ndarray) -> np.ndarray:     # palette index of every pixel, -1 where none is near
        d = np.abs(img[..., None, :] - ref).sum(-1)                           # (H, W, P)
        lab = d.argmin(-1)
        return np.where(d.min(-1) < tolerance, lab, -1)

    la, lz = labels(a), labels(z)
    p = len(names)

    def count(lab: np.ndarray, mask: np.ndarray) -> np.ndarray:
        return np.bincount(lab[mask & (lab >= 0)], minlength=p).astype(np.int64)

    in_a, in_z = count(la, changed), count(lz, changed)
    ring_a, ring_z = count(la, around), count(lz, around)
    moved_score = np.minimum(in_a, in_z) - ring_weight * np.maximum(ring_a, ring_z)
    m = int(np.argmax(moved_score))
    moved = names[m] if moved_score[m] >= min_pixels else None
    base_score = np.minimum(in_a, ring_z)
    if moved is not None:
        base_score[m] = -1
    b = int(np.argmax(base_score))
    base = names[b] if base_score[b] >= min_pixels else None
    return SlotColours(moved, base, int(max(moved_score[m], 0)), int(max(base_score[b], 0)))
