"""The program API on real episodes: finding objects, acting, prompt assets, errors and docs."""

from __future__ import annotations

import inspect
import math

import gymnasium as gym
import numpy as np
import pytest

import pipelines.tasks  # noqa: F401  (registers the environments)
from pipelines.perception.base import Detection, PerceptionContext
from pipelines.planning.api import ACTION_NAMES, FUNCTIONS, Obj, ProgramAPI, ProgramError, api_docs
from pipelines.planning.run import run_codebase_program, run_on_api
from tests.vima_episodes import GT, BoxesOnly


def xy(env, i: int) -> np.ndarray:
    return env.world.pose(i)[:2]


# ------------------------------------------------------------------ finding objects
def test_locate_select_and_prompt_objects(episode):
    env, api = episode("visual_manipulation", seed=3)
    p = env.episode.params
    dragged, base = api.get_prompt_object("dragged"), api.get_prompt_object("base")
    assert (dragged.id, base.id) == (p["dragged_idx"], p["base_idx"])
    d = env.episode.objects[p["dragged_idx"]]
    assert dragged.name == d.description and np.allclose((dragged.x, dragged.y), xy(env, dragged.id))
    assert [o.id for o in api.locate(d.description)] == [dragged.id]
    assert [o.id for o in api.locate("the " + d.description)] == [dragged.id]
    assert api.locate("purple elephant") == [] and api.locate("") == []
    assert sorted(o.id for o in api.all_objects()) == [0, 1, 2]
    assert all(o.texture == dragged.texture for o in api.select(texture=dragged.texture))
    assert dragged.id in [o.id for o in api.select(texture=dragged.texture, shape=dragged.shape)]
    assert api.select(shape="no such shape") == []
    assert [o.id for o in api.locate("all " + base.shape + "s")] == [base.id]
    assert api.position(dragged) == (dragged.x, dragged.y)
    assert api.yaw(dragged) == pytest.approx(math.degrees(env.world.pose(dragged.id)[3]))
    x1, y1, x2, y2 = api.extent(base)
    assert x1 < base.x < x2 and y1 < base.y < y2
    assert 0.0 <= api.brightness(dragged) <= 1.0
    info = api.prompt_object_info("dragged")
    assert info.id == -1 and info.name == dragged.name


def test_same_texture_and_profile(episode):
    env, api = episode("same_texture", level="L4", seed=1)
    p = env.episode.params
    base = api.get_prompt_object("base")
    assert sorted(o.id for o in api.same_texture_as(base)) == sorted(p["target_indices"])
    env, api = episode("same_shape", seed=2)
    p = env.episode.params
    base = api.get_prompt_object("base")
    assert sorted(o.id for o in api.same_profile_as(base)) == sorted(p["target_indices"])
    assert {o.id for o in api.select(profile=base.profile)} >= set(p["target_indices"])


def test_prompt_scene_rotation_and_compare(episode):
    env, api = episode("rearrange", seed=4)
    p = env.episode.params
    goals = {o.id: pose for o, pose in api.get_prompt_scene("scene")}
    assert sorted(goals) == sorted(p["dragged_indices"])
    for i, g in zip(p["dragged_indices"], p["goals"], strict=True):
        assert np.allclose(goals[i][:2], g[:2])
    with pytest.raises(ProgramError, match="scene"):
        api.get_prompt_object("scene")
    env, api = episode("twist", seed=5)
    assert api.prompt_rotation("before_1", "after_1") == pytest.approx(env.episode.params["angle"], abs=0.01)
    for seed in range(6):
        env, api = episode("novel_adj", seed=seed)
        assert api.prompt_compare("demo_a1", "demo_b1") == env.episode.params["meaning"]


def test_neighbour_is_the_old_grid_neighbour(episode):
    for seed in range(8):
        env, api = episode("manipulate_old_neighbor", seed=seed)
        p = env.episode.params
        dragged = api.get_prompt_object("dragged")
        assert api.neighbour(dragged, p["direction"]).id == p["neighbor_idx"], seed
    with pytest.raises(ProgramError, match="direction"):
        api.neighbour(dragged, "upwards")
    assert api.neighbour(dragged, "up") == api.neighbour(dragged, "north")


