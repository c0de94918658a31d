"""Rendered tabletop scenes with ground truth: sampling, rendering, the on-disk format, reading.

A scene is 3-6 objects (dragged shapes and bases) drawn from one level's pools, placed without
overlap, settled by physics, and rendered from the top and front cameras (RGB + segmentation).
The ``scenes`` stage writes them under ``data/scenes/``; ``refexp`` and the vision-pretraining
stage read them with :class:`SceneStore`.

On disk (``FORMAT``)::

    data/scenes/
      meta.json                    format, world config, camera models, catalogue, splits -> shards
      README.md                    what is here and how to read it
      <split>/<split>-00000.parquet   one row per scene (columns below), ``shard_size`` rows each

Columns: ``scene_id``, ``split``, ``level``, ``distribution`` ("id" / "ood"), ``seed``,
``n_objects``, ``image_height``, ``image_width``, ``top_rgb`` / ``front_rgb`` (PNG bytes, RGB),
``top_seg`` / ``front_seg`` (PNG bytes, 8-bit grey: 0 = table / background, k + 1 = object k),
``objects`` (list of structs: ``index``, ``name``, ``shape``, ``shape_display``, ``shape_kind``,
``texture``, ``texture_display``, ``base_colour``, ``family``, ``scale``, ``pose`` [x, y, z, yaw]
(metres, radians, table frame), ``box_top`` / ``box_front`` [x1, y1, x2, y2] (amodal pixel boxes
from ``World.boxes``; NaN when outside the image), ``pixels_top`` / ``pixels_front`` (visible
pixels in the segmentation)).

Why parquet with PNG bytes: ``refexp`` reuses the top PNG as the Hugging Face ``Image`` feature
without decoding or re-encoding it, a reader picks only the columns it needs, and PNG keeps the
segmentation exact (8 KB per scene for all four images at 128 x 256).

Example:
    >>> import tempfile
    >>> from pipelines.sim.world import WorldConfig
    >>> from pipelines.tasks import load_suite
    >>> objs = SceneSampler().sample(load_suite("vima").level("L1"), seed=3, config=WorldConfig())
    >>> 3 <= len(objs) <= 6
    True
    >>> rec = render_scene(objs, WorldConfig())
    >>> seg = decode_segmentation(rec["top_seg"]); seg.shape, int(seg.min())
    ((128, 256), -1)
    >>> all(o["pixels_top"] > 0 for o in rec["objects"])
    True
"""

from __future__ import annotations

import io
import json
import math
import os
import shutil
import zlib
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from PIL import Image

from pipelines.sim import textures as tex
from pipelines.sim.shapes import get_shape
from pipelines.sim.world import ObjectInstance, World, WorldConfig
from pipelines.tasks.base import Level, PlacementError, footprint_radius, sample_positions

FORMAT = "pipelines.scenes/1"
# "pretrain": scenes for the vision tower alone (refexp leaves them out): with ``mix_pools`` their
# objects take textures from every pool of the level whatever their role, so the tower cannot learn
# "dragged shapes wear pool A" (the shortcut that cost it L2's swapped pools, issue 9)
SPLITS = ("train", "pretrain", "val", "test")
CAMERAS = ("top", "front")

_BOX = pa.list_(pa.float32(), 4)
OBJECT_TYPE = pa.struct([
    ("index", pa.int32()), ("name", pa.string()), ("shape", pa.string()), ("shape_display", pa.string()),
    ("shape_kind", pa.string()), ("texture", pa.string()), ("texture_display", pa.string()),
    ("base_colour", pa.string()), ("family", pa.string()), ("scale", pa.float32()),
    ("pose", pa.list_(pa.float32(), 4)), ("box_top", _BOX), ("box_front", _BOX),
    ("pixels_top", pa.int32()), ("pixels_front", pa.int32()),
])
SCHEMA = pa.schema([
    ("scene_id", pa.string()), ("split", pa.string()), ("level", pa.string()), ("distribution", pa.string()),
    ("seed", pa.int64()), ("n_objects", pa.int32()), ("image_height", pa.int32()), ("image_width", pa.int32()),
    ("top_rgb", pa.binary()), ("front_rgb", pa.binary()), ("top_seg", pa.binary()), ("front_seg", pa.binary()),
    ("objects", pa.list_(OBJECT_TYPE)),
], metadata={"format": FORMAT})


