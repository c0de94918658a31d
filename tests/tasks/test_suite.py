"""Suite-wide rules: 17 tasks, levels, determinism, shuffled order, horizons, bad names."""

import gymnasium as gym
import numpy as np
import pytest

import pipelines.tasks  # noqa: F401 - registers the environments
from pipelines.tasks import get_task, load_suite, task_names
from pipelines.tasks.env import TabletopEnv
from pipelines.tasks.vima import TASK_ORDER

SUITE = load_suite("vima")
PAIRS = SUITE.pairs()


def test_all_17_tasks_registered_in_benchmark_order():
    assert task_names("vima") == TASK_ORDER
    assert len(TASK_ORDER) == 17
    for t in TASK_ORDER:
        assert f"vima/{t}-v0" in gym.registry


def test_level_membership_follows_benchmark():
    lv = SUITE.levels
    l4 = {"sweep_without_touching", "novel_adj_and_noun", "follow_motion", "same_texture"}
    assert set(lv["L4"].tasks) == l4
    assert len(lv["L1"].tasks) == 13 and len(lv["L2"].tasks) == 13 and len(lv["L3"].tasks) == 12
    assert "sweep_without_exceeding" not in lv["L3"].tasks
    for name in ("L1", "L2", "L3"):
        assert not l4 & set(lv[name].tasks)
    # L3 holds objects and textures out of L1/L2; L2 swaps the L1 texture pools
    assert not set(lv["L3"].dragged_shapes) & set(lv["L1"].dragged_shapes)
    assert not set(lv["L3"].textures) & set(lv["L1"].textures)
    assert lv["L2"].dragged_textures == lv["L1"].base_textures
    assert lv["L2"].base_textures == lv["L1"].dragged_textures


@pytest.mark.parametrize("task,level", PAIRS)
def test_same_seed_same_episode_other_seed_differs(task, level):
    t = get_task("vima", task)
    a = t.sample(SUITE.level(level), 7).summary()
    b = t.sample(SUITE.level(level), 7).summary()
    c = t.sample(SUITE.level(level), 8).summary()
    assert a == b
    assert a != c
    # every placeholder has an asset and the text prompt has none left
    assert "{" not in a["text_prompt"]
    import re

    for ph in re.findall(r"\{(\w+)\}", a["prompt"]):
        assert ph in a["assets"], f"{task}: placeholder {ph} has no asset"
    assert a["horizon"] == t.oracle_steps(t.sample(SUITE.level(level), 7)) + 2


@pytest.mark.parametrize("task", TASK_ORDER)
def test_object_order_is_shuffled(task):
    t = get_task("vima", task)
    level = SUITE.level(SUITE.levels_of(task)[0])
    orders = {tuple(o.meta.get("role") for o in t.sample(level, s).objects) for s in range(12)}
    assert len(orders) > 1, f"{task}: the object order never changes"


def test_reset_seed_alone_determines_the_episode():
    env1 = TabletopEnv("vima", "rotate", "L1")
    env2 = TabletopEnv("vima", "rotate", "L1")
    _, i1 = env1.reset(seed=11)
    env1.reset(seed=3)
    _, i1b = env1.reset(seed=11)
    _, i2 = env2.reset(seed=11)
    assert i1["episode"] == i2["episode"] == i1b["episode"]
    assert np.allclose(env1.world.poses(), env2.world.poses())


def _empty_point(env: TabletopEnv) -> tuple[float, float]:
    """A workspace point at least 0.15 m from every scene object."""
    rng = np.random.default_rng(0)
    w = env.world
    centres = [w.pose(i)[:2] for i in range(len(w)) if w.in_workspace(i)]
    for _ in range(1000):
        p = rng.uniform([0.27, -0.48], [0.73, 0.48])
        if all(np.hypot(*(p - c)) > 0.15 for c in centres):
            return float(p[0]), float(p[1])
    raise AssertionError("no empty point")