# ------------------------------------------------------------------ actions
def test_pick_place_lands_the_centre_on_the_target(episode):
    env, api = episode("visual_manipulation", seed=0)
    dragged, base = api.get_prompt_object("dragged"), api.get_prompt_object("base")
    going = api.pick_place(dragged, base)
    assert not going and api.done and api.last_info["outcome"] == "success"
    assert np.linalg.norm(xy(env, dragged.id) - xy(env, base.id)) < 0.03
    steps = env.state.steps
    assert api.pick_place(dragged, (0.5, 0.0)) is False  # the episode is over: nothing happens
    assert env.state.steps == steps


def test_pick_place_to_a_point_and_restore(episode):
    env, api = episode("rearrange", seed=1)
    obj = api.all_objects()[0]
    start = xy(env, obj.id).copy()
    yaw0 = env.world.pose(obj.id)[3]
    target = api.free_spot(obj, avoid=[obj], margin=0.2)
    assert api.distance(obj, target) >= 0.2
    api.pick_place(obj, target)
    assert np.linalg.norm(xy(env, obj.id) - target) < 0.02
    assert api.original_position(obj) == pytest.approx(tuple(start))
    api.restore(obj)
    assert np.linalg.norm(xy(env, obj.id) - start) < 0.02
    assert abs(math.remainder(env.world.pose(obj.id)[3] - yaw0, 2 * math.pi)) < math.radians(3)


def test_rotate_turns_in_place(episode):
    env, api = episode("rotate", seed=2)
    angle = env.episode.params["angle"]
    dragged = api.get_prompt_object("dragged")
    start = xy(env, dragged.id).copy()
    yaw0 = env.world.pose(dragged.id)[3]
    api.rotate(dragged, angle)
    turned = math.degrees(math.remainder(env.world.pose(dragged.id)[3] - yaw0, 2 * math.pi))
    assert turned == pytest.approx(angle, abs=3)
    assert np.linalg.norm(xy(env, dragged.id) - start) < 0.02
    assert api.last_info["outcome"] == "success"


def test_push_needs_the_spatula(episode):
    env, api = episode("sweep_without_exceeding", seed=0)
    with pytest.raises(ProgramError, match="spatula"):
        api.pick_place(api.all_objects()[0], (0.5, 0.0))
    assert api.push((0.3, 0.0), (0.35, 0.0)) is True
    with pytest.raises(ProgramError, match="same point"):
        api.push((0.3, 0.0), (0.3, 0.0))
    env, api = episode("visual_manipulation", seed=0)
    with pytest.raises(ProgramError, match="suction"):
        api.push((0.3, 0.0), (0.4, 0.0))


# ------------------------------------------------------------------ errors
def test_errors_are_program_errors(episode):
    env, api = episode("visual_manipulation", seed=0)
    dragged = api.get_prompt_object("dragged")
    with pytest.raises(ProgramError, match="no placeholder"):
        api.get_prompt_object("nope")
    with pytest.raises(ProgramError):
        api.get_prompt_object(3)
    with pytest.raises(ProgramError, match="string"):
        api.locate(None)
    with pytest.raises(ProgramError, match="object or an"):
        api.pick_place(dragged, "the bowl")
    with pytest.raises(ProgramError, match="outside the workspace"):
        api.pick_place(dragged, (2.0, 0.0))
    with pytest.raises(ProgramError, match="number"):
        api.rotate(dragged, "ninety")
    with pytest.raises(ProgramError, match="expected an object"):
        api.position((0.5, 0.0))
    with pytest.raises(ProgramError, match="camera"):
        api.get_image("side")
    ghost = dragged._replace(id=99)
    with pytest.raises(ProgramError, match="no longer in view"):
        api.position(ghost)
    assert env.state.steps == 0  # no error took an action


def test_sandbox_reports_program_errors_and_obj_fields(episode):
    env, api = episode("visual_manipulation", seed=0)
    out = run_on_api(api, 'def main():\n    get_prompt_object("nope")\n')
    assert out.status.value == "runtime_error" and "ProgramError" in out.message and "line 2" in out.message
    src = ('def main():\n    o = get_prompt_object("dragged")\n'
           '    print(o.name, o.shape, o.texture, round(o.x, 2), o.profile)\n    return o.id\n')
    out = run_on_api(api, src)
    assert out.ok and out.stdout.startswith(env.episode.objects[env.episode.params["dragged_idx"]].description)
    env, api = episode("visual_manipulation", seed=1)
    src = 'def main():\n    pick_place(get_prompt_object("dragged"), get_prompt_object("base"))\n'
    out = run_codebase_program(env, src, GT)
    assert out.ok and [a["name"] for a in out.actions] == ["pick_place"]