# ------------------------------------------------------------------------------ sampling
def _stable(text: str) -> int:
    return zlib.crc32(text.encode())


@dataclass(frozen=True)
class SceneSampler:
    """How a scene's objects are drawn from a level's pools (one knob per field).

    Repeats are drawn on purpose: one-to-many and "in the middle of the blue blocks" references
    need scenes where several objects share a shape or a colour.
    """

    n_objects: tuple[int, int] = (3, 6)  # objects per scene, inclusive range
    max_bases: int = 2                   # at most this many base objects (bowl, frame ...)
    p_same_shape: float = 0.3            # chance an object repeats the shape of an earlier one of its role
    p_same_colour: float = 0.3           # chance it repeats the base colour of an earlier object
    scale_range: tuple[float, float] = (0.9, 1.1)  # size scale of dragged objects
    gap: float = 0.02                    # metres between footprint circles

    def __post_init__(self) -> None:
        lo, hi = self.n_objects
        if not 1 <= lo <= hi <= 12:
            raise ValueError(f"n_objects must be (low, high) with 1 <= low <= high <= 12, got {self.n_objects}")
        if self.max_bases < 0:
            raise ValueError(f"max_bases must be >= 0, got {self.max_bases}")
        for k in ("p_same_shape", "p_same_colour"):
            if not 0.0 <= getattr(self, k) <= 1.0:
                raise ValueError(f"{k} must be in [0, 1], got {getattr(self, k)}")
        if not 0.3 <= self.scale_range[0] <= self.scale_range[1] <= 3.0:
            raise ValueError(f"scale_range must be (low, high) inside [0.3, 3], got {self.scale_range}")

    def sample(self, level: Level, seed: int, config: WorldConfig, mix_pools: bool = False,
               nest: float = 0.0) -> list[ObjectInstance]:
        """The objects (with poses) of scene ``seed`` at ``level``: same inputs, same objects.
        ``mix_pools``: every object draws its texture from all of the level's texture pools (dragged and
        base), independently of its role. ``nest``: the chance that a dragged object is dropped into or
        onto another object (:func:`nest_objects`) instead of lying apart on the table."""
        if not 0.0 <= nest <= 1.0:
            raise ValueError(f"nest must be in [0, 1], got {nest}")
        ss = np.random.SeedSequence([int(seed), _stable(level.name), _stable("scenes")])
        for attempt in range(50):
            rng = np.random.default_rng(ss.spawn(attempt + 1)[-1])
            objs = self._draw(rng, level, mix_pools)
            try:
                xy = sample_positions(rng, [footprint_radius(o.shape, o.scale) for o in objs], config,
                                      gap=self.gap, margin=0.01)
            except PlacementError:
                continue
            for o, (x, y) in zip(objs, xy, strict=True):
                o.x, o.y, o.yaw = float(x), float(y), float(rng.uniform(-math.pi, math.pi))
            if nest > 0:  # its own generator: scenes without nesting stay byte for byte what they were
                nest_objects(objs, nest, np.random.default_rng([int(seed), _stable(level.name), _stable("nest")]))
            order = rng.permutation(len(objs))
            objs = [objs[int(i)] for i in order]
            for k, o in enumerate(objs):
                o.name = f"obj_{k}"
            return objs
        raise PlacementError(f"level {level.name} seed {seed}: no placement without overlap in 50 attempts")

    def _draw(self, rng: np.random.Generator, level: Level, mix_pools: bool = False) -> list[ObjectInstance]:
        lo, hi = self.n_objects
        n = int(rng.integers(lo, hi + 1))
        n_base = int(rng.integers(0, min(self.max_bases, n - 1) + 1)) if level.base_shapes else 0
        roles = ["base"] * n_base + ["dragged"] * (n - n_base)
        out: list[ObjectInstance] = []
        for role in roles:
            shapes = level.base_shapes if role == "base" else level.dragged_shapes
            textures = level.base_textures if role == "base" else level.dragged_textures
            if mix_pools:
                textures = list(dict.fromkeys([*level.dragged_textures, *level.base_textures]))
            same_role = [o for o in out if o.meta["role"] == role]
            if same_role and rng.random() < self.p_same_shape:
                shape = same_role[int(rng.integers(len(same_role)))].shape
            else:
                shape = shapes[int(rng.integers(len(shapes)))]
            texture = textures[int(rng.integers(len(textures)))]
            if out and rng.random() < self.p_same_colour:
                colour = tex.get_texture(out[int(rng.integers(len(out)))].texture).base_colour
                pool = [t for t in textures if tex.get_texture(t).base_colour == colour]
                if pool:
                    texture = pool[int(rng.integers(len(pool)))]
            scale = float(rng.uniform(*self.scale_range)) if role == "dragged" else 1.0
            out.append(ObjectInstance(shape, texture, scale=scale, meta={"role": role}))
        return out


