"""The ravens suite: samplers, partial-credit scores on hand-made scenes, oracles, sub-goal plans."""

import math

import gymnasium as gym
import numpy as np
import pytest

from pipelines.agents.oracle import OracleAgent
from pipelines.datasets.demos import record_oracle_episode
from pipelines.tasks import get_task, load_suite, task_names
from pipelines.tasks.env import TabletopEnv

SUITE = load_suite("ravens")
TASKS = task_names("ravens")
RIGID = ["packing_shapes", "put_block_in_bowl", "stack_block_pyramid", "towers_of_hanoi", "assembling_kits"]


def _env(task, split="seen", seed=100000):
    env = TabletopEnv("ravens", task, split, segmentation=False, render_assets=False)
    env.reset(seed=seed)
    return env


def test_the_seven_tasks_and_two_splits_are_registered():
    assert TASKS == ["packing_shapes", "put_block_in_bowl", "stack_block_pyramid", "towers_of_hanoi",
                     "assembling_kits", "separating_piles", "align_rope"]
    assert SUITE.level_names() == ["seen", "unseen"] and SUITE.scoring == "partial_credit"
    assert {"orange", "purple", "pink", "white"} & set(SUITE.level("seen").dragged_textures) == set()
    assert {"orange", "purple", "pink", "white"} <= set(SUITE.level("unseen").dragged_textures)
    for t in TASKS:
        assert f"ravens/{t}-v0" in gym.registry
    env = gym.make("ravens/stack-block-pyramid-v0", level="seen")  # CLIPort's spelling works too
    assert env.unwrapped.task.name == "stack_block_pyramid"
    env.close()


@pytest.mark.parametrize("task", TASKS)
def test_sampler_is_deterministic_and_plans_its_subgoals(task):
    t = get_task("ravens", task)
    a = t.sample(SUITE.level("unseen"), 7).summary()
    b = t.sample(SUITE.level("unseen"), 7).summary()
    assert a == b and a != t.sample(SUITE.level("unseen"), 8).summary()
    ep = t.sample(SUITE.level("seen"), 3)
    assert ep.horizon >= 1.5 * ep.n_oracle_steps and ep.horizon >= min(t.max_steps, ep.horizon)
    assert ep.prompt == ep.text_prompt and ep.prompt and not ep.assets
    assert ep.subgoals and all(g["text"] and g["positive"] != g["negative"] for g in ep.subgoals)
    for g in ep.subgoals:
        assert all(0 <= i < len(ep.objects) for i in g["object_indices"])


@pytest.mark.parametrize("task", RIGID)
@pytest.mark.parametrize("split", ["seen", "unseen"])
def test_oracle_solves_one_episode(task, split):
    env = _env(task, split, 100003)
    res = OracleAgent().run_episode(env, *env.reset(seed=100003))
    env.close()
    assert res.success and res.score == 1.0 and res.outcome == "success", res


def test_unseen_split_uses_the_evaluation_colours():
    ep = get_task("ravens", "stack_block_pyramid").sample(SUITE.level("unseen"), 1)
    colours = {o.texture for o in ep.objects if o.shape == "block"}
    assert len(colours) == 6 and colours <= set(SUITE.level("unseen").dragged_textures)


def test_packing_scores_only_the_named_shape_in_the_box():
    env = _env("packing_shapes")
    p, w = env.episode.params, env.world
    bx, by = env.state.xy(p["box_idx"])
    assert env.task.score(env.state) == 0.0
    other = next(i for i, o in enumerate(env.episode.objects) if o.meta["role"] == "distractor")
    w.set_pose(other, bx, by, 0.0, z=0.01)
    assert env.task.score(env.state) == 0.0
    w.set_pose(p["target_idx"], bx + 0.03, by - 0.03, 0.0, z=0.01)
    assert env.task.score(env.state) == 1.0
    env.close()


def test_block_in_bowl_counts_each_target_bowl_once():
    for seed in range(100000, 100050):  # an episode with at least two target bowls
        env = _env("put_block_in_bowl", seed=seed)
        if len(env.episode.params["bowl_indices"]) >= 2:
            break
        env.close()
    p, w = env.episode.params, env.world
    n = len(p["bowl_indices"])
    b0, b1 = p["block_indices"][:2]
    bowl = p["bowl_indices"][0]
    x, y = env.state.xy(bowl)
    w.set_pose(b0, x, y, 0.0, z=0.01)
    assert env.task.score(env.state) == pytest.approx(1 / n)
    w.set_pose(b1, x + 0.02, y, 0.0, z=0.01)  # a second block in the same bowl adds nothing
    assert env.task.score(env.state) == pytest.approx(1 / n)
    x2, y2 = env.state.xy(p["bowl_indices"][1])
    w.set_pose(b1, x2, y2, 0.0, z=0.01)
    assert env.task.score(env.state) == pytest.approx(2 / n)
    env.close()


def test_pyramid_scores_a_sixth_per_block_at_its_place():
    env = _env("stack_block_pyramid")
    task, state = env.task, env.state
    blocks = env.episode.params["block_indices"]
    for i, (x, y, z) in list(zip(blocks, task.targets(state), strict=True))[:3]:
        state.world.set_pose(i, x, y, state.world.pose(env.episode.params["stand_idx"])[3], z=z)
    assert task.score(state) == pytest.approx(0.5)
    x, y, z = task.targets(state)[5]  # the top block hovering where the middle row should be is no place
    state.world.set_pose(blocks[5], x, y, 0.0, z=z - 0.03)
    assert task.score(state) == pytest.approx(0.5)
    env.close()


