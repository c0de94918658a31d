"""The program API: the functions a policy program may call, bound to one episode.

``ProgramAPI(env, perceptor)`` wraps a reset :class:`~pipelines.tasks.env.TabletopEnv` (or a
gymnasium wrapper of one) and a :class:`~pipelines.perception.base.Perceptor`. Its public
functions (:data:`FUNCTIONS`, listed by :func:`api_docs` exactly as the planner's prompt
shows them) read the prompt and its assets, find objects through the perceptor, and act with
the env's two motion primitives. ``api.namespace()`` is what the sandbox gets; the robot
actions among them are :data:`ACTION_NAMES`.

What a program sees:

* objects are :class:`Obj` records (plain data: id, name, shape, texture, x, y, yaw, box,
  height, profile), snapshots taken when the function returned; compare them by ``.id`` and
  ask :func:`position` for where one is now. Positions are table metres, yaw in degrees
  (counter-clockwise seen from the top camera); image up = +x (north), image left = +y (west).
* objects come from the perceptor: ``locate(query)`` asks it for the query in the current top
  image; prompt placeholders are resolved by asking it what their images show (its
  ``describe``) and then finding that description on the table (never from hidden indices).
* what the simulator knows reaches a perceptor only when it declares ``reads_metadata`` (the
  ground truth). Any other perceptor gets an empty :class:`PerceptionContext` and the API
  fills in what it cannot say from the pixels: a grasp point on the object's non-table pixels
  (not its box centre, which is bare table inside a frame), a prompt scene's turn by fitting
  one footprint onto the other, ids that follow an object to where a program put it, and a height
  read off the footprint (:meth:`ProgramAPI._pixel_height`: its non-table pixels against the named
  shape's area at scale 1, objects being scaled uniformly; nan when the shape is not named). Its
  objects have yaw 0 and no chain, and ``select(shape=...)`` takes a shape's top-view twins along
  (:func:`~pipelines.perception.footprint.top_view_twins`: a block and a shorter block look alike from above).
* bad arguments, unknown placeholders and objects that cannot be found raise
  :class:`ProgramError` (the sandbox reports it as a runtime error).
* actions return True while the episode goes on. Once it has ended (success, failure or the
  horizon) they do nothing and return False, so a program that keeps going after success
  does no harm.

Example:
    >>> import gymnasium as gym, pipelines.tasks
    >>> from pipelines.perception import make_perceptor
    >>> env = gym.make("vima/visual_manipulation-v0", level="L1")
    >>> obs, info = env.reset(seed=0)
    >>> api = ProgramAPI(env, make_perceptor("ground_truth"), obs, info)
    >>> dragged, base = api.get_prompt_object("dragged"), api.get_prompt_object("base")
    >>> api.pick_place(dragged, base), api.last_info["outcome"]
    (False, 'success')
    >>> "def pick_place(obj, target, rotation_deg=0)" in api_docs()
    True
    >>> env.close()
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import numpy as np

from pipelines.perception.base import Detection, ObjectInfo, PerceptionContext, Perceptor
from pipelines.perception.classical import not_table
from pipelines.perception.footprint import footprint_area, top_view_twins
from pipelines.perception.ground_truth import normalise, parse_query
from pipelines.perception.tower_objects import box_iou
from pipelines.sim import textures as tex
from pipelines.sim.shapes import get_shape
from pipelines.sim.world import TETHER

__all__ = ["ACTION_NAMES", "FUNCTIONS", "Obj", "ProgramAPI", "ProgramError", "api_docs"]

SUCTION_RADIUS = 0.012  # effectors.py: the cup's disc
DIRECTIONS = {"north": (1.0, 0.0), "south": (-1.0, 0.0), "west": (0.0, 1.0), "east": (0.0, -1.0)}
DIRECTION_WORDS = {"up": "north", "down": "south", "left": "west", "right": "east", "top": "north",
                   "bottom": "south"}


class ProgramError(Exception):
    """A program asked for something impossible: unknown placeholder, object not found, bad argument."""


class Obj(NamedTuple):
    """One object as a program sees it (a snapshot; compare objects by ``id``).

    ``name`` is its description ("red swirl block"), ``shape`` / ``texture`` the prompt's
    words for them ("block", "red swirl"), ``x, y`` its centre on the table (m), ``yaw`` its
    heading in degrees, ``box`` its [x1, y1, x2, y2] box in the top image (pixels),
    ``height`` its height (m, nan when unknown) and ``profile`` "square", "round" or "".
    """

    id: int
    name: str
    shape: str
    texture: str
    x: float
    y: float
    yaw: float
    box: tuple[float, float, float, float]
    height: float
    profile: str


#: the functions a program may call, in the order the docs list them
FUNCTIONS = (
    "get_prompt", "get_image", "get_prompt_object", "get_prompt_scene", "prompt_object_info",
    "prompt_compare", "prompt_rotation", "locate", "all_objects", "select", "same_texture_as",
    "same_profile_as", "position", "yaw", "extent", "size", "local_point", "is_inside", "align_rotation", "chain",
    "brightness", "distance", "neighbour", "original_position", "free_spot", "pick_place", "rotate", "push",
    "restore",
)
#: the robot actions among them (counted and bounded by the sandbox)
ACTION_NAMES = ("pick_place", "rotate", "push", "restore")


def _wrap_deg(a: float) -> float:
    """Angle in degrees in (-180, 180]."""
    a = (a + 180.0) % 360.0 - 180.0
    return 180.0 if a == -180.0 else a


def _number(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ProgramError(f"{what} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ProgramError(f"{what} must be finite, got {v}")
    return v


def _same_word(a: str, b: str) -> bool:
    return normalise(a) == normalise(b)


def _named_shape(label: str):
    """The catalogue shape a label names, or None when it names none or several."""
    q = parse_query(label)
    return get_shape(q.shapes[0]) if len(q.shapes) == 1 else None


class _Seen(NamedTuple):
    """An object found in an image: its label and where the image shows it."""

    label: str
    index: int | None
    x: float
    y: float
    yaw: float  # degrees
    height: float
    box: tuple[float, float, float, float]


class ProgramAPI:
    """The program API of one episode (see the module docstring).

    Build it right after ``env.reset`` (pass the reset ``obs`` / ``info`` when you have them):
    :func:`original_position` and :func:`restore` refer to the objects as they were then.
    """

    def __init__(self, env: Any, perceptor: Perceptor, obs: dict | None = None, info: dict | None = None,
                 instruction: str | None = None):
        self.env = env
        #: what :func:`get_prompt` returns when set: the instruction this program serves, e.g. one
        #: sub-instruction of a long-horizon task (MultiReAct's actor); None = the episode's prompt
        self.instruction = instruction
        self.base = getattr(env, "unwrapped", env)
        if getattr(self.base, "episode", None) is None or getattr(self.base, "world", None) is None:
            raise ValueError("ProgramAPI needs an env that has been reset")
        self.perceptor = perceptor
        #: only a perceptor that declares ``reads_metadata`` (the ground truth) is shown the simulator's
        #: per-object metadata and segmentation; every other one gets an empty context, pixels only
        self._reads_metadata = bool(getattr(perceptor, "reads_metadata", False))
        self._obs = obs if obs is not None else self._observe()
        self.last_info: dict[str, Any] = dict(info or {})
        self._assets: dict[str, dict] | None = (info or {}).get("prompt_assets")
        self._done = False
        self._version = 0  # bumped by every action: invalidates the scene cache
        self._scene: tuple[int, PerceptionContext] | None = None
        self._located: tuple[int, dict[str, list[Obj]]] = (-1, {})  # _locate's memo for one version
        self._tracks: dict[int, tuple[str, tuple[float, ...]]] = {}  # id -> label, box (no-index perceptors)
        self._start = {o.id: o for o in self.all_objects()}

    # ------------------------------------------------------------------ sandbox wiring
    def namespace(self) -> dict[str, Callable]:
        """name -> bound function, for :func:`pipelines.planning.sandbox.run_program`."""
        return {name: getattr(self, name) for name in FUNCTIONS}

    @property
    def done(self) -> bool:
        """Whether the episode has ended."""
        return self._done

    # ------------------------------------------------------------------ observation plumbing
    def _observe(self) -> dict[str, Any]:
        w = self.base.world
        return {"rgb_top": w.render("top"), "seg_top": w.segmentation("top").astype(np.int32),
                "end_effector": 0 if self.base.episode.end_effector == "suction" else 1}

    @property
    def _camera(self):
        return self.base.world.camera("top")

    def _scene_context(self) -> PerceptionContext:
        """The current top image's context: segmentation + per-object metadata (cached per step)."""
        if self._scene is not None and self._scene[0] == self._version:
            return self._scene[1]
        w = self.base.world
        boxes = w.boxes("top")
        objects = []
        for m in self.base.object_metadata():
            i = int(m["index"])
            b = boxes[i]
            if not np.all(np.isfinite(b)):
                continue  # not in the image (prompt-only objects are parked out of view)
            aabb = w.world_aabb(i)
            objects.append(ObjectInfo(i, m["shape"], m["texture"], m["description"], tuple(map(float, b)),
                                      tuple(map(float, m["pose"])), tuple(map(float, aabb.ravel()))))
        seg = self._obs.get("seg_top")
        if seg is None:  # an env that renders no segmentation (evaluate's default): the API renders its own,
            seg = w.segmentation("top").astype(np.int32)  # which grasping and brightness need
            self._obs = {**self._obs, "seg_top": seg}
        ctx = PerceptionContext("top", np.asarray(seg), tuple(objects))
        self._scene = (self._version, ctx)
        return ctx

    def _prompt_assets(self) -> dict[str, dict]:
        if self._assets is None:
            self._assets = self.base.prompt_assets()
        return self._assets

    def _asset(self, placeholder: Any) -> tuple[dict, Any]:
        if not isinstance(placeholder, str):
            raise ProgramError(f"a placeholder is a name like 'dragged', got {placeholder!r}")
        name = placeholder.strip().strip("{}")
        assets = self._prompt_assets()
        if name not in assets:
            raise ProgramError(f"the prompt has no placeholder {{{name}}}; it has "
                               f"{['{' + k + '}' for k in assets]}")
        return assets[name], self.base.episode.assets[name]

    def _asset_context(self, asset: dict, spec: Any) -> PerceptionContext:
        """Ground-truth metadata of what a prompt image shows: each object moved (on paper,
        not in the world) to the pose the image shows it at, projected for its box."""
        w, cam = self.base.world, self._camera
        cx, cy = w.config.workspace_centre
        H, W = w.config.image_height, w.config.image_width
        objects = []
        for m in asset["objects"]:
            i = int(m["index"])
            pose = spec.poses[i]
            if spec.kind == "object":
                x, y, yaw, z = cx, cy, 0.0, 0.0
            else:
                x, y, yaw = (float(v) for v in pose[:3])
                z = float(pose[3]) if len(pose) > 3 else float(self.base.state.initial_poses[i][2])
            now = w.pose(i)
            pts = w.surface_points(i)
            d = yaw - float(now[3])
            c, s = math.cos(d), math.sin(d)
            rel = pts[:, :2] - now[:2]
            moved = np.column_stack([rel[:, 0] * c - rel[:, 1] * s + x, rel[:, 0] * s + rel[:, 1] * c + y,
                                     pts[:, 2] - now[2] + z])
            uv = cam.project(moved)
            (u1, v1), (u2, v2) = uv.min(axis=0), uv.max(axis=0)
            box = None if (u2 <= 0 or v2 <= 0 or u1 >= W or v1 >= H) else \
                (max(0.0, u1), max(0.0, v1), min(float(W), u2), min(float(H), v2))
            aabb = tuple(map(float, np.concatenate([moved.min(axis=0), moved.max(axis=0)])))
            objects.append(ObjectInfo(i, m["shape"], m["texture"], m["description"], box, (x, y, z, yaw), aabb))
        return PerceptionContext("top", None, tuple(objects))

    def _seen_in(self, image: np.ndarray, ctx: PerceptionContext) -> list[_Seen]:
        """What the perceptor says an image shows (its ``describe``, else its answer to "all
        objects"), with where the image shows each object."""
        describe = getattr(self.perceptor, "describe", None)
        dets = describe(image, ctx) if callable(describe) else self.perceptor.locate(image, "all objects", ctx)
        out = []
        for det in dets:
            info = ctx.object(det.object_index) if det.object_index is not None else None
            if info is not None:
                x, y, _, yaw = info.pose
                h = info.aabb[5] - info.aabb[2] if info.aabb else math.nan
                out.append(_Seen(det.label, info.index, x, y, math.degrees(yaw), h, tuple(det.box)))
            else:
                x, y = self._camera.pixel_to_table(np.array([det.centre]))[0]
                out.append(_Seen(det.label, None, float(x), float(y), 0.0,
                                 self._pixel_height(image, det, _named_shape(det.label)), tuple(det.box)))
        return out

    def _asset_seen(self, placeholder: Any) -> tuple[str, list[_Seen], dict]:
        asset, spec = self._asset(placeholder)
        ctx = self._asset_context(asset, spec) if self._reads_metadata else PerceptionContext("top")
        return spec.kind, self._seen_in(asset["rgb_top"], ctx), asset

    # ------------------------------------------------------------------ objects
    def _pixel_height(self, image: np.ndarray, det: Detection, shape: Any) -> float:
        """An object's height (m) from the pixels alone, for a perceptor without metadata: its scale is
        the square root of its footprint (the non-table pixels in its box, in m^2 on the table) over
        its named shape's footprint at scale 1 (:func:`~pipelines.perception.footprint.footprint_area`), and its
        height the shape's height at that scale; nan when the label names no single shape (``shape``
        None: :func:`_named_shape`) or no pixel is seen. A neighbour reaching into the box counts too, so
        the scale is clipped to [0.5, 1.6] (the tasks scale objects by 0.65-1.25)."""
        if shape is None:
            return math.nan
        fg, _, _ = self._box_pixels(image, det.box)
        n = int(fg.sum()) if fg.size else 0
        if n == 0:
            return math.nan
        u, v = det.centre
        corners = self._camera.pixel_to_table(np.array([[u, v], [u + 1.0, v], [u, v + 1.0]]),
                                              z=shape.extent[2])  # the top face is what the camera sees
        (ax, ay), (bx, by) = corners[1] - corners[0], corners[2] - corners[0]
        scale = math.sqrt(n * abs(ax * by - ay * bx) / footprint_area(shape.name))
        return float(shape.extent[2] * min(1.6, max(0.5, scale)))

    def _make_obj(self, det: Detection, ctx: PerceptionContext, image: np.ndarray) -> Obj:
        info = ctx.object(det.object_index) if det.object_index is not None else None
        if info is not None:
            s, t = get_shape(info.shape), tex.get_texture(info.texture)
            x, y, _, yaw = info.pose
            h = info.aabb[5] - info.aabb[2] if info.aabb else math.nan
            return Obj(info.index, info.description, s.display, t.display, float(x), float(y),
                       math.degrees(float(yaw)), tuple(det.box), float(h), s.profile or "")
        # a perceptor that does not know object indices: words from the label, position from the box
        q = parse_query(det.label)
        shape = get_shape(q.shapes[0]) if len(q.shapes) == 1 else None
        texture = tex.get_texture(q.textures[0]).display if q.textures else ""
        x, y = (float(v) for v in self._camera.pixel_to_table(np.array([det.centre]))[0])
        height = self._pixel_height(image, det, shape)
        return Obj(self._track(det.label, det.box), det.label, shape.display if shape else "", texture, x, y, 0.0,
                   tuple(det.box), height, (shape.profile or "") if shape else "")

    def _track(self, label: str, box: Sequence[float]) -> int:
        """A stable id for a detection without an object index: the track whose last box it
        overlaps most (IoU >= 0.3; the same label wins a tie), else a new one. Boxes, not
        centres: a block resting in a frame shares the frame's centre, not its box; and not
        labels alone: two queries may name one object differently ("red block", "all objects")."""
        best, best_key = None, (0.3, False)
        for k, (lab, tbox) in self._tracks.items():
            key = (float(box_iou(np.asarray(box), np.asarray(tbox))[0, 0]), lab == label)
            if key >= best_key:
                best, best_key = k, key
        if best is None:
            best = 1000 + len(self._tracks)
        self._tracks[best] = (label, tuple(float(v) for v in box))
        return best

    def _move_track(self, track: int, start: np.ndarray, end: np.ndarray) -> None:
        """Shift a track's box by the image displacement of a table move from ``start`` to ``end``."""
        label, box = self._tracks[track]
        (u0, v0), (u1, v1) = self._camera.table_to_pixel(np.array([start, end], dtype=float))
        du, dv = float(u1 - u0), float(v1 - v0)
        self._tracks[track] = (label, (box[0] + du, box[1] + dv, box[2] + du, box[3] + dv))

    def _locate(self, query: str) -> list[Obj]:
        """What the perceptor finds for ``query`` in the current image, memoised until the next
        action: a program reads an object's position many times between two actions (a rope
        program's distance() calls located all 20 beads each time, ~0.5 s of a 12-drag act)."""
        if self._located[0] != self._version:
            self._located = (self._version, {})
        hit = self._located[1].get(query)
        if hit is None:
            ctx = self._scene_context() if self._reads_metadata else PerceptionContext("top")
            img = self._obs["rgb_top"]
            hit = [self._make_obj(d, ctx, img) for d in self.perceptor.locate(img, query, ctx)]
            self._located[1][query] = hit
        return list(hit)

    def _current(self, obj: Any) -> Obj:
        """The object ``obj`` refers to, as it is now."""
        if not isinstance(obj, Obj):
            raise ProgramError(f"expected an object (from locate, select ...), got {obj!r}")
        if obj.id < 1000:
            for o in self._locate("all objects"):
                if o.id == obj.id:
                    return o
        else:
            for o in self._locate("all objects"):  # still on its track (unmoved, or put where the
                if o.id == obj.id:                  # program put it): no need to ground it again
                    return o
            cands = [o for o in self._locate(obj.name) if o.id == obj.id] or self._locate(obj.name)
            if cands:
                o = min(cands, key=lambda o: math.hypot(o.x - obj.x, o.y - obj.y))
                if o.id != obj.id:  # it moved off its old box: the object keeps its id (restore,
                    self._tracks.pop(o.id, None)  # original_position) and its track the new box
                    self._tracks[obj.id] = (obj.name, o.box)
                    o = o._replace(id=obj.id)
                return o
        raise ProgramError(f"the {obj.name} (id {obj.id}) is no longer in view")

    def _point(self, target: Any, what: str = "target") -> np.ndarray:
        if isinstance(target, Obj):
            o = self._current(target)
            return np.array([o.x, o.y])
        if isinstance(target, list | tuple) and len(target) in (2, 3):
            return np.array([_number(target[0], f"{what} x"), _number(target[1], f"{what} y")])
        raise ProgramError(f"{what} must be an object or an (x, y) point, got {target!r}")

    def _in_workspace(self, p: np.ndarray, what: str) -> None:
        c = self.base.world.config
        (x0, x1), (y0, y1) = c.workspace_x, c.workspace_y
        if not (x0 <= p[0] <= x1 and y0 <= p[1] <= y1):
            raise ProgramError(f"{what} ({p[0]:.3f}, {p[1]:.3f}) is outside the workspace "
                               f"x in [{x0}, {x1}], y in [{y0}, {y1}]")

    def _radius(self, o: Obj) -> float:
        """Radius of the circle around ``o``'s centre that holds its footprint."""
        info = self._scene_context().object(o.id) if o.id < 1000 else None
        if info is not None and info.aabb:
            a = info.aabb
            return max(math.hypot(a[0] - o.x, a[1] - o.y), math.hypot(a[3] - o.x, a[4] - o.y),
                       math.hypot(a[0] - o.x, a[4] - o.y), math.hypot(a[3] - o.x, a[1] - o.y))
        x1, y1, x2, y2 = self.extent(o)
        return 0.5 * math.hypot(x2 - x1, y2 - y1)

    def _local(self, o: Obj, pts: np.ndarray) -> np.ndarray:
        """Points (N, 3) of the table in o's own frame: (along its heading, to its left)."""
        c, s = math.cos(math.radians(o.yaw)), math.sin(math.radians(o.yaw))
        d = np.asarray(pts, float)[:, :2] - (o.x, o.y)
        return np.column_stack([d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c])

    def _symmetry(self, o: Obj) -> float:
        """Degrees after which o's shape looks the same (0: round, 360: none)."""
        info = self._scene_context().object(o.id) if o.id < 1000 else None
        if info is not None:
            return float(get_shape(info.shape).symmetry)
        q = parse_query(o.shape)
        return float(get_shape(q.shapes[0]).symmetry) if len(q.shapes) == 1 else 360.0

    # ------------------------------------------------------------------ actions plumbing
    def _act(self, action: dict) -> bool:
        if self._done:
            return False
        obs, _, terminated, truncated, info = self.env.step(action)
        self._obs, self.last_info = obs, info
        self._done = bool(terminated or truncated)
        self._version += 1
        return not self._done

    def _tool(self) -> str:
        return "spatula" if int(self._obs.get("end_effector", 0)) == 1 else "suction"

    def _grasp(self, o: Obj) -> np.ndarray:
        """Where the suction cup, coming down, meets ``o`` first: the point of its visible
        top nearest its centre whose cup disc touches nothing higher (from the segmentation)
        and that the cup really lands on (a mask's edge pixel, a few millimetres wide, can
        project just off a small object: a rope's 6 mm bead, whose neighbours rule out every
        point nearer its centre, was missed there and nothing was picked)."""
        centre = np.array([o.x, o.y])
        if o.id >= 1000:  # a perceptor without object indices: no segmentation, no geometry
            return self._pixel_grasp(o)
        ctx = self._scene_context()
        info = ctx.object(o.id)
        seg = ctx.segmentation
        if info is None or seg is None or not info.aabb:
            return centre
        mask = seg == o.id
        if not mask.any():
            return centre
        top = info.aabb[5]
        tops = {j.index: j.aabb[5] for j in ctx.objects if j.aabb}
        cam = self._camera
        rows, cols = np.nonzero(mask)
        pts = cam.pixel_to_table(np.column_stack([cols + 0.5, rows + 0.5]), z=top)
        order = np.argsort(np.hypot(pts[:, 0] - centre[0], pts[:, 1] - centre[1]))
        ang = np.linspace(0, 2 * math.pi, 6, endpoint=False)
        ring = SUCTION_RADIUS * np.column_stack([np.cos(ang), np.sin(ang)])
        H, W = seg.shape
        for k in order[:400]:
            disc = np.vstack([pts[k], pts[k] + ring])
            uv = cam.table_to_pixel(disc, z=top)
            ok = True
            for u, v in uv:
                r, c = int(v), int(u)
                if not (0 <= r < H and 0 <= c < W):
                    continue
                j = int(seg[r, c])
                if j not in (-1, o.id) and tops.get(j, math.inf) > top - 0.003:
                    ok = False
                    break
            if ok and self._cup_lands_on(pts[k]) == o.id:
                return pts[k]
        # every disc touches something taller by the segmentation's reckoning, which a one-piece
        # object with tall parts (a stand with pegs around a disk) makes of every point: ask the
        # world's geometry instead, where the cup would really land first
        for k in order[:400]:
            if self._cup_lands_on(pts[k]) == o.id:
                return pts[k]
        # pixels are ~4 mm on the table: a small object held in by neighbours of its height (a bead in
        # a rope) can have a landing spot between pixel centres. Try its footprint on a 1 mm grid
        a = info.aabb
        gx, gy = np.meshgrid(np.arange(a[0], a[3], 0.001), np.arange(a[1], a[4], 0.001))
        grid = np.column_stack([gx.ravel(), gy.ravel()])
        for p in grid[np.argsort(np.hypot(grid[:, 0] - centre[0], grid[:, 1] - centre[1]))][:400]:
            if self._cup_lands_on(p) == o.id:
                return p
        return pts[order[0]]

    @staticmethod
    def _box_pixels(image: np.ndarray, box: Sequence[float]) -> tuple[np.ndarray, int, int]:
        """(not-table mask of the pixels in ``box``, its first column, its first row); the mask is
        empty when the box lies outside the image."""
        H, W = np.asarray(image).shape[:2]
        c1, r1 = max(0, int(math.floor(box[0]))), max(0, int(math.floor(box[1])))
        c2, r2 = min(W, int(math.ceil(box[2]))), min(H, int(math.ceil(box[3])))
        if c2 <= c1 or r2 <= r1:
            return np.zeros((0, 0), bool), c1, r1
        return not_table(np.asarray(image)[r1:r2, c1:c2]), c1, r1

    def _footprint(self, image: np.ndarray, box: Sequence[float]) -> np.ndarray:
        """(N, 2) table points of the pixels in ``box`` that are not table colour (an object's top
        as the image shows it, for a perceptor that gives boxes only)."""
        fg, c1, r1 = self._box_pixels(image, box)
        if not fg.size:
            return np.zeros((0, 2))
        rows, cols = np.nonzero(fg)
        return np.asarray(self._camera.pixel_to_table(np.column_stack([cols + c1 + 0.5, rows + r1 + 0.5])), float)

    def _pixel_grasp(self, o: Obj) -> np.ndarray:
        """Where to lower the cup on an object known only by its box, from the top image's pixels:
        the pixel nearest the box centre that is not table colour and whose cup disc (the cup's
        radius in pixels) is all non-table, else the nearest non-table pixel, else the centre. The
        centre of a frame, a ring or a letter's box is often bare table, where the cup picks nothing."""
        centre = np.array([o.x, o.y])
        x1, y1, x2, y2 = o.box
        fg, c1, r1 = self._box_pixels(self._obs["rgb_top"], o.box)
        if not fg.any():
            return centre
        cam = self._camera
        (ax, ay), (bx, by) = cam.pixel_to_table(np.array([[0.0, 0.0], [1.0, 0.0]]))
        px = max(1, int(round(SUCTION_RADIUS / max(1e-6, math.hypot(bx - ax, by - ay)))))
        from scipy import ndimage

        inner = ndimage.binary_erosion(fg, structure=np.ones((2 * px + 1, 2 * px + 1)), border_value=0)
        mask = inner if inner.any() else fg
        rows, cols = np.nonzero(mask)
        u, v = cols + c1 + 0.5, rows + r1 + 0.5
        cu, cv = (x1 + x2) / 2, (y1 + y2) / 2
        k = int(np.argmin((u - cu) ** 2 + (v - cv) ** 2))
        return np.asarray(cam.pixel_to_table(np.array([[u[k], v[k]]]))[0], dtype=float)

    def _cup_lands_on(self, p: np.ndarray) -> int:
        """The object the suction disc, lowered at p, touches first (the highest ray hit over the disc)."""
        w = self.base.world
        best_z, best = -math.inf, -1
        for k in range(7):
            q = p if k == 0 else p + SUCTION_RADIUS * np.array([math.cos(k * math.pi / 3), math.sin(k * math.pi / 3)])
            z, g = w.ray_down(float(q[0]), float(q[1]))
            if z > best_z:
                best_z, best = z, (int(w.geom_object[g]) if g >= 0 else -1)
        return best

    # ================================================================== the API
    # -- the prompt ------------------------------------------------------------------
    def get_prompt(self) -> str:
        """The task instruction, with {placeholders} for its images (e.g. "Put the {dragged} into the {base}.")."""
        if self.instruction is not None:
            return str(self.instruction)
        return str(self.last_info.get("prompt") or self.base.episode.prompt)

    def get_image(self, camera: str = "top") -> np.ndarray:
        """The current RGB image (128 x 256 x 3) of the "top" or "front" camera."""
        if camera == "top":
            return self._obs["rgb_top"]
        if camera == "front":
            return self._obs["rgb_front"] if "rgb_front" in self._obs else self.base.world.render("front")
        raise ProgramError(f"camera must be 'top' or 'front', got {camera!r}")

    def get_prompt_object(self, placeholder: str) -> Obj:
        """The object on the table that the image of an object placeholder (e.g. "dragged") shows."""
        kind, seen, _ = self._asset_seen(placeholder)
        if kind != "object":
            raise ProgramError(f"{{{placeholder}}} shows a scene, not one object: use get_prompt_scene")
        if not seen:
            raise ProgramError(f"nothing recognisable in the image of {{{placeholder}}}")
        label = seen[0].label
        found = self._locate(label)
        if not found:
            raise ProgramError(f"the {label} shown in {{{placeholder}}} is not on the table")
        if len(found) > 1:
            raise ProgramError(f"{len(found)} objects on the table look like the {label} shown in "
                               f"{{{placeholder}}}; tell them apart with select(...) and position(...)")
        return found[0]

    def prompt_object_info(self, placeholder: str) -> Obj:
        """What the image of an object placeholder shows (id -1: it need not be on the table)."""
        kind, seen, _ = self._asset_seen(placeholder)
        if kind != "object" or not seen:
            raise ProgramError(f"{{{placeholder}}} does not show one object")
        s = seen[0]
        q = parse_query(s.label)
        shape = get_shape(q.shapes[0]) if len(q.shapes) == 1 else None
        texture = tex.get_texture(q.textures[0]).display if q.textures else ""
        return Obj(-1, s.label, shape.display if shape else "", texture, s.x, s.y, s.yaw, s.box, s.height,
                   (shape.profile or "") if shape else "")

    def get_prompt_scene(self, placeholder: str) -> list[tuple[Obj, tuple[float, float, float]]]:
        """(object, (x, y, yaw)) for each table object shown in a scene placeholder, at its pose in that image."""
        kind, seen, _ = self._asset_seen(placeholder)
        if kind != "scene":
            raise ProgramError(f"{{{placeholder}}} shows one object, not a scene: use get_prompt_object")
        out, used = [], set()
        for s in seen:
            cands = [o for o in self._locate(s.label) if o.id not in used]
            if not cands:
                continue  # shown, but not on the table
            o = min(cands, key=lambda c: math.hypot(c.x - s.x, c.y - s.y))
            used.add(o.id)
            out.append((o, (s.x, s.y, s.yaw)))
        return out

    def prompt_compare(self, placeholder_a: str, placeholder_b: str) -> str:
        """How the object shown in placeholder_a differs from the one in placeholder_b:
        "taller", "shorter", "lighter" or "darker"."""
        (_, sa, aa), (_, sb, ab) = self._asset_seen(placeholder_a), self._asset_seen(placeholder_b)
        if not sa or not sb:
            raise ProgramError(f"{{{placeholder_a}}} and {{{placeholder_b}}} must each show an object")
        a, b = sa[0], sb[0]
        if math.isfinite(a.height) and math.isfinite(b.height) and max(a.height, b.height) > 0:
            if abs(a.height - b.height) / max(a.height, b.height) > 0.15:
                return "taller" if a.height > b.height else "shorter"
        la, lb = _luminance(aa["rgb_top"], a.box), _luminance(ab["rgb_top"], b.box)
        return "lighter" if la > lb else "darker"

    def prompt_rotation(self, before: str, after: str) -> float:
        """Degrees (counter-clockwise, in (-180, 180]) an object turned between two scene placeholders."""
        (kb, sb, ab), (ka, sa, aa) = self._asset_seen(before), self._asset_seen(after)
        if kb != "scene" or ka != "scene":
            raise ProgramError("prompt_rotation needs two scene placeholders")
        pairs = [(s, t) for s in sb for t in sa if t.label == s.label]
        if not pairs and not self._reads_metadata:
            # a perceptor reading pixels may name a turned object differently in the two images: the
            # object that turned in place is the pair that stands nearest
            pairs = sorted(((s, t) for s in sb for t in sa), key=lambda st: math.hypot(st[0].x - st[1].x,
                                                                                        st[0].y - st[1].y))[:1]
        for s, t in pairs:
            if s.index is not None and t.index is not None:
                return round(_wrap_deg(t.yaw - s.yaw), 3)
            # a perceptor without poses: turn the one footprint onto the other
            pa, pb = self._footprint(ab["rgb_top"], s.box), self._footprint(aa["rgb_top"], t.box)
            if len(pa) >= 3 and len(pb) >= 3:
                return round(_wrap_deg(footprint_rotation(pa, pb)), 3)
        raise ProgramError(f"no object is shown in both {{{before}}} and {{{after}}}")

    # -- finding objects -------------------------------------------------------------
    def locate(self, query: str) -> list[Obj]:
        """All objects on the table that match a description, e.g. "red swirl block", "blue objects", "all bowls"."""
        if not isinstance(query, str):
            raise ProgramError(f"query must be a string, got {query!r}")
        return self._locate(query)

    def all_objects(self) -> list[Obj]:
        """Every object on the table (containers, lines and rectangles included)."""
        return self._locate("all objects")

    def select(self, texture: str | None = None, shape: str | None = None, profile: str | None = None) -> list[Obj]:
        """Objects on the table with this texture ("red swirl"), shape ("block") and/or profile ("square"/"round")."""
        out = []
        shapes = {normalise(str(shape))} if shape is not None else set()
        named = _named_shape(str(shape)) if shape is not None and not self._reads_metadata else None
        if named is not None:  # the top image cannot tell a block from a shorter block: either word finds both
            shapes |= {normalise(get_shape(n).display) for n in top_view_twins(named.name)}
        for o in self.all_objects():
            if texture is not None and not _same_word(o.texture, str(texture)):
                continue
            if shape is not None and normalise(o.shape) not in shapes:
                continue
            if profile is not None and not _same_word(o.profile, str(profile)):
                continue
            out.append(o)
        return out

    def same_texture_as(self, obj: Obj) -> list[Obj]:
        """The other objects on the table with obj's texture."""
        o = self._current(obj)
        return [p for p in self.all_objects() if p.id != o.id and _same_word(p.texture, o.texture)]

    def same_profile_as(self, obj: Obj) -> list[Obj]:
        """The other objects on the table with obj's profile ("square" or "round")."""
        o = self._current(obj)
        if not o.profile:
            return []
        return [p for p in self.all_objects() if p.id != o.id and p.profile == o.profile]

    # -- geometry --------------------------------------------------------------------
    def position(self, obj: Obj) -> tuple[float, float]:
        """The object's current centre (x, y) on the table, in metres."""
        o = self._current(obj)
        return (o.x, o.y)

    def yaw(self, obj: Obj) -> float:
        """The object's current heading in degrees (counter-clockwise seen from above)."""
        return self._current(obj).yaw

    def extent(self, obj: Obj) -> tuple[float, float, float, float]:
        """The object's footprint on the table now: (x_min, y_min, x_max, y_max) in metres."""
        o = self._current(obj)
        info = self._scene_context().object(o.id) if o.id < 1000 else None
        if info is not None and info.aabb:
            a = info.aabb
            return (a[0], a[1], a[3], a[4])
        x1, y1, x2, y2 = o.box
        (ax, ay), (bx, by) = self._camera.pixel_to_table(np.array([[x1, y1], [x2, y2]]))
        return (min(ax, bx), min(ay, by), max(ax, bx), max(ay, by))

    def size(self, obj: Obj) -> tuple[float, float, float]:
        """The object's length along its heading, width across it and height, in metres."""
        o = self._current(obj)
        if o.id >= 1000:  # a perceptor without object indices: the footprint's box, unturned
            x1, y1, x2, y2 = self.extent(o)
            return (x2 - x1, y2 - y1, o.height)
        uv = self._local(o, self.base.world.surface_points(o.id))
        z = self.base.world.surface_points(o.id)[:, 2]
        return (float(np.ptp(uv[:, 0])), float(np.ptp(uv[:, 1])), float(z.max() - z.min()))

    def local_point(self, obj: Obj, forward: float, left: float) -> tuple[float, float]:
        """The table point (x, y) forward m along obj's heading and left m to its left (obj's own frame:
        e.g. the slots of a stand or the pegs of a board)."""
        o = self._current(obj)
        f, lft = _number(forward, "forward"), _number(left, "left")
        c, s = math.cos(math.radians(o.yaw)), math.sin(math.radians(o.yaw))
        return (o.x + c * f - s * lft, o.y + s * f + c * lft)

    def is_inside(self, obj: Obj | tuple, region: Obj, margin: float = 0.0) -> bool:
        """Whether obj's centre (or an (x, y) point) lies inside region's footprint seen from above
        (a zone, a box, a bowl: its outline's extent in its own frame), at least margin m from its edge."""
        p = self._point(obj, "obj")
        r = self._current(region)
        margin = _number(margin, "margin")
        length, width, _ = self.size(r)
        u, v = self._local(r, np.array([[p[0], p[1], 0.0]]))[0]
        return bool(abs(u) <= length / 2 - margin and abs(v) <= width / 2 - margin)

    def align_rotation(self, obj: Obj, target: Obj | float) -> float:
        """The smallest turn in degrees (counter-clockwise) that gives obj the heading of target (an
        object or a heading in degrees), modulo obj's rotational symmetry (0 for round objects)."""
        o = self._current(obj)
        goal = self._current(target).yaw if isinstance(target, Obj) else _number(target, "target")
        period = self._symmetry(o)
        if period <= 0:
            return 0.0
        d = (goal - o.yaw + period / 2) % period - period / 2
        return round(float(d), 3)

    def chain(self, obj: Obj) -> list[Obj]:
        """The objects linked with obj into a chain (e.g. the beads of a rope), in order from one end
        to the other; [obj] when it is linked to nothing."""
        o = self._current(obj)
        objects = self.base.world.objects
        link = objects[o.id].meta.get(TETHER) if 0 <= o.id < len(objects) else None
        if not link:
            return [o]
        members = sorted((objects[i].meta[TETHER][1], i) for i in range(len(objects))
                         if (objects[i].meta.get(TETHER) or (None,))[0] == link[0])
        seen = {p.id: p for p in self.all_objects()}
        return [seen[i] for _, i in members if i in seen]

    def brightness(self, obj: Obj) -> float:
        """The object's mean brightness in the top image, 0 (black) to 1 (white)."""
        o = self._current(obj)
        ctx = self._scene_context()
        mask = None if ctx.segmentation is None or o.id >= 1000 else ctx.segmentation == o.id
        return _luminance(self._obs["rgb_top"], o.box, mask)

    def distance(self, a: Obj | tuple, b: Obj | tuple) -> float:
        """xy distance in metres between two objects' centres and/or (x, y) points."""
        pa, pb = self._point(a, "a"), self._point(b, "b")
        return float(math.hypot(pa[0] - pb[0], pa[1] - pb[1]))

    def neighbour(self, obj: Obj, direction: str) -> Obj | None:
        """The nearest object north (image up, +x), south, east (image right, -y) or west of obj
        (within 45 degrees of that direction); None if there is none."""
        d = DIRECTION_WORDS.get(str(direction).lower(), str(direction).lower())
        if d not in DIRECTIONS:
            raise ProgramError(f"direction must be one of {list(DIRECTIONS)}, got {direction!r}")
        o = self._current(obj)
        ux, uy = DIRECTIONS[d]
        best, best_d = None, math.inf
        for p in self.all_objects():
            if p.id == o.id:
                continue
            dx, dy = p.x - o.x, p.y - o.y
            along, across = dx * ux + dy * uy, abs(dx * uy - dy * ux)
            if along > 0.02 and across < along and math.hypot(dx, dy) < best_d:
                best, best_d = p, math.hypot(dx, dy)
        return best

    def original_position(self, obj: Obj) -> tuple[float, float]:
        """Where the object was at the start of the episode, (x, y)."""
        o = self._current(obj)
        if o.id not in self._start:
            raise ProgramError(f"the {o.name} was not on the table at the start")
        s = self._start[o.id]
        return (s.x, s.y)

    def free_spot(self, obj: Obj, avoid: Sequence = (), margin: float = 0.15) -> tuple[float, float]:
        """The nearest free table point where obj fits, at least margin (m) from every point or object in avoid."""
        o = self._current(obj)
        margin = _number(margin, "margin")
        keep = [self._point(a, "avoid") for a in avoid] if isinstance(avoid, list | tuple) else None
        if keep is None:
            raise ProgramError(f"avoid must be a list of objects or points, got {avoid!r}")
        r = self._radius(o)
        others = [(p.x, p.y, self._radius(p)) for p in self.all_objects() if p.id != o.id]
        c = self.base.world.config
        (x0, x1), (y0, y1) = c.workspace_x, c.workspace_y
        gx, gy = np.meshgrid(np.arange(x0 + r + 0.01, x1 - r - 0.01 + 1e-9, 0.01),
                             np.arange(y0 + r + 0.01, y1 - r - 0.01 + 1e-9, 0.01), indexing="ij")
        pts = np.column_stack([gx.ravel(), gy.ravel()])
        ok = np.ones(len(pts), bool)
        for x, y, rr in others:
            ok &= np.hypot(pts[:, 0] - x, pts[:, 1] - y) >= r + rr + 0.02
        for p in keep:
            ok &= np.hypot(pts[:, 0] - p[0], pts[:, 1] - p[1]) >= margin
        if not ok.any():
            raise ProgramError(f"no free spot on the table for the {o.name}")
        cand = pts[ok]
        k = int(np.argmin(np.hypot(cand[:, 0] - o.x, cand[:, 1] - o.y)))
        return (float(cand[k, 0]), float(cand[k, 1]))

    # -- actions ---------------------------------------------------------------------
    def pick_place(self, obj: Obj, target: Obj | tuple, rotation_deg: float = 0) -> bool:
        """Pick obj with the suction cup and put its centre on target (an object or an (x, y) point),
        turned by rotation_deg degrees (counter-clockwise)."""
        if self._tool() != "suction":
            raise ProgramError("this episode's tool is the spatula: use push(start_xy, end_xy)")
        rot = math.radians(_number(rotation_deg, "rotation_deg"))
        o = self._current(obj)
        dest = self._point(target)
        self._in_workspace(dest, "target")
        g = self._grasp(o)
        self._in_workspace(g, f"the {o.name}")
        off = g - np.array([o.x, o.y])
        c, s = math.cos(rot), math.sin(rot)
        place = dest + np.array([c * off[0] - s * off[1], s * off[0] + c * off[1]])
        cfg = self.base.world.config
        place = np.clip(place, [cfg.workspace_x[0], cfg.workspace_y[0]], [cfg.workspace_x[1], cfg.workspace_y[1]])
        going = self._act({"primitive": "pick_place", "pose0": [float(g[0]), float(g[1])],
                           "pose1": [float(place[0]), float(place[1])], "rotation": rot})
        if o.id in self._tracks:  # a perceptor without indices: the track follows the object to where
            self._move_track(o.id, g, place)  # it was put, so the next image's detection there keeps its id
        return going

    def rotate(self, obj: Obj, degrees: float) -> bool:
        """Turn obj in place by degrees (counter-clockwise seen from above)."""
        o = self._current(obj)
        return self.pick_place(o, (o.x, o.y), degrees)

    def push(self, start_xy: tuple, end_xy: tuple) -> bool:
        """Lower the spatula at start_xy and push straight to end_xy (blade 10 cm wide, across the motion)."""
        if self._tool() != "spatula":
            raise ProgramError("this episode's tool is the suction cup: use pick_place(obj, target)")
        a, b = self._point(start_xy, "start_xy"), self._point(end_xy, "end_xy")
        self._in_workspace(a, "start_xy")
        self._in_workspace(b, "end_xy")
        if math.hypot(*(b - a)) < 1e-3:
            raise ProgramError("push start_xy and end_xy are the same point")
        return self._act({"primitive": "push", "pose0": [float(a[0]), float(a[1])],
                          "pose1": [float(b[0]), float(b[1])]})

    def restore(self, obj: Obj) -> bool:
        """Put obj back where it was at the start of the episode, with its original heading."""
        o = self._current(obj)
        if o.id not in self._start:
            raise ProgramError(f"the {o.name} was not on the table at the start")
        s = self._start[o.id]
        return self.pick_place(o, (s.x, s.y), _wrap_deg(s.yaw - o.yaw))


