"""The tabletop scene: an MJCF model built from object instances, its state and its cameras.

The world knows shapes, textures, poses, cameras and physics; it knows no task. Each object is
a free body whose origin is the centre of its footprint at its bottom; ``pose(i)`` is
(x, y, z, yaw). Objects may be chained into a rope by ``meta[TETHER]`` (ball joints between
consecutive links). Robot motions live in :mod:`pipelines.sim.effectors`.

Example:
    >>> from pipelines.sim.world import World, ObjectInstance
    >>> w = World([ObjectInstance("block", "red", x=0.45, y=0.1),
    ...            ObjectInstance("bowl", "blue", x=0.55, y=-0.2)])
    >>> w.settle() > 0
    True
    >>> [round(float(v), 2) for v in w.pose(0)[:2]]
    [0.45, 0.1]
    >>> boxes = w.boxes("top"); boxes.shape
    (2, 4)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import mujoco
import numpy as np

from pipelines.sim import textures as tex
from pipelines.sim.camera import CameraModel
from pipelines.sim.render import ModelRenderer
from pipelines.sim.shapes import Part, get_shape

CAMERAS = ("top", "front")
MARK_GROUP = 3  # geom group of visual-only marks (the sweep line): rays ignore it
TOOL_GROUP = 4  # suction cup and spatula geoms
SUCTION_PARK = (-0.3, 0.0, 0.8)  # out of both cameras' views between motions
SPATULA_PARK = (-0.5, 0.0, 0.5)
#: ``ObjectInstance.meta`` key that chains objects into a rope: ``meta[TETHER] = (chain, link)``.
#: The objects of one chain, in link order, are joined pairwise by a ball joint (an equality
#: ``connect``) half way between their centres as spawned. A (chain, link) pair survives the
#: samplers' object shuffles, unlike an object index.
TETHER = "tether"
TETHER_SOLREF = "0.01 1"  # stiffer than MuJoCo's default 0.02 s: a dragged rope hardly stretches
#: added inertia (kg m^2 on the angular, kg on the linear dofs) of a tethered link: a rope's bead
#: (under a gram) has ~5e-9 kg m^2, so little that a tether pulling at its rim spins it unstably
TETHER_ARMATURE = 1e-7


@dataclass(frozen=True)
class WorldConfig:
    """Scene, camera and physics settings (benchmark.md: workspace and camera sizes)."""

    image_height: int = 128
    image_width: int = 256
    timestep: float = 0.002
    workspace_x: tuple[float, float] = (0.25, 0.75)  # metres, table frame
    workspace_y: tuple[float, float] = (-0.5, 0.5)
    top_camera_height: float = 1.5  # straight above the workspace centre
    front_camera_pos: tuple[float, float, float] = (1.2, 0.0, 0.7)  # opposite the robot, oblique
    front_camera_fovy: float = 40.0
    fancy_rendering: bool = False  # shadows and reflections (15x slower)
    settle_max_s: float = 2.0  # longest settling after a motion
    settle_speed: float = 0.01  # m/s and rad/s below which an object is at rest

    def __post_init__(self) -> None:
        if self.image_height < 8 or self.image_width < 8:
            raise ValueError(f"image size {self.image_height}x{self.image_width} is too small")
        if not 0 < self.timestep <= 0.01:
            raise ValueError(f"timestep {self.timestep} must be in (0, 0.01] s")
        for name in ("workspace_x", "workspace_y"):
            lo, hi = getattr(self, name)
            if not lo < hi:
                raise ValueError(f"{name} must be (low, high) with low < high, got {(lo, hi)}")

    @property
    def workspace_centre(self) -> tuple[float, float]:
        return (sum(self.workspace_x) / 2, sum(self.workspace_y) / 2)

    @property
    def top_camera_fovy(self) -> float:
        """Vertical field of view that shows the workspace's x range plus a 10% margin."""
        span = (self.workspace_x[1] - self.workspace_x[0]) * 1.2
        return math.degrees(2 * math.atan(span / 2 / self.top_camera_height))


