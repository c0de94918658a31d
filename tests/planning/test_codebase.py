"""The policy codebase: every program parses, passes the sandbox check, and solves the tasks it names.

Every (program, task) pair of vima runs on the task's first level with the ground-truth perceptor:
2 seeds here, 20 seeds (at least 95 % success) under ``-m slow``. General skills
(``TASKS = []``) run once on a real episode with their instruction filled in. The ravens programs
are sub-skills: each expert sub-instruction of an episode is retrieved (RAMP's retriever over the
whole codebase) and run, and together they must solve the episode.
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import pytest

import pipelines.tasks  # noqa: F401  (registers the environments)
from pipelines.perception import make_perceptor
from pipelines.planning.api import ACTION_NAMES, FUNCTIONS, ProgramAPI
from pipelines.planning.codebase import load_codebase
from pipelines.planning.run import run_on_api
from pipelines.planning.sandbox import check_program, run_program
from pipelines.tasks import load_suite, task_names

ROOT = Path(__file__).resolve().parents[2] / "codebase"
PROGRAMS = load_codebase(ROOT)
BY_ID = {p.id: p for p in PROGRAMS}
VIMA = task_names("vima")
RAVENS = task_names("ravens")
PAIRS = [(p.id, t) for p in PROGRAMS for t in p.tasks if t in VIMA]
GENERAL = [p.id for p in PROGRAMS if not p.tasks]
GT = make_perceptor("ground_truth")


# ------------------------------------------------------------------ static checks
def test_codebase_size_and_coverage():
    assert len(PROGRAMS) >= 50
    covered = {t for p in PROGRAMS for t in p.tasks}
    assert covered == set(VIMA) | set(RAVENS), f"tasks without a program: {sorted(set(VIMA) | set(RAVENS) - covered)}"
    assert len(GENERAL) >= 10
    assert len({p.annotation for p in PROGRAMS}) == len(PROGRAMS), "annotations must be distinct"


@pytest.mark.parametrize("program", PROGRAMS, ids=lambda p: p.id)
def test_program_is_well_formed(program):
    assert check_program(program.source, FUNCTIONS) == []
    known = set(VIMA) | set(RAVENS)
    assert set(program.tasks) <= known, f"unknown tasks {sorted(set(program.tasks) - known)}"
    assert "import " not in program.source
    assert len(program.annotation) <= 115 and program.annotation.endswith(".")
    if program.tasks:  # a task program's instruction is the task's template, with its placeholders
        assert "{" in program.instruction


# ------------------------------------------------------------------ the programs solve their tasks
def success_rate(program_id: str, task: str, seeds: range) -> tuple[float, list[str]]:
    level = load_suite("vima").levels_of(task)[0]
    env = gym.make(f"vima/{task}-v0", level=level)
    wins, notes = 0, []
    try:
        for seed in seeds:
            obs, info = env.reset(seed=seed)
            api = ProgramAPI(env, GT, obs, info)
            out = run_on_api(api, BY_ID[program_id].source)
            if api.last_info.get("outcome") == "success":
                wins += 1
            else:
                notes.append(f"seed {seed}: program {out.status.value} ({out.message[:150]}), episode "
                             f"{api.last_info.get('outcome')} ({api.last_info.get('reason')})")
    finally:
        env.close()
    return wins / len(seeds), notes


@pytest.mark.parametrize("program_id, task", PAIRS, ids=[f"{p}-{t}" for p, t in PAIRS])
def test_program_solves_its_task(program_id, task):
    rate, notes = success_rate(program_id, task, range(2))
    assert rate >= 0.95, notes


@pytest.mark.slow
@pytest.mark.parametrize("program_id, task", PAIRS, ids=[f"{p}-{t}" for p, t in PAIRS])
def test_program_solves_its_task_20_seeds(program_id, task):
    rate, notes = success_rate(program_id, task, range(100, 120))
    assert rate >= 0.95, notes


# ------------------------------------------------------------------ general skills run cleanly
def general_instruction(program_id: str, env) -> str:
    """The program's instruction filled in from a visual_manipulation episode."""
    ep = env.episode
    d = ep.objects[ep.params["dragged_idx"]]
    from pipelines.sim.shapes import get_shape
    from pipelines.sim.textures import get_texture

    fill = {"texture": get_texture(d.texture).display, "shape": get_shape(d.shape).display, "angle": "60",
            "direction": "north", "superlative": "tallest", "dragged": "{dragged}", "base": "{base}"}
    return BY_ID[program_id].instruction.format(**fill)