def footprint_rotation(a: np.ndarray, b: np.ndarray, step_deg: float = 2.0) -> float:
    """Degrees (counter-clockwise) that turn point set ``a`` (N, 2) onto ``b`` (M, 2) about their
    centroids: the angle of least symmetric mean nearest-neighbour distance, searched every
    ``step_deg`` degrees. Up to the shape's own symmetry (a block's 90 degrees), which the task's
    check allows too.

    >>> sq = np.array([[x, y] for x in np.linspace(0, .04, 9) for y in np.linspace(0, .01, 3)])
    >>> t = math.radians(30); rot = np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])
    >>> round(footprint_rotation(sq, sq @ rot.T)) % 180
    30
    """
    from scipy.spatial import cKDTree

    a = np.asarray(a, float)[:, :2] - np.asarray(a, float)[:, :2].mean(0)
    b = np.asarray(b, float)[:, :2] - np.asarray(b, float)[:, :2].mean(0)
    tb = cKDTree(b)
    best, best_cost = 0.0, math.inf
    for deg in np.arange(0.0, 360.0, step_deg):
        t = math.radians(deg)
        r = a @ np.array([[math.cos(t), math.sin(t)], [-math.sin(t), math.cos(t)]])
        cost = tb.query(r)[0].mean() + cKDTree(r).query(b)[0].mean()
        if cost < best_cost - 1e-12:
            best, best_cost = float(deg), cost
    return best


