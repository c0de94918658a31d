"""Motion primitives: suction pick-and-place (with a yaw change) and spatula push / sweep.

Both follow VIMA-Bench's primitives. Pick-place: the suction cup descends at the pick point
until it touches a surface (a ray cast down over the cup's disc), turns suction on if an object
is there, lifts 0.3 m, moves above the place point while turning by ``rotation``, descends until
the carried object touches what is below it, releases, and physics settles the scene. The
carried object follows the cup rigidly (ideal suction), so transport is kinematic; everything
else - resting, stacking, falling into a bowl, pushing - is simulated. A tethered object (a
rope's bead, ``World.tethered``) is carried through the physics instead, step by step at
``DRAG_SPEED``, so that the rest of its rope follows.

Push: the spatula (a 10 cm blade, perpendicular to the motion) is lowered at ``start`` and
driven to ``end`` through the physics, pushing what it meets.

Every input is validated: a malformed or out-of-workspace action returns a failed
:class:`PrimitiveResult` with the reason, and nothing moves.

Example:
    >>> from pipelines.sim.world import SPATULA_PARK, SUCTION_PARK, World, ObjectInstance
    >>> from pipelines.sim.effectors import pick_place
    >>> w = World([ObjectInstance("block", "red", x=0.4, y=0.2), ObjectInstance("bowl", "blue", x=0.6, y=-0.2)])
    >>> _ = w.settle()
    >>> r = pick_place(w, (0.4, 0.2), (0.6, -0.2))
    >>> r.ok, r.picked
    (True, 0)
    >>> bool(abs(w.pose(0)[0] - 0.6) < 0.01 and abs(w.pose(0)[1] + 0.2) < 0.01)
    True
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from pipelines.sim.world import SPATULA_PARK, SUCTION_PARK, World

FrameCallback = Callable[[World, str], None]  # (world, phase) -> None, called at `fps` of motion time

SUCTION_RADIUS = 0.012
LIFT_HEIGHT = 0.3
CUP_SPEED = 1.0  # m/s of the kinematic suction motion (sets how many video frames a move has)
PUSH_SPEED = 0.25  # m/s of the spatula
DRAG_SPEED = 0.5  # m/s of the suction cup carrying a tethered object (a rope's bead) through the physics
SPATULA_HALF_HEIGHT = 0.02
LANDING_GRID = 10  # rays per side over the carried object's footprint to find where it lands


@dataclass(frozen=True)
class PrimitiveResult:
    """What one primitive did: ``ok`` False only for an invalid action (``reason`` says why)."""

    ok: bool
    reason: str = ""
    picked: int | None = None  # object index carried by the suction cup, if any
    sim_steps: int = 0


def _xy(value, name: str) -> tuple[float, float] | str:
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        return f"{name} must be two numbers (x, y), got {value!r}"
    if arr.shape != (2,):
        return f"{name} must be two numbers (x, y), got shape {arr.shape}"
    if not np.all(np.isfinite(arr)):
        return f"{name} is not finite: {arr.tolist()}"
    return float(arr[0]), float(arr[1])


def validate_point(world: World, value, name: str) -> tuple[float, float] | str:
    """(x, y) if ``value`` is a finite point inside the workspace, else the reason it is not."""
    p = _xy(value, name)
    if isinstance(p, str):
        return p
    (x0, x1), (y0, y1) = world.config.workspace_x, world.config.workspace_y
    if not (x0 <= p[0] <= x1 and y0 <= p[1] <= y1):
        return (f"{name} {p[0]:.3f}, {p[1]:.3f} is outside the workspace "
                f"x in [{x0}, {x1}], y in [{y0}, {y1}]")
    return p


def _yaw_quat(yaw: float) -> np.ndarray:
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def _disc(x: float, y: float, r: float, n: int = 6) -> list[tuple[float, float]]:
    return [(x, y)] + [(x + r * math.cos(2 * math.pi * k / n), y + r * math.sin(2 * math.pi * k / n))
                       for k in range(n)]


class _Motion:
    """Emits frames at ``fps`` of motion time while a tool moves along straight segments."""

    def __init__(self, world: World, on_frame: FrameCallback | None, fps: float):
        self.world, self.on_frame, self.dt = world, on_frame, 1.0 / fps if fps > 0 else 0.0
        self.clock = 0.0

    def advance(self, seconds: float, phase: str) -> None:
        if self.on_frame is None or self.dt <= 0:
            return
        self.clock += seconds
        while self.clock >= self.dt:
            self.clock -= self.dt
            self.on_frame(self.world, phase)


def pick_place(world: World, pick: Sequence[float], place: Sequence[float], rotation: float = 0.0,
               on_frame: FrameCallback | None = None, fps: float = 10.0,
               lift: float = LIFT_HEIGHT) -> PrimitiveResult:
    """Suction pick at ``pick`` (x, y), place at ``place`` with the object turned by ``rotation`` rad.

    The carried object keeps its offset from the cup: it moves by ``place - pick``.
    Picking where no object is under the cup is a valid action that moves nothing.
    ``lift`` is the transport height above the pick surface (0.3 m as VIMA-Bench; ravens'
    rope task drags at a few centimetres, as CLIPort's primitive does for deformables).
    """
    if not (isinstance(lift, int | float) and math.isfinite(lift) and 0.005 <= lift <= 0.5):
        return PrimitiveResult(False, f"lift height must be in [0.005, 0.5] m, got {lift!r}")
    p0 = validate_point(world, pick, "pick")
    if isinstance(p0, str):
        return PrimitiveResult(False, p0)
    p1 = validate_point(world, place, "place")
    if isinstance(p1, str):
        return PrimitiveResult(False, p1)
    try:
        rot = float(rotation)
    except (TypeError, ValueError):
        return PrimitiveResult(False, f"rotation must be a number (radians), got {rotation!r}")
    if not math.isfinite(rot):
        return PrimitiveResult(False, f"rotation is not finite: {rot}")
    m, d = world.model, world.data
    motion = _Motion(world, on_frame, fps)
    cup = world.suction_mocap
    steps0 = world.sim_steps

    # touch down: highest surface under the cup's disc
    best_z, best_obj = -1.0, -1
    for x, y in _disc(*p0, SUCTION_RADIUS):
        z, g = world.ray_down(x, y)
        if z > best_z:
            best_z, best_obj = z, (world.geom_object[g] if g >= 0 else -1)
    start = d.mocap_pos[cup].copy()
    touch = np.array([p0[0], p0[1], max(best_z, 0.0)])
    _move_cup(world, motion, start, touch + [0, 0, lift], "approach")
    _move_cup(world, motion, touch + [0, 0, lift], touch, "descend")
    if best_obj < 0:
        _move_cup(world, motion, touch, touch + [0, 0, lift], "lift")
        _park_cup(world)
        return PrimitiveResult(True, f"nothing under the suction cup at {p0[0]:.3f}, {p0[1]:.3f}",
                               None, world.sim_steps - steps0)
    i = int(best_obj)
    world.held = i
    a = world._qadr[i]
    obj_pos0 = d.qpos[a:a + 3].copy()
    obj_quat0 = d.qpos[a + 3:a + 7].copy()
    offset = obj_pos0 - touch  # object origin relative to the cup tip

    def carry(cup_pos: np.ndarray, turned: float) -> None:
        c, s = math.cos(turned), math.sin(turned)
        off = np.array([c * offset[0] - s * offset[1], s * offset[0] + c * offset[1], offset[2]])
        d.qpos[a:a + 3] = cup_pos + off
        d.qpos[a + 3:a + 7] = _quat_mul(_yaw_quat(turned), obj_quat0)
        d.qvel[world._dadr[i]:world._dadr[i] + 6] = 0

    lifted = touch + [0, 0, lift]
    # a tethered object (a rope's bead) drags the rest of its chain: carried through the physics
    move = _drag_cup if world.tethered(i) else _move_cup
    move(world, motion, touch, lifted, "lift", carry=lambda p, f: carry(p, 0.0))
    # the carried object's lowest point relative to the cup tip, after turning
    carry(lifted, rot)
    mujoco.mj_forward(m, d)
    aabb = world.world_aabb(i)
    below = aabb[0, 2] - lifted[2]
    # where the object will be: sample its footprint at the target for the landing height
    target_tip = np.array([p1[0], p1[1], lifted[2]])
    shift = target_tip[:2] - lifted[:2]
    # a dense grid: thin arms of the object below (cross, flower) must not slip between samples
    xs = np.linspace(aabb[0, 0], aabb[1, 0], LANDING_GRID) + shift[0]
    ys = np.linspace(aabb[0, 1], aabb[1, 1], LANDING_GRID) + shift[1]
    pts = world.surface_points(i)[:, :2] + shift
    land = 0.0
    body = world.body_id(i)
    for x, y in [(x, y) for x in xs for y in ys] + [tuple(p) for p in pts]:
        if _inside_hull(world, i, x - shift[0], y - shift[1]):
            z, _ = world.ray_down(x, y, exclude_body=body)
            land = max(land, z)
    drop = np.array([p1[0], p1[1], land - below + 0.002])
    move(world, motion, lifted, target_tip, "move", carry=lambda p, f: carry(p, rot * f))
    move(world, motion, target_tip, drop, "place", carry=lambda p, f: carry(p, rot))
    world.held = None
    _move_cup(world, motion, drop, drop + [0, 0, lift], "retreat", settle_each=True)
    world.settle()
    _park_cup(world)
    return PrimitiveResult(True, "", i, world.sim_steps - steps0)


def _inside_hull(world: World, i: int, x: float, y: float) -> bool:
    """Whether (x, y) lies over object ``i`` (a ray down hits it); samples off the object are
    skipped so that landing heights come from what is under the object itself."""
    z, g = world.ray_down(x, y)
    return g >= 0 and world.geom_object[g] == i


def _move_cup(world: World, motion: _Motion, a: np.ndarray, b: np.ndarray, phase: str,
              carry: Callable[[np.ndarray, float], None] | None = None,
              settle_each: bool = False) -> None:
    """Move the suction cup from a to b (kinematically), emitting frames along the way."""
    d = world.data
    dist = float(np.linalg.norm(b - a))
    duration = dist / CUP_SPEED
    n = max(1, int(math.ceil(dist / 0.02)))  # a waypoint every 2 cm
    for k in range(1, n + 1):
        f = k / n
        p = a + (b - a) * f
        d.mocap_pos[world.suction_mocap] = p
        if carry is not None:
            carry(p, f)
        if settle_each:
            world.step(max(1, int(duration / n / world.config.timestep)))
        elif motion.on_frame is not None:
            mujoco.mj_forward(world.model, d)
        motion.advance(duration / n, phase)
    if carry is not None:
        mujoco.mj_forward(world.model, d)


def _drag_cup(world: World, motion: _Motion, a: np.ndarray, b: np.ndarray, phase: str,
              carry: Callable[[np.ndarray, float], None]) -> None:
    """Move the cup and its carried object from a to b at ``DRAG_SPEED``, one physics step at a
    time: the object is placed kinematically (moving at the cup's velocity) before every step, so
    what is tethered to it follows through the simulation."""
    d, i = world.data, world.held
    dt = world.config.timestep
    dist = float(np.linalg.norm(b - a))
    n = max(1, int(math.ceil(dist / DRAG_SPEED / dt)))
    vel = (b - a) / (n * dt)
    for k in range(1, n + 1):
        p = a + (b - a) * (k / n)
        d.mocap_pos[world.suction_mocap] = p
        carry(p, k / n)
        d.qvel[world._dadr[i]:world._dadr[i] + 3] = vel
        world.step(1)
        motion.advance(dt, phase)
    carry(b, 1.0)
    mujoco.mj_forward(world.model, d)


def _park_cup(world: World) -> None:
    world.data.mocap_pos[world.suction_mocap] = SUCTION_PARK
    mujoco.mj_forward(world.model, world.data)


def push(world: World, start: Sequence[float], end: Sequence[float],
         on_frame: FrameCallback | None = None, fps: float = 10.0) -> PrimitiveResult:
    """Spatula push from ``start`` to ``end`` (x, y), blade perpendicular to the motion."""
    p0 = validate_point(world, start, "start")
    if isinstance(p0, str):
        return PrimitiveResult(False, p0)
    p1 = validate_point(world, end, "end")
    if isinstance(p1, str):
        return PrimitiveResult(False, p1)
    vec = np.array(p1) - np.array(p0)
    length = float(np.linalg.norm(vec))
    if length < 1e-4:
        return PrimitiveResult(False, "push start and end are the same point")
    m, d = world.model, world.data
    motion = _Motion(world, on_frame, fps)
    sp = world.spatula_mocap
    steps0 = world.sim_steps
    yaw = math.atan2(vec[1], vec[0])
    d.mocap_quat[sp] = _yaw_quat(yaw)
    z = 0.0015
    d.mocap_pos[sp] = [p0[0], p0[1], z + 0.25]
    mujoco.mj_forward(m, d)
    motion.advance(0.25, "approach")
    # lower onto the table at the start point
    for k in range(1, 26):
        d.mocap_pos[sp] = [p0[0], p0[1], z + 0.25 * (1 - k / 25)]
        world.step(10)
        motion.advance(10 * world.config.timestep, "descend")
    n = max(1, int(length / PUSH_SPEED / world.config.timestep))
    per = 5
    for k in range(0, n + 1, per):
        f = min(1.0, k / n)
        d.mocap_pos[sp] = [p0[0] + vec[0] * f, p0[1] + vec[1] * f, z]
        world.step(per)
        motion.advance(per * world.config.timestep, "push")
    for k in range(1, 11):
        d.mocap_pos[sp] = [p1[0], p1[1], z + 0.2 * k / 10]
        world.step(5)
        motion.advance(5 * world.config.timestep, "retreat")
    d.mocap_pos[sp] = SPATULA_PARK
    world.settle()
    return PrimitiveResult(True, "", None, world.sim_steps - steps0)