@dataclass
class ObjectInstance:
    """One object in a scene: shape, texture, size scale and initial pose on the table."""

    shape: str
    texture: str
    x: float = 0.5
    y: float = 0.0
    yaw: float = 0.0
    scale: float = 1.0
    z: float = 0.0  # height of the object's bottom at spawn (stacked objects)
    name: str = ""  # unique in the scene; filled with obj_<i> when empty
    meta: dict = field(default_factory=dict)  # task annotations: role, asset_only (prompt images only)

    def __post_init__(self) -> None:
        get_shape(self.shape)
        tex.get_texture(self.texture)
        if not (0.3 <= self.scale <= 3.0) or not math.isfinite(self.scale):
            raise ValueError(f"object scale {self.scale} outside [0.3, 3]")
        for k in ("x", "y", "yaw", "z"):
            if not math.isfinite(getattr(self, k)):
                raise ValueError(f"object {k} is not finite: {getattr(self, k)}")

    @property
    def description(self) -> str:
        """Text name as a single-modal prompt says it, e.g. "red swirl block"."""
        return f"{tex.get_texture(self.texture).display} {get_shape(self.shape).display}"


def storage_xy(i: int) -> tuple[float, float]:
    """Out-of-view resting place of object ``i`` when it only appears in prompt images."""
    return (-3.0 - 0.4 * (i % 10), -3.0 + 0.4 * (i // 10))


def tether_pairs(objects: list[ObjectInstance]) -> list[tuple[int, int]]:
    """(previous, next) object indices of every tether: consecutive links of each chain."""
    chains: dict[str, list[tuple[int, int]]] = {}
    for i, o in enumerate(objects):
        if TETHER in o.meta:
            chain, link = o.meta[TETHER]
            chains.setdefault(str(chain), []).append((int(link), i))
    pairs = []
    for chain, links in sorted(chains.items()):
        links.sort()
        if len({k for k, _ in links}) != len(links):
            raise ValueError(f"tether chain {chain!r} has repeated links: {[k for k, _ in links]}")
        pairs += [(a, b) for (_, a), (_, b) in zip(links[:-1], links[1:], strict=True)]
    return pairs


def _centre(o: ObjectInstance) -> np.ndarray:
    """The middle of an object's bounding box as spawned (table frame)."""
    return np.array([o.x, o.y, o.z + 1e-4 + get_shape(o.shape).extent[2] * o.scale / 2])


def _fmt(v) -> str:
    return " ".join(f"{float(x):.6g}" for x in np.ravel(v))


def _look_at(pos: np.ndarray, target: np.ndarray) -> str:
    fwd = target - pos
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    return _fmt(np.concatenate([right, up]))


def _prism_mesh(name: str, part: Part) -> str:
    poly = np.array(part.polygon)
    n, hz = len(poly), part.size[2]
    verts = np.concatenate([np.column_stack([poly, np.full(n, hz)]),
                            np.column_stack([poly, np.full(n, -hz)])])
    span = max(np.ptp(poly[:, 0]), np.ptp(poly[:, 1]), 1e-6)
    uv = (np.concatenate([poly, poly]) - poly.min(axis=0)) / span
    faces = [(0, k, k + 1) for k in range(1, n - 1)]  # top fan (ccw seen from above)
    faces += [(n, n + k + 1, n + k) for k in range(1, n - 1)]  # bottom fan
    for k in range(n):
        a, b = k, (k + 1) % n
        faces += [(a, a + n, b + n), (a, b + n, b)]
    return (f'<mesh name="{name}" vertex="{_fmt(verts)}" texcoord="{_fmt(uv)}" '
            f'face="{_fmt(np.array(faces))}"/>')


class World:
    """A built scene: MuJoCo model + data, object bookkeeping, cameras and rendering."""

    def __init__(self, objects: list[ObjectInstance], config: WorldConfig | None = None):
        self.config = config or WorldConfig()
        self.objects = list(objects)
        for i, o in enumerate(self.objects):
            o.name = o.name or f"obj_{i}"
        names = [o.name for o in self.objects]
        if len(set(names)) != len(names):
            raise ValueError(f"object names must be unique, got {names}")
        self.tethers = tether_pairs(self.objects)
        self.xml, self.assets = self._mjcf()
        self.model = mujoco.MjModel.from_xml_string(self.xml, self.assets)
        self.data = mujoco.MjData(self.model)
        self._body = np.array([self.model.body(o.name).id for o in self.objects], dtype=int)
        jnt = [self.model.body(b).jntadr[0] for b in self._body]
        self._qadr = np.array([self.model.jnt_qposadr[j] for j in jnt], dtype=int)
        self._dadr = np.array([self.model.jnt_dofadr[j] for j in jnt], dtype=int)
        # geom id -> object index (-1 for the table, tools, marks of no object)
        self.geom_object = np.full(self.model.ngeom, -1, dtype=int)
        for i, b in enumerate(self._body):
            self.geom_object[self.model.body_geomadr[b]:
                             self.model.body_geomadr[b] + self.model.body_geomnum[b]] = i
        self.suction_mocap = self.model.body("suction").mocapid[0]
        self.spatula_mocap = self.model.body("spatula").mocapid[0]
        self.held: int | None = None
        self.sim_steps = 0
        mujoco.mj_forward(self.model, self.data)
        self._renderer: ModelRenderer | None = None

    # ------------------------------------------------------------------ model building
    def _mjcf(self) -> tuple[str, dict[str, bytes]]:
        c = self.config
        used = sorted({o.texture for o in self.objects})
        assets = {f"{t}.png": tex.texture_png(t) for t in used}
        asset_xml = [f'<texture name="tex_{t}" type="2d" file="{t}.png"/>'
                     f'<material name="mat_{t}" texture="tex_{t}" texuniform="true" '
                     f'texrepeat="10 10" specular="0.1" shininess="0.1"/>' for t in used]
        asset_xml.append('<texture name="tex_table" type="2d" builtin="flat" rgb1="0.78 0.72 0.62" '
                         'width="16" height="16"/><material name="mat_table" texture="tex_table"/>')
        bodies = []
        for i, o in enumerate(self.objects):
            geoms = []
            for k, part in enumerate(get_shape(o.shape).parts(o.scale)):
                # a visual mark rests on the table (bit 2) but nothing else touches it
                extra = ('' if part.collide else
                         f' contype="2" conaffinity="2" group="{MARK_GROUP}"')
                pos = _fmt(part.pos)
                euler = f'0 0 {part.yaw:.6g}'
                if part.kind == "prism":
                    mesh = f"mesh_{i}_{k}"
                    asset_xml.append(_prism_mesh(mesh, part))
                    geoms.append(f'<geom type="mesh" mesh="{mesh}" pos="{pos}" '
                                 f'material="mat_{o.texture}"{extra}/>')
                else:
                    size = _fmt(part.size[:2] if part.kind == "cylinder" else part.size)
                    geoms.append(f'<geom type="{part.kind}" size="{size}" pos="{pos}" '
                                 f'euler="{euler}" material="mat_{o.texture}"{extra}/>')
            x, y, z = (o.x, o.y, o.z) if not o.meta.get("asset_only") else (*storage_xy(i), 0.0)
            bodies.append(f'<body name="{o.name}" pos="{x:.6g} {y:.6g} {z + 1e-4:.6g}" '
                          f'euler="0 0 {o.yaw:.6g}">{self._joint_xml(i)}'
                          + "".join(geoms) + "</body>")
        cx, cy = c.workspace_centre
        top_pos = np.array([cx, cy, c.top_camera_height])
        front = np.array(c.front_camera_pos)
        offw = max(c.image_width, 64)
        offh = max(c.image_height, 64)
        xml = f"""<mujoco model="tabletop">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{c.timestep}" integrator="implicitfast"/>
  <size memory="16M"/>
  <visual>
    <quality offsamples="{4 if c.fancy_rendering else 0}" shadowsize="{4096 if c.fancy_rendering else 0}"/>
    <global offwidth="{offw}" offheight="{offh}"/>
    <map znear="0.02" zfar="20"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.45 0.45 0.45" specular="0.05 0.05 0.05"/>
  </visual>
  <statistic extent="1.5" center="{cx} {cy} 0"/>
  <default>
    <geom friction="0.8 0.01 0.0001" solref="0.005 1" density="600" condim="4"/>
  </default>
  <asset>{"".join(asset_xml)}</asset>
  <worldbody>
    <light name="sun" directional="true" pos="0.5 0 3" dir="0 0 -1" diffuse="0.35 0.35 0.35" castshadow="false"/>
    <geom name="table" type="box" size="0.7 0.9 0.02" pos="0.5 0 -0.02" material="mat_table" contype="3" conaffinity="3"/>
    <geom name="storage" type="box" size="4 4 0.02" pos="-6 0 -0.02" rgba="0.2 0.2 0.2 1"/>
    <camera name="top" pos="{_fmt(top_pos)}" xyaxes="0 -1 0 1 0 0" fovy="{c.top_camera_fovy:.6g}"/>
    <camera name="front" pos="{_fmt(front)}" xyaxes="{_look_at(front, np.array([cx, cy, 0.0]))}" fovy="{c.front_camera_fovy}"/>
    <body name="suction" mocap="true" pos="{_fmt(SUCTION_PARK)}">
      <geom type="cylinder" size="0.012 0.03" pos="0 0 0.03" rgba="0.3 0.3 0.3 1" contype="0" conaffinity="0" group="{TOOL_GROUP}"/>
      <geom type="cylinder" size="0.005 0.3" pos="0 0 0.36" rgba="0.6 0.6 0.6 1" contype="0" conaffinity="0" group="{TOOL_GROUP}"/>
    </body>
    <body name="spatula" mocap="true" pos="{_fmt(SPATULA_PARK)}">
      <geom type="box" size="0.004 0.05 0.02" pos="0 0 0.02" rgba="0.25 0.25 0.3 1" group="{TOOL_GROUP}" friction="0.3 0.005 0.0001"/>
    </body>
    {"".join(bodies)}
  </worldbody>{self._equality_xml()}
</mujoco>"""
        return xml, assets

    def _joint_xml(self, i: int) -> str:
        """Object ``i``'s free joint; a tethered link's carries ``TETHER_ARMATURE``."""
        name = self.objects[i].name
        if not self.tethered(i):
            return f'<freejoint name="{name}"/>'
        return f'<joint type="free" name="{name}" armature="{TETHER_ARMATURE}"/>'

    def _equality_xml(self) -> str:
        """The tethers' ``connect`` constraints (empty without tethers: the MJCF stays as it was)."""
        if not self.tethers:
            return ""
        rows = []
        for a, b in self.tethers:
            oa, ob = self.objects[a], self.objects[b]
            mid = (_centre(oa) + _centre(ob)) / 2
            c, s = math.cos(oa.yaw), math.sin(oa.yaw)
            d = mid - [oa.x, oa.y, oa.z + 1e-4]  # from body a's origin as spawned, in its frame
            anchor = [c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]]
            rows.append(f'<connect body1="{oa.name}" body2="{ob.name}" anchor="{_fmt(anchor)}" '
                        f'solref="{TETHER_SOLREF}"/>')
        return "\n  <equality>" + "".join(rows) + "</equality>"

    # ------------------------------------------------------------------ state
    def __len__(self) -> int:
        return len(self.objects)

    def tethered(self, i: int) -> bool:
        """Whether object ``i`` is a link of a tether chain (a rope's bead)."""
        return any(i in pair for pair in self.tethers)

    def body_id(self, i: int) -> int:
        """MuJoCo body id of object ``i``."""
        return int(self._body[i])

    def pose(self, i: int) -> np.ndarray:
        """(x, y, z, yaw) of object ``i``'s frame (z = its bottom when upright)."""
        q = self.data.qpos[self._qadr[i]:self._qadr[i] + 7]
        w, x, y, z = q[3:7]
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        return np.array([q[0], q[1], q[2], yaw])

    def poses(self) -> np.ndarray:
        """(N, 4) poses of all objects."""
        return np.array([self.pose(i) for i in range(len(self))]).reshape(-1, 4)

    def tilt(self, i: int) -> float:
        """Angle in radians between object ``i``'s up axis and the world's (0 = upright)."""
        _, x, y, _ = self.data.qpos[self._qadr[i] + 3:self._qadr[i] + 7]
        return float(math.acos(max(-1.0, min(1.0, 1 - 2 * (x * x + y * y)))))

    def set_pose(self, i: int, x: float, y: float, yaw: float, z: float | None = None) -> None:
        """Teleport object ``i`` upright to (x, y, yaw); z defaults to its current height."""
        a = self._qadr[i]
        zz = self.data.qpos[a + 2] if z is None else z
        self.data.qpos[a:a + 7] = [x, y, zz, math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)]
        self.data.qvel[self._dadr[i]:self._dadr[i] + 6] = 0
        mujoco.mj_forward(self.model, self.data)

    def world_aabb(self, i: int) -> np.ndarray:
        """(2, 3) min / max corners of object ``i``'s geoms in world coordinates."""
        pts = self.surface_points(i)
        return np.stack([pts.min(axis=0), pts.max(axis=0)])

    def surface_points(self, i: int) -> np.ndarray:
        """World points on the hull of object ``i`` (box corners, cylinder rims, mesh vertices).

        Used for exact 2D boxes: projecting these gives the object's image extent, unlike
        the corners of a rotated bounding box, which overshoot for round parts.
        """
        m = self.model
        out = []
        b = self._body[i]
        for g in range(m.body_geomadr[b], m.body_geomadr[b] + m.body_geomnum[b]):
            if m.geom_group[g] == MARK_GROUP and get_shape(self.objects[i].shape).kind != "special":
                continue
            out.append(self._geom_points(g))
        pts = np.concatenate(out)
        return pts

    @cached_property
    def _unit_circle(self) -> np.ndarray:
        a = np.linspace(0, 2 * np.pi, 48, endpoint=False)
        return np.column_stack([np.cos(a), np.sin(a)])

    def _geom_points(self, g: int) -> np.ndarray:
        m, d = self.model, self.data
        t = m.geom_type[g]
        size = m.geom_size[g]
        if t == mujoco.mjtGeom.mjGEOM_BOX:
            local = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * size
        elif t == mujoco.mjtGeom.mjGEOM_CYLINDER:
            ring = self._unit_circle * size[0]
            local = np.concatenate([np.column_stack([ring, np.full(len(ring), s * size[1])])
                                    for s in (-1, 1)])
        elif t == mujoco.mjtGeom.mjGEOM_MESH:
            mid = m.geom_dataid[g]
            a, n = m.mesh_vertadr[mid], m.mesh_vertnum[mid]
            local = m.mesh_vert[a:a + n].astype(float)
        else:  # pragma: no cover - the catalogue only uses the three above
            c, h = m.geom_aabb[g][:3], m.geom_aabb[g][3:]
            local = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h + c
        return local @ d.geom_xmat[g].reshape(3, 3).T + d.geom_xpos[g]

    def in_workspace(self, i: int, margin: float = 0.0) -> bool:
        """Whether object ``i``'s centre is inside the workspace (grown by ``margin``)."""
        x, y = self.pose(i)[:2]
        (x0, x1), (y0, y1) = self.config.workspace_x, self.config.workspace_y
        return bool(x0 - margin <= x <= x1 + margin and y0 - margin <= y <= y1 + margin and
                    self.pose(i)[2] > -0.05)

    def speeds(self) -> np.ndarray:
        """Largest linear / angular speed per object, (N,)."""
        if not len(self):
            return np.zeros(0)
        v = np.stack([self.data.qvel[a:a + 6] for a in self._dadr])
        return np.abs(v).max(axis=1)

    def step(self, n: int = 1) -> None:
        """Advance physics ``n`` steps."""
        mujoco.mj_step(self.model, self.data, nstep=n)
        self.sim_steps += n

    def settle(self, max_s: float | None = None) -> int:
        """Step until every object is at rest (or ``max_s`` of sim time); returns steps taken."""
        max_steps = int((max_s or self.config.settle_max_s) / self.config.timestep)
        taken = 0
        while taken < max_steps:
            self.step(10)
            taken += 10
            if taken >= 30 and (not len(self) or self.speeds().max() < self.config.settle_speed):
                break
        return taken

    def warnings(self) -> dict[str, int]:
        """MuJoCo warnings raised so far (name -> count), empty when there were none."""
        return {mujoco.mjtWarning(k).name: int(w.number)
                for k, w in enumerate(self.data.warning) if w.number > 0}

    # ------------------------------------------------------------------ rays
    def ray_down(self, x: float, y: float, exclude_body: int = -1) -> tuple[float, int]:
        """Cast a ray straight down at (x, y): (height of the first surface hit, geom id or -1).

        Visual marks and the tools are ignored; the table is included.
        """
        group = np.array([1, 1, 1, 0, 0, 0], dtype=np.uint8)
        geomid = np.array([-1], dtype=np.int32)
        top = 1.0
        dist = mujoco.mj_ray(self.model, self.data, np.array([x, y, top]), np.array([0.0, 0.0, -1.0]),
                             group, 1, exclude_body, geomid)
        if dist < 0:
            return -1.0, -1
        return top - dist, int(geomid[0])

    # ------------------------------------------------------------------ cameras / images
    @property
    def renderer(self) -> ModelRenderer:
        if self._renderer is None:
            c = self.config
            self._renderer = ModelRenderer(self.model, c.image_height, c.image_width, c.fancy_rendering)
        return self._renderer

    def _cam_id(self, camera: str) -> int:
        if camera not in CAMERAS:
            raise ValueError(f"unknown camera {camera!r}; valid: {list(CAMERAS)}")
        return self.model.camera(camera).id

    def camera(self, camera: str) -> CameraModel:
        """The pinhole model of ``camera`` ("top" or "front")."""
        cid = self._cam_id(camera)
        return CameraModel(self.data.cam_xpos[cid].copy(), self.data.cam_xmat[cid].reshape(3, 3).copy(),
                           float(self.model.cam_fovy[cid]), self.config.image_width,
                           self.config.image_height)

    def render(self, camera: str) -> np.ndarray:
        """RGB image (H, W, 3) uint8 from ``camera``."""
        return self.renderer.rgb(self.data, self._cam_id(camera))

    def segmentation(self, camera: str) -> np.ndarray:
        """(H, W) int32 object index per pixel: -1 for table / background / tools."""
        geoms = self.renderer.geom_ids(self.data, self._cam_id(camera))
        lut = np.concatenate([self.geom_object, [-1]])
        return lut[np.where(geoms < 0, len(lut) - 1, geoms)]

    def boxes(self, camera: str, objects: list[int] | None = None) -> np.ndarray:
        """(N, 4) amodal ground-truth boxes [x1, y1, x2, y2] in pixels, clipped to the image.

        An object wholly outside the image gets NaNs.
        """
        cam = self.camera(camera)
        idx = range(len(self)) if objects is None else objects
        out = np.full((len(list(idx)), 4), np.nan)
        W, H = self.config.image_width, self.config.image_height
        for row, i in enumerate(idx):
            uv = cam.project(self.surface_points(i))
            x1, y1 = uv.min(axis=0)
            x2, y2 = uv.max(axis=0)
            if x2 <= 0 or y2 <= 0 or x1 >= W or y1 >= H:
                continue
            out[row] = [max(0, x1), max(0, y1), min(W, x2), min(H, y2)]
        return out

    def render_alone(self, indices: list[int], camera: str = "top") -> np.ndarray:
        """RGB image showing only the given objects (others moved out of view, then restored).

        Prompt assets of kind "object" are made this way.
        """
        qpos = self.data.qpos.copy()
        for i in range(len(self)):
            if i not in indices:
                a = self._qadr[i]
                self.data.qpos[a:a + 3] = [-5.0 - i, 5.0, 0.0]
        mujoco.mj_forward(self.model, self.data)
        img = self.render(camera)
        self.data.qpos[:] = qpos
        mujoco.mj_forward(self.model, self.data)
        return img

    def close(self) -> None:
        """Release the renderer (GPU memory)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
