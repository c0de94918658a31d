"""Tests for ravens' separating_piles and align_rope (pipelines/tasks/ravens/piles.py, rope.py)
and the world's tethers they rely on (pipelines/sim/world.py, effectors.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

import pipelines.tasks  # noqa: F401  (registers the tasks)
from pipelines.agents.oracle import OracleAgent
from pipelines.sim.effectors import pick_place
from pipelines.sim.world import TETHER, ObjectInstance, World, tether_pairs
from pipelines.tasks import get_task, load_suite
from pipelines.tasks.env import TabletopEnv
from pipelines.tasks.ravens import piles as P
from pipelines.tasks.ravens import rope as R
from pipelines.tasks.ravens.base import colour_name

SUITE = load_suite("ravens")
TASKS = ["separating_piles", "align_rope"]
SPLITS = ["seen", "unseen"]


def make_env(task: str, split: str, seed: int) -> TabletopEnv:
    env = TabletopEnv("ravens", task, split, segmentation=False, render_assets=False)
    env.reset(seed=seed)
    return env


def run_oracle(env: TabletopEnv) -> list:
    """Run the oracle to the end of the episode; the actions it took."""
    actions = []
    for a in env.task.oracle(env.state):
        actions.append(a)
        *_, term, trunc, _ = env.step(a)
        if term or trunc:
            break
    return actions


# ------------------------------------------------------------------------------ sampling
@pytest.mark.parametrize("task", TASKS)
def test_same_seed_same_episode(task: str) -> None:
    t, lv = get_task("ravens", task), SUITE.level("unseen")
    a, b, c = (t.sample(lv, s).summary() for s in (7, 7, 8))
    assert a == b
    assert a != c


@pytest.mark.parametrize("split", SPLITS)
def test_piles_episode(split: str) -> None:
    lv = SUITE.level(split)
    for seed in range(5):
        ep = get_task("ravens", "separating_piles").sample(lv, seed)
        p = ep.params
        assert len(p["block_indices"]) == P.N_BLOCKS and ep.end_effector == "spatula" and ep.horizon == 20
        zone, other, block = (ep.objects[i].texture for i in (p["zone_idx"], p["other_zone_idx"],
                                                                p["block_indices"][0]))
        assert len({zone, other, block}) == 3 and {zone, other, block} <= set(lv.dragged_textures)
        assert ep.prompt == f"push the pile of {colour_name(block)} blocks into the {colour_name(zone)} square"
        assert [g["kind"] for g in ep.subgoals] == ["sweep_into"]
        assert sorted(ep.subgoals[0]["object_indices"]) == sorted([*p["block_indices"], p["zone_idx"]])


@pytest.mark.parametrize("split", SPLITS)
def test_rope_episode(split: str) -> None:
    lv = SUITE.level(split)
    for seed in range(5):
        ep = get_task("ravens", "align_rope").sample(lv, seed)
        p = ep.params
        links = [ep.objects[i].meta[TETHER] for i in p["bead_indices"]]
        assert links == [("rope", k) for k in range(R.N_BEADS)]  # bead_indices survive the shuffle in order
        assert {p["first_end_idx"], p["second_end_idx"]} == {p["bead_indices"][0], p["bead_indices"][-1]}
        assert ep.prompt.startswith("align the rope from the ") and ep.prompt.endswith(" corner of the square")
        assert [g["object_indices"][0] for g in ep.subgoals[:2]] == [p["first_end_idx"], p["second_end_idx"]]


def test_rope_corner_names_follow_the_top_camera() -> None:
    # image up = +x, image left = +y
    assert R.corner_name(0.1, 0.1) == "top left"
    assert R.corner_name(-0.1, -0.1) == "bottom right"
    env = make_env("align_rope", "seen", 3)
    a, b = env.task.segment(env.state)
    sx, sy = env.state.xy(env.episode.params["square_idx"])
    first, second = env.episode.prompt.removeprefix("align the rope from the ").split(" corner to the ")
    assert first == R.corner_name(a[0] - sx, a[1] - sy)
    assert second.removesuffix(" corner of the square") == R.corner_name(b[0] - sx, b[1] - sy)
    env.close()


# ------------------------------------------------------------------------------ scores
@pytest.mark.parametrize("split", SPLITS)
def test_piles_score_rule(split: str) -> None:
    env = make_env("separating_piles", split, 11)
    st, p = env.state, env.episode.params
    task = env.task
    assert task.score(st) == 0.0  # the pile starts outside both zones
    blocks = p["block_indices"]

    def into(zone: int, which: list[int]) -> None:
        x, y, _, yaw = st.world.pose(zone)
        for k, i in enumerate(which):  # a grid inside the zone, in its frame
            u, v = (k % 8 - 3.5) * 0.02, (k // 8 - 3.5) * 0.02
            st.world.set_pose(i, x + math.cos(yaw) * u - math.sin(yaw) * v,
                              y + math.sin(yaw) * u + math.cos(yaw) * v, 0.0)

    into(p["other_zone_idx"], blocks)
    assert task.score(st) == 0.0  # the other zone earns nothing
    into(p["zone_idx"], blocks[: len(blocks) // 2])
    assert task.score(st) == pytest.approx(0.5)
    into(p["zone_idx"], blocks)
    assert task.score(st) == 1.0
    assert task.judge(st).status == "success"
    env.close()


@pytest.mark.parametrize("split", SPLITS)
def test_rope_score_rule(split: str) -> None:
    env = make_env("align_rope", split, 5)
    st, task = env.state, env.task
    beads = env.episode.params["bead_indices"]
    assert task.score(st) == 0.0  # the rope starts off the named side
    a, b = task.segment(st)
    u = (b - a) / np.linalg.norm(b - a)
    normal = np.array([-u[1], u[0]])
    spots = [a + (b - a) * (k + 0.5) / len(beads) for k in range(len(beads))]
    for i, q in zip(beads, spots, strict=True):
        st.world.set_pose(i, *q, 0.0)
    assert task.score(st) == 1.0
    for i, q in list(zip(beads, spots, strict=True))[::2]:  # every other bead 5 cm off the side
        st.world.set_pose(i, *(q + 0.05 * normal), 0.0)
    assert task.score(st) == pytest.approx(0.5)
    for i in beads:  # near the side's line but beyond its second corner
        st.world.set_pose(i, *(b + 0.05 * u), 0.0)
    assert task.score(st) == 0.0
    env.close()


# ------------------------------------------------------------------------------ oracles
@pytest.mark.parametrize("task", TASKS)
@pytest.mark.parametrize("split", SPLITS)
def test_oracle_solves_one_seed(task: str, split: str) -> None:
    env = make_env(task, split, 100000)
    actions = run_oracle(env)
    assert env.last_info["score"] >= 0.95, env.last_info
    assert env.world.warnings() == {}
    n_goals = len(env.episode.subgoals)
    assert all(a.subgoal is not None and 0 <= a.subgoal < n_goals for a in actions)
    assert [a.subgoal for a in actions] == sorted(a.subgoal for a in actions)  # the plan's order
    prim = "push" if task == "separating_piles" else "pick_place"
    assert {a.primitive for a in actions} == {prim}
    env.close()


def test_rope_stays_connected_after_a_drag() -> None:
    env = make_env("align_rope", "seen", 2)
    w = env.world
    end = env.episode.params["first_end_idx"]
    start = w.pose(end)[:2].copy()
    # drag the end 0.2 m toward the workspace centre: the rest of the rope follows it
    way = np.array(w.config.workspace_centre) - start
    goal = start + 0.2 * way / np.linalg.norm(way)
    res = pick_place(w, start, goal, lift=env.task.lift_height)
    assert res.ok and res.picked == end
    assert np.linalg.norm(w.pose(end)[:2] - goal) < 0.01
    gaps = [np.linalg.norm(w.pose(i)[:3] - w.pose(j)[:3]) for i, j in w.tethers]
    assert len(gaps) == R.N_BEADS - 1
    assert max(gaps) < R.SPACING + 0.003, gaps
    moved = [np.linalg.norm(w.pose(i)[:2] - env.state.initial_poses[i][:2]) for i in env.episode.params["bead_indices"]]
    assert np.median(moved) > 0.05  # the rope came along, not just the end
    env.close()


# ------------------------------------------------------------------------------ tethers
def test_tethers_join_chains_in_link_order() -> None:
    beads = [ObjectInstance("bead", "red", x=0.4 + 0.013 * k, y=0.0, meta={TETHER: ("r", k)}) for k in range(4)]
    objs = [beads[2], ObjectInstance("block", "blue", x=0.6, y=0.3), beads[0], beads[3], beads[1]]
    assert tether_pairs(objs) == [(2, 4), (4, 0), (0, 3)]
    w = World(objs)
    assert w.xml.count("<connect ") == 3 and w.tethered(0) and not w.tethered(1)
    with pytest.raises(ValueError, match="repeated links"):
        tether_pairs([ObjectInstance("bead", "red", meta={TETHER: ("r", 0)}),
                      ObjectInstance("bead", "red", x=0.6, meta={TETHER: ("r", 0)})])


def test_world_without_tethers_is_unchanged() -> None:
    w = World([ObjectInstance("block", "red", x=0.4), ObjectInstance("bowl", "blue", x=0.6, y=0.2)])
    assert w.tethers == [] and "<equality" not in w.xml and "armature" not in w.xml
    assert w.xml.count("<freejoint ") == 2
    assert w.xml.rstrip().endswith("</worldbody>\n</mujoco>")


# ------------------------------------------------------------------------------ slow
@pytest.mark.slow
@pytest.mark.parametrize("task", TASKS)
@pytest.mark.parametrize("split", SPLITS)
def test_oracle_mean_score_over_20_seeds(task: str, split: str) -> None:
    env = TabletopEnv("ravens", task, split, segmentation=False, render_assets=True)
    scores = []
    for seed in range(100000, 100020):
        OracleAgent().run_episode(env, *env.reset(seed=seed))
        scores.append(env.last_info["score"])
    env.close()
    assert np.mean(scores) >= 0.95, scores