# ------------------------------------------------------------------ a perceptor without object indices
def test_api_works_without_object_indices(episode):
    env, api = episode("visual_manipulation", seed=2, perceptor=BoxesOnly())
    p = env.episode.params
    dragged, base = api.get_prompt_object("dragged"), api.get_prompt_object("base")
    assert dragged.id >= 1000 and dragged.id != base.id
    assert np.linalg.norm(np.array(api.position(dragged)) - xy(env, p["dragged_idx"])) < 0.03
    assert api.locate(dragged.name)[0].id == dragged.id  # tracked: the same id again
    api.pick_place(dragged, base)
    assert api.last_info["outcome"] == "success"


# ------------------------------------------------------------------ repeated reads, small objects
class CountingGT:
    """The ground-truth perceptor, counting the images it is asked about."""

    name = "counting"
    reads_metadata = True

    def __init__(self):
        self.calls = 0

    def locate(self, image, query, context: PerceptionContext) -> list[Detection]:
        self.calls += 1
        return GT.locate(image, query, context)


def test_the_perceptor_is_asked_once_per_query_between_two_actions(episode):
    perceptor = CountingGT()
    env, api = episode("visual_manipulation", seed=2, perceptor=perceptor)
    objs = api.all_objects()
    n = perceptor.calls
    for o in objs:  # a program reads positions over and over between actions
        api.position(o)
        api.distance(o, objs[0])
    assert perceptor.calls == n
    o = objs[0]
    before = np.array(api.position(o))
    goal = (float(before[0]) + 0.08, float(before[1]))
    api.pick_place(o, goal)
    after = np.array(api.position(o))  # read again after the action: where the object is now
    assert perceptor.calls > n
    assert np.linalg.norm(after - xy(env, o.id)) < 1e-6 and np.linalg.norm(after - goal) < 0.02
    again = api.all_objects()
    assert [a.id for a in again] == [a.id for a in api.all_objects()] and again is not api.all_objects()


def rope_api(level: str, seed: int):
    env = gym.make("ravens/align_rope-v0", level=level)
    obs, info = env.reset(seed=seed)
    return env, ProgramAPI(env, GT, obs, info)


@pytest.mark.parametrize("seed", [1, 4])
def test_the_suction_cup_lands_on_the_bead_it_was_sent_for(seed):
    """A rope's beads (6 mm) lie 1 mm apart, so the cup's disc touches a neighbour wherever it comes down:
    the grasp must still be a point where the cup lands on that bead, not a mask edge just off it."""
    env, api = rope_api("seen", seed)
    try:
        beads = [o for o in api.all_objects() if o.shape == "bead"]
        assert len(beads) == 20
        for _ in range(2):  # as laid out, then after a drag has bunched the rope up
            for b in api.chain(beads[0]):
                assert api._cup_lands_on(api._grasp(b)) == b.id, b
            end = api.chain(beads[0])[0]
            api.pick_place(end, (0.5, 0.0))
    finally:
        env.close()


# ------------------------------------------------------------------ docs
def test_docs_list_every_function():
    docs = api_docs()
    public = {n for n, f in inspect.getmembers(ProgramAPI, inspect.isfunction) if not n.startswith("_")}
    assert public - {"namespace"} == set(FUNCTIONS)
    assert set(ACTION_NAMES) <= set(FUNCTIONS)
    for name in FUNCTIONS:
        assert f"def {name}(" in docs, name
        assert inspect.getdoc(getattr(ProgramAPI, name)), name
    assert "def pick_place(obj, target, rotation_deg=0) -> bool:" in docs
    assert "Obj(id, name, shape, texture, x, y, yaw, box, height, profile)" in docs
    assert list(Obj._fields) == ["id", "name", "shape", "texture", "x", "y", "yaw", "box", "height", "profile"]


def test_namespace_is_the_function_list(episode):
    env, api = episode("visual_manipulation")
    ns = api.namespace()
    assert list(ns) == list(FUNCTIONS) and all(callable(f) for f in ns.values())