#: dragged shapes another object may be stacked on (their tops are flat)
STACKABLE = ("block", "shorter_block")


def nest_objects(objs: list[ObjectInstance], p: float, rng: np.random.Generator) -> list[tuple[int, int]]:
    """Drop some dragged objects into or onto others, in place; returns the (object, support) pairs.

    Every dragged object, with chance ``p``, moves over a free support: a base (bowl, container,
    frame, pan, square, pallet) or a block, at most one object each, never one that rests on another
    itself. It spawns at the support's height, a little off its centre, and the scene's settling lets
    it fall in. This is what an episode looks like after "put X into Y" or "stack X on Y", which
    scenes of objects lying apart never show the vision tower (issue 9: the tower missed objects
    resting in containers, so ``pick_in_order_then_restore`` failed).

    Example:
        >>> objs = [ObjectInstance("bowl", "red", x=0.5, meta={"role": "base"}),
        ...         ObjectInstance("heart", "blue", x=0.6, y=0.2, meta={"role": "dragged"})]
        >>> nest_objects(objs, 1.0, np.random.default_rng(0)), round(objs[1].z, 3)
        ([(1, 0)], 0.045)
    """
    used: set[int] = set()
    pairs: list[tuple[int, int]] = []
    for i, o in enumerate(objs):
        if o.meta.get("role") != "dragged" or i in used or rng.random() >= p:
            continue
        free = [j for j, s in enumerate(objs) if j != i and j not in used
                and (s.meta.get("role") == "base" or s.shape in STACKABLE)]
        if not free:
            continue
        j = free[int(rng.integers(len(free)))]
        s = objs[j]
        room = max(0.0, (min(get_shape(s.shape).extent[:2]) * s.scale
                         - max(get_shape(o.shape).extent[:2]) * o.scale) / 2) * 0.5
        dx, dy = rng.uniform(-room, room, size=2) if room > 0 else (0.0, 0.0)
        o.x, o.y = s.x + float(dx), s.y + float(dy)
        o.z = s.z + get_shape(s.shape).extent[2] * s.scale
        used.update((i, j))
        pairs.append((i, j))
    return pairs


# ------------------------------------------------------------------------------ rendering
def encode_png(img: np.ndarray) -> bytes:
    """PNG bytes of an (H, W, 3) RGB or (H, W) grey uint8 image."""
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="PNG", compress_level=6)
    return buf.getvalue()