@pytest.mark.parametrize("program_id", GENERAL)
def test_general_skill_runs(program_id):
    if program_id == "push_object_to_target":
        task, seed = "sweep_without_exceeding", 0
    else:
        task, seed = "visual_manipulation", 0
    env = gym.make(f"vima/{task}-v0", level="L1")
    try:
        obs, info = env.reset(seed=seed)
        api = ProgramAPI(env, GT, obs, info)
        ns = api.namespace()
        if task == "visual_manipulation":
            text = general_instruction(program_id, env.unwrapped)
            ns["get_prompt"] = lambda: text
        else:  # a spatula episode: push a small block to the rectangle
            block, rect = api.locate("small blocks")[0], api.get_prompt_object("bounds")
            ns["get_prompt_object"] = lambda name: {"dragged": block, "base": rect}[name]
        out = run_program(BY_ID[program_id].source, ns, action_names=ACTION_NAMES, timeout_s=60)
        assert out.ok, out.message
    finally:
        env.close()


def test_general_skills_do_what_they_say():
    env = gym.make("vima/visual_manipulation-v0", level="L1")
    try:
        for pid in ("put_all_of_texture_into_base", "stack_dragged_on_base", "put_all_of_shape_into_base"):
            obs, info = env.reset(seed=5)
            api = ProgramAPI(env, GT, obs, info)
            ns = api.namespace()
            text = general_instruction(pid, env.unwrapped)
            ns["get_prompt"] = lambda text=text: text
            out = run_program(BY_ID[pid].source, ns, action_names=ACTION_NAMES, timeout_s=60)
            assert out.ok and api.last_info["outcome"] == "success", (pid, out.message, api.last_info)
    finally:
        env.close()


# ------------------------------------------------------------------ ravens: sub-skills, retrieved per sub-instruction
@pytest.fixture(scope="module")
def retriever():
    from omegaconf import OmegaConf

    from pipelines.agents.ramp import RampAgent
    from pipelines.config import compose

    cfg = OmegaConf.to_container(compose(["agent=ramp"]).agent, resolve=True)
    return RampAgent(**{k: v for k, v in cfg.items() if k != "_target_"}).retriever


def ravens_episode_score(retriever, task: str, level: str, seed: int, retries: int = 0) -> tuple[float, list[str]]:
    """Run the retrieved program of every expert sub-instruction in order; with ``retries`` (the loop of
    ``multireact_cap_gt``) run it again, up to that often, while the task's check says its sub-goal does not
    hold. The final score and the programs' failures."""
    env = gym.make(f"ravens/{task}-v0", level=level)
    notes = []
    try:
        obs, info = env.reset(seed=seed)
        base = env.unwrapped
        api = ProgramAPI(env, GT, obs, info)
        for k, goal in enumerate(base.episode.subgoals):
            top = sorted(retriever.retrieve(goal["text"]), key=lambda h: h.rank)[0]
            assert task in top.tasks, f"{goal['text']!r} retrieved {top.program_id}"
            api.instruction = goal["text"]
            for attempt in range(1 + retries):
                out = run_on_api(api, BY_ID[top.program_id].source)
                if not out.ok:
                    notes.append(f"{goal['text']}: {out.status.value} {out.message[:150]}")
                if attempt == retries or api.done or base.task.subgoal_reached(base.state, k):
                    break
    finally:
        env.close()
    return float(api.last_info.get("score", 0.0)), notes


@pytest.mark.parametrize("task", RAVENS)
def test_ravens_sub_skills_solve_an_episode(retriever, task):
    score, notes = ravens_episode_score(retriever, task, "unseen", 7)
    assert score >= 0.99 and not notes, (score, notes)


@pytest.mark.parametrize("seed", [300005, 300010, 300017])
def test_rope_sub_skills_recover_when_a_drag_pulls_the_other_end_away(retriever, seed):
    """Seeds where the rope programs used to stall: the second end's drag pulled the first end off its corner
    and the retry dragged the end already at the goal again; straightening pulled one stuck end 12 times;
    a bead's grasp point fell just off the bead, so nothing was picked."""
    score, _ = ravens_episode_score(retriever, "align_rope", "seen", seed, retries=2)
    assert score >= 0.99