@pytest.mark.parametrize("task", TASK_ORDER)
def test_do_nothing_ends_at_the_horizon_as_failure(task):
    env = TabletopEnv("vima", task, SUITE.levels_of(task)[0], render_assets=False, segmentation=False)
    env.reset(seed=5)
    x, y = _empty_point(env)
    prim = "push" if env.episode.end_effector == "spatula" else "pick_place"
    act = {"primitive": prim, "pose0": [x, y], "pose1": [x + (0.01 if prim == "push" else 0.0), y]}
    for _ in range(env.episode.horizon):
        obs, reward, terminated, truncated, info = env.step(act)
        assert info["status"] != "success"
        if terminated or truncated:
            break
    assert truncated and not terminated and info["outcome"] == "timeout"
    assert info["steps"] == env.episode.horizon and reward == 0.0
    env.close()


@pytest.mark.parametrize("bad", [
    {"primitive": "fly", "pose0": [0.5, 0], "pose1": [0.5, 0]},
    {"primitive": "pick_place", "pose0": [0.5, 0]},
    {"primitive": "pick_place", "pose0": [0.5, "a"], "pose1": [0.5, 0]},
    {"primitive": "pick_place", "pose0": [0.5, 0, 1], "pose1": [0.5, 0]},
    {"primitive": "pick_place", "pose0": [0.5, 0], "pose1": [5.0, 0]},
    {"primitive": "pick_place", "pose0": [0.5, 0], "pose1": [0.5, 0], "rotation": float("nan")},
    "pick",
    None,
])
def test_malformed_action_is_a_recorded_failure(bad):
    env = TabletopEnv("vima", "visual_manipulation", "L1", render_assets=False)
    env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(bad)
    assert terminated and info["outcome"] == "execution_failure"
    assert info["reason"].startswith("invalid action")
    assert obs["rgb_top"].shape == (128, 256, 3)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(bad)


def test_unknown_names_list_the_valid_ones():
    with pytest.raises(KeyError, match="valid tasks"):
        get_task("vima", "visual_manipulatoin")
    with pytest.raises(KeyError, match="valid suites"):
        task_names("vimaa")
    with pytest.raises(KeyError, match="valid levels"):
        SUITE.level("L5")
    with pytest.raises(KeyError, match="valid suites"):
        load_suite("nope")
    with pytest.raises(ValueError, match="not in level"):
        TabletopEnv("vima", "follow_motion", "L1")
    with pytest.raises(ValueError, match="not part of level"):
        get_task("vima", "follow_motion").sample(SUITE.level("L1"), 0)


def test_prompt_assets_are_images_of_the_right_objects():
    env = TabletopEnv("vima", "visual_manipulation", "L1")
    obs, info = env.reset(seed=2)
    assets = info["prompt_assets"]
    assert set(assets) == {"dragged", "base"}
    d = env.episode.one("dragged")
    assert assets["dragged"]["objects"][0]["index"] == d
    img = assets["dragged"]["rgb_top"]
    assert img.shape == (128, 256, 3)
    # the object is drawn at the workspace centre on the empty table
    assert (np.abs(img.astype(int) - img[0, 0].astype(int)).sum(axis=2) > 60).any()
    # and the scene is restored afterwards
    assert np.allclose(env.world.poses(), env.state.initial_poses, atol=1e-6)


def test_a_task_must_name_its_suite():
    """No task joins a suite by default: registering one without `suite` fails and names the class."""
    from pipelines.tasks import Task, register

    class Nameless(Task):
        name = "nameless"

    with pytest.raises(ValueError, match="Nameless must set both `suite` and `name`"):
        register(Nameless)
    assert "nameless" not in task_names("vima")


def test_every_suite_package_builds_its_levels_from_config():
    from pipelines.tasks import suites
    from pipelines.tasks.suite import suite_from_config

    assert suites() == ["ravens", "vima"]
    assert load_suite("ravens").level_label == "split" and SUITE.level_label == "level"
    with pytest.raises(KeyError, match="valid suites"):
        suite_from_config({"name": "nope"})
    with pytest.raises(ValueError, match="heldout_shapes names unknown shape 'blob'"):
        suite_from_config({"name": "vima", "heldout_shapes": ["blob"], "levels": {}})
    with pytest.raises(ValueError, match="no splits defined"):
        suite_from_config({"name": "ravens"})