def decode_rgb(png: bytes) -> np.ndarray:
    """(H, W, 3) uint8 RGB image from PNG bytes."""
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


def decode_segmentation(png: bytes) -> np.ndarray:
    """(H, W) int16 object index per pixel from a stored segmentation PNG (-1 = background)."""
    return np.asarray(Image.open(io.BytesIO(png)), dtype=np.int16) - 1


def _box(b: np.ndarray) -> list[float]:
    return [float(v) for v in b]


def render_scene(objects: list[ObjectInstance], config: WorldConfig, settle: bool = True) -> dict[str, Any]:
    """Build a World of ``objects``, settle it, render both cameras and collect ground truth.

    Returns the row fields ``n_objects``, ``image_height``, ``image_width``, the four PNGs and
    ``objects`` (see the module docstring); the world is closed before returning.
    """
    if len(objects) > 254:
        raise ValueError(f"at most 254 objects fit an 8-bit segmentation, got {len(objects)}")
    w = World(objects, config)
    try:
        if settle:
            w.settle()
        out: dict[str, Any] = {"n_objects": len(objects), "image_height": config.image_height,
                               "image_width": config.image_width}
        boxes, pixels = {}, {}
        for cam in CAMERAS:
            seg = w.segmentation(cam)
            out[f"{cam}_rgb"] = encode_png(w.render(cam))
            out[f"{cam}_seg"] = encode_png((seg + 1).astype(np.uint8))
            boxes[cam] = w.boxes(cam)
            pixels[cam] = np.bincount(seg[seg >= 0].ravel(), minlength=len(objects))
        poses = w.poses()
    finally:
        w.close()
    rows = []
    for i, o in enumerate(objects):
        s, t = get_shape(o.shape), tex.get_texture(o.texture)
        rows.append({"index": i, "name": o.name, "shape": o.shape, "shape_display": s.display,
                     "shape_kind": s.kind, "texture": o.texture, "texture_display": t.display,
                     "base_colour": t.base_colour, "family": t.family, "scale": float(o.scale),
                     "pose": _box(poses[i]), "box_top": _box(boxes["top"][i]),
                     "box_front": _box(boxes["front"][i]), "pixels_top": int(pixels["top"][i]),
                     "pixels_front": int(pixels["front"][i])})
    out["objects"] = rows
    return out


def camera_models(config: WorldConfig) -> dict[str, dict[str, Any]]:
    """JSON-ready pinhole models of both cameras (the same for every scene of a config)."""
    w = World([], config)
    try:
        out = {}
        for cam in CAMERAS:
            m = w.camera(cam)
            out[cam] = {"position": [float(v) for v in m.position],
                        "rotation": [[float(v) for v in row] for row in m.rotation],
                        "fovy_deg": float(m.fovy_deg), "width": int(m.width), "height": int(m.height)}
        return out
    finally:
        w.close()


# ------------------------------------------------------------------------------ writing
def write_shard(rows: Sequence[dict[str, Any]], path: Path) -> int:
    """Write scene rows as one parquet file; returns its size in bytes."""
    table = pa.Table.from_pylist(list(rows), schema=SCHEMA)
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path, compression="zstd", row_group_size=256)
    return path.stat().st_size