def test_hanoi_progress_follows_the_optimal_solution_only():
    from pipelines.tasks.ravens.hanoi import hanoi_moves

    env = _env("towers_of_hanoi")
    task, state, p = env.task, env.state, env.episode.params
    pegs = task.pegs(state)
    small = p["disk_indices"][2]
    first_disk, first_peg = hanoi_moves(3, p["src"], p["dst"])[0]
    assert first_disk == 2
    wrong = 3 - p["src"] - first_peg
    state.world.set_pose(small, *pegs[wrong], 0.0, z=0.02)
    assert task.score(state) == 0.0  # a legal move off the optimal path earns nothing
    state.world.set_pose(small, *pegs[first_peg], 0.0, z=0.02)
    assert task.score(state) == pytest.approx(1 / 7)
    state.world.set_pose(small, *pegs[p["src"]], 0.0, z=0.05)  # undoing it keeps the credit earned
    assert task.score(state) == pytest.approx(1 / 7)
    env.close()


def test_kits_need_the_holes_angle():
    from pipelines.sim.shapes import get_shape

    env = _env("assembling_kits", seed=100002)
    p, w = env.episode.params, env.world
    k = next(k for k, i in enumerate(p["shape_indices"]) if get_shape(env.episode.objects[i].shape).symmetry >= 90)
    i, h = p["shape_indices"][k], p["hole_indices"][k]
    hx, hy, _, hyaw = w.pose(h)
    w.set_pose(i, hx, hy, hyaw + math.radians(40), z=0.003)
    assert env.task.score(env.state) == 0.0
    w.set_pose(i, hx, hy, hyaw + math.radians(5), z=0.003)
    assert env.task.score(env.state) == pytest.approx(0.2)
    env.close()


def test_a_failed_step_keeps_partial_credit_until_the_horizon():
    env = TabletopEnv("ravens", "towers_of_hanoi", "seen", segmentation=False, render_assets=False)
    env.reset(seed=100001)
    empty = (0.27, 0.48)  # a corner far from the stand: picking there moves nothing
    gen = env.task.oracle(env.state)
    _, _, _, _, info = env.step(next(gen))
    assert info["score"] == pytest.approx(1 / 7) and info["outcome"] == "ongoing"
    for _ in range(env.episode.horizon - 2):
        _, _, term, trunc, info = env.step({"primitive": "pick_place", "pose0": empty, "pose1": empty})
    _, _, term, trunc, info = env.step({"primitive": "pick_place", "pose0": empty, "pose1": empty})
    assert trunc and info["outcome"] == "timeout" and info["score"] == pytest.approx(1 / 7)
    env.close()


def test_demos_carry_the_experts_sub_instructions():
    env = TabletopEnv("ravens", "stack_block_pyramid", "seen", segmentation=False, render_assets=False)
    ep = record_oracle_episode(env, 5)
    env.close()
    plan = env.episode.subgoals
    assert ep.success and [g.text for g in ep.subgoals] == [g["text"] for g in plan]
    assert [g.positive for g in ep.subgoals] == [g["positive"] for g in plan]
    labels = np.asarray(ep.labels)
    assert labels[0] == 0 and labels[-1] == 5 and np.all(np.diff(labels) >= 0)
    assert ep.subgoals[3].objects[0].endswith("block")


@pytest.mark.slow
@pytest.mark.parametrize("task", RIGID)
def test_oracle_scores_at_least_099_over_20_seeds_per_split(task):
    for split in SUITE.level_names():
        env = TabletopEnv("ravens", task, split, segmentation=False, render_assets=False)
        scores = [OracleAgent().run_episode(env, *env.reset(seed=s)).score for s in range(100000, 100020)]
        env.close()
        assert np.mean(scores) >= 0.99, (task, split, scores)


def test_demos_stage_records_ravens_into_its_own_lerobot_dataset(tmp_path):
    from pipelines import demos
    from pipelines.config import compose
    from pipelines.datasets.demos import load_demos

    out = tmp_path / "demos_ravens"
    m = demos.run(compose(["suite=ravens", "demos.episodes=1", "demos.tasks=[towers_of_hanoi,put_block_in_bowl]",
                           "demos.levels=[unseen]", f"demos.out_dir={out}", f"demos.metrics={tmp_path / 'm.json'}",
                           "demos.repo_id=local/ravens_demos", "demos.mcap_per_task=0"]))
    assert m["suite"] == "ravens" and m["episodes"] == 2 and m["oracle_success_rate"] == 1.0
    ds, side = load_demos(out / "lerobot", repo_id="local/ravens_demos")
    hanoi = next(e for e in side if e["task"] == "towers_of_hanoi")
    assert hanoi["instruction"].startswith("move the tower from the") and hanoi["level"] == "unseen"
    subs = hanoi["sub_instructions"]
    assert len(subs) == 7 and all(s["text"].startswith("move the ") and s["text"].endswith(" peg") for s in subs)
    # the per-frame task is the sub-instruction being carried out, in the plan's order
    frames = [ds[k] for k in range(len(ds))]
    tasks = [f["task"] for f in frames if int(f["episode_index"]) == hanoi["episode_index"]]
    order = [t for k, t in enumerate(tasks) if k == 0 or t != tasks[k - 1]]
    assert order == [s["text"] for s in subs]