def _luminance(image: np.ndarray, box: Sequence[float], mask: np.ndarray | None = None) -> float:
    """Mean luminance (0-1) of an object's pixels: its mask, else the pixels of its box that
    differ from the background (the image's median colour)."""
    img = np.asarray(image, dtype=float)
    H, W = img.shape[:2]
    x1, y1, x2, y2 = (int(round(v)) for v in box)
    x1, y1, x2, y2 = max(0, x1), max(0, y1), min(W, max(x2, x1 + 1)), min(H, max(y2, y1 + 1))
    if mask is not None and mask.any():
        px = img[mask]
    else:
        bg = np.median(img.reshape(-1, 3), axis=0)
        crop = img[y1:y2, x1:x2].reshape(-1, 3)
        fg = np.abs(crop - bg).sum(axis=1) > 40
        px = crop[fg] if fg.any() else crop
    if not len(px):
        return math.nan
    lum = px @ np.array([0.299, 0.587, 0.114]) / 255.0
    return float(lum.mean())


def _signature(fn: Callable) -> str:
    params = []
    for p in inspect.signature(fn).parameters.values():
        if p.name == "self":
            continue
        params.append(p.name if p.default is inspect.Parameter.empty else f"{p.name}={p.default!r}")
    ret = inspect.signature(fn).return_annotation
    ret = "" if ret is inspect.Signature.empty else f" -> {str(ret).strip(chr(39))}"
    return f"def {fn.__name__}({', '.join(params)}){ret}:"


def api_docs() -> str:
    """Every API function's signature and docstring, as the planner's prompt shows them."""
    head = ('# Objects are records Obj(id, name, shape, texture, x, y, yaw, box, height, profile);\n'
            '# compare them by .id. Metres on the table, degrees for angles; north = image up = +x,\n'
            '# west = image left = +y. Actions return False once the episode is over.\n'
            '# Errors (unknown placeholder, object not found, bad argument) raise ProgramError.')
    parts = [head]
    for name in FUNCTIONS:
        fn = getattr(ProgramAPI, name)
        doc = (inspect.getdoc(fn) or "").replace("\n", "\n    ")
        parts.append(f'{_signature(fn)}\n    """{doc}"""')
    return "\n\n".join(parts) + "\n"