def write_json(path: Path, obj: Any) -> None:
    """Write JSON beside ``path`` first, then move it into place (never half-written)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(json.dumps(obj, indent=1, sort_keys=False) + "\n")
    os.replace(tmp, path)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


@contextmanager
def staged_output(out_dir: Path) -> Iterator[Path]:
    """Write a stage's output folder aside, then move it into place of ``out_dir``.

    Yields an empty sibling folder ``.<name>.tmp<pid>``; when the block finishes it replaces
    ``out_dir`` (the old one is removed), and when it raises the folder is deleted. A killed
    process leaves only the hidden sibling, never a half-written ``out_dir``; leftovers of dead
    processes are removed the next time.
    """
    out_dir = Path(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    for stale in out_dir.parent.glob(f".{out_dir.name}.*"):
        suffix = stale.name.rsplit(".", 1)[-1]
        pid = suffix.removeprefix("tmp").removeprefix("old")
        if stale.is_dir() and pid.isdigit() and not _pid_alive(int(pid)):
            shutil.rmtree(stale, ignore_errors=True)
    tmp = out_dir.with_name(f".{out_dir.name}.tmp{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = out_dir.with_name(f".{out_dir.name}.old{os.getpid()}")
    if out_dir.exists():
        os.replace(out_dir, old)
    os.replace(tmp, out_dir)
    shutil.rmtree(old, ignore_errors=True)


# ------------------------------------------------------------------------------ reading
class SceneStore:
    """Read access to a scenes folder written by the ``scenes`` stage.

    Every problem names the file: a missing ``meta.json`` or shard, a shard that is not
    parquet, a shard whose schema or row count does not match ``meta.json``.

    Example (``root`` as written by ``python -m pipelines.scenes``)::

        store = SceneStore("data/scenes")
        for row in store.rows("train", columns=["scene_id", "top_rgb", "objects"]):
            rgb = decode_rgb(row["top_rgb"])
    """

    def __init__(self, root: str | Path):
        self.root = Path(root)
        meta_path = self.root / "meta.json"
        if not meta_path.exists():
            raise FileNotFoundError(f"{meta_path} does not exist: run the scenes stage first "
                                    f"(python -m pipelines.scenes)")
        try:
            self.meta = json.loads(meta_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"{meta_path} is corrupted ({exc}); rerun the scenes stage") from exc
        if self.meta.get("format") != FORMAT:
            raise ValueError(f"{meta_path}: format {self.meta.get('format')!r}, expected {FORMAT!r}")

    @property
    def splits(self) -> list[str]:
        """Split names present, in the stage's order."""
        return list(self.meta["splits"])

    def shards(self, split: str) -> list[tuple[Path, int]]:
        """(path, rows) of every shard of ``split``."""
        if split not in self.meta["splits"]:
            raise KeyError(f"{self.root / 'meta.json'} has no split {split!r}; splits: {self.splits}")
        return [(self.root / s["path"], int(s["rows"])) for s in self.meta["splits"][split]["shards"]]

    def read_shard(self, path: Path, rows: int | None = None, columns: Sequence[str] | None = None) -> pa.Table:
        """One shard as a pyarrow table, checked against the format (errors name the file)."""
        if not path.exists():
            raise FileNotFoundError(f"scenes shard {path} is missing (listed in {self.root / 'meta.json'})")
        try:
            table = pq.read_table(path, columns=list(columns) if columns else None)
        except (pa.ArrowException, OSError) as exc:
            raise ValueError(f"scenes shard {path} is corrupted or not parquet ({exc})") from exc
        want = SCHEMA if columns is None else pa.schema([SCHEMA.field(c) for c in columns])
        if not table.schema.remove_metadata().equals(want.remove_metadata()):
            raise ValueError(f"scenes shard {path} has schema {table.schema.names}, expected {want.names}")
        if rows is not None and table.num_rows != rows:
            raise ValueError(f"scenes shard {path} has {table.num_rows} rows, meta.json says {rows}")
        return table

    def table(self, split: str, columns: Sequence[str] | None = None) -> pa.Table:
        """All scenes of ``split`` as one pyarrow table."""
        return pa.concat_tables([self.read_shard(p, n, columns) for p, n in self.shards(split)])

    def rows(self, split: str, columns: Sequence[str] | None = None) -> Iterator[dict[str, Any]]:
        """Scenes of ``split`` one dict at a time (shard by shard)."""
        for p, n in self.shards(split):
            yield from self.read_shard(p, n, columns).to_pylist()

    def __len__(self) -> int:
        return sum(int(s["scenes"]) for s in self.meta["splits"].values())