# ------------------------------------------------------------------ vima: the retriever's two renderings of a prompt
@pytest.fixture(scope="module")
def ramp_agents():
    from omegaconf import OmegaConf

    from pipelines.agents.ramp import RampAgent
    from pipelines.config import compose

    cfg = {k: v for k, v in OmegaConf.to_container(compose(["agent=ramp"]).agent, resolve=True).items()
           if k != "_target_"}
    return {q: RampAgent(**(cfg | {"query": q})) for q in ("both", "text")}


@pytest.mark.parametrize(("task", "level"), [("novel_adj", "L1"), ("novel_adj", "L3"), ("novel_adj_and_noun", "L4"),
                                             ("rearrange_then_restore", "L1"), ("sweep_without_exceeding", "L2"),
                                             ("sweep_without_touching", "L4"), ("twist", "L2")])
def test_the_text_prompt_and_its_template_together_retrieve_the_tasks_program(ramp_agents, task, level):
    """The text rendering drops what novel_adj's images stood for ("Put the darker letter T into ..."), the
    template drops the words that tell the sweeps apart: each program keeps its better score of the two."""
    for seed in (100000, 100001, 100002):
        env = gym.make(f"vima/{task}-v0", level=level)
        try:
            env.reset(seed=seed)
            ep = env.unwrapped.episode
            top = ramp_agents["both"].retrieve(ep.text_prompt, ep.prompt)[0]
            assert task in top.tasks, (seed, ep.text_prompt, ep.prompt, top.program_id)
        finally:
            env.close()


def test_query_text_reads_the_text_prompt_alone(ramp_agents):
    env = gym.make("vima/novel_adj-v0", level="L1")
    try:
        env.reset(seed=100000)
        ep = env.unwrapped.episode
        text_only = ramp_agents["text"].retrieve(ep.text_prompt, ep.prompt)
        assert text_only == ramp_agents["text"].retriever.retrieve(ep.text_prompt)
        assert "novel_adj" not in text_only[0].tasks  # why `both` is the default
        hits = ramp_agents["both"].retrieve(ep.text_prompt, ep.prompt)
        assert [h.rank for h in hits] == list(range(1, len(hits) + 1))
        assert len({h.program_id for h in hits}) == len(hits)
    finally:
        env.close()
    from pipelines.agents.ramp import RampAgent

    with pytest.raises(ValueError, match="agent.query must be one of"):
        RampAgent(query="images")


_TIE_SCRIPT = """
import json, sys
from types import SimpleNamespace
from pipelines.planning.sandbox import run_program
source = open(sys.argv[1]).read()
objs = [SimpleNamespace(id=i, height=h, shape="letter T") for i, h in enumerate((0.02, 0.05, 0.03))]
base = SimpleNamespace(id=9, height=0.0, shape="pan")
readings = json.loads(sys.argv[2])
api = {"prompt_compare": lambda a, b: readings[int(a[-1]) - 1], "get_prompt": lambda: "... Put the letter T into it.",
       "get_prompt_object": lambda name: base, "prompt_object_info": lambda name: objs[0],
       "select": lambda shape=None: objs, "brightness": lambda o: o.height, "pick_place": lambda o, b: None}
out = run_program(source, api, action_names={"pick_place"})
print(out.status.value, [a["args"][0] for a in out.actions])
"""


@pytest.mark.parametrize("readings, picked", [(["taller", "darker", "shorter"], "id=1"),   # a three-way tie
                                              (["shorter", "taller", "taller"], "id=1"),   # the majority
                                              (["shorter", "darker", "lighter"], "id=0")])
def test_novel_adjective_reads_a_tie_as_the_first_demo_pair_in_every_run(tmp_path, readings, picked):
    """When the demo pairs' readings disagree with no majority, the program takes the first pair's, under
    any hash seed: ``max(set(readings), key=readings.count)`` let the set's order (the interpreter's hash
    seed) choose, and one robomp2 episode went success / failure from run to run."""
    import json
    import os
    import subprocess
    import sys

    path = ROOT / "novel_adjective_into_base.py"
    outs = {subprocess.run([sys.executable, "-c", _TIE_SCRIPT, str(path), json.dumps(readings)], cwd=ROOT.parent,
                           env={**os.environ, "PYTHONHASHSEED": seed}, capture_output=True, text=True,
                           check=True).stdout.strip() for seed in ("0", "1", "2", "3", "4", "5")}
    assert len(outs) == 1, outs
    status, targets = next(iter(outs)).split(" ", 1)
    assert status == "ok" and picked in targets, outs
