"""MultiReAct's loop on real ravens episodes: success, a retry after a failed sub-goal, the step budget,
a malformed LLM reply recorded as a step (local OpenAI-compatible server), the trace file, configs."""

from __future__ import annotations

import json
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import gymnasium as gym
import pandas as pd
import pytest
from omegaconf import OmegaConf

import pipelines.tasks  # noqa: F401  (registers the environments)
from pipelines.agents.actors import ActOutcome
from pipelines.agents.multireact import MultiReActAgent
from pipelines.agents.multireact_tools import OracleDemonstration
from pipelines.config import ROOT, compose
from pipelines.planning.react import LoopContext, OfflinePlanner, Step, parse_reply

TRACE_KEYS = {"step", "thought", "action", "tool", "arg", "observation", "reward", "malformed", "reply", "score",
              "env_steps", "compute_s", "sim_s", "cpu_s"}


def kwargs(agent: str, *overrides: str) -> dict:
    cfg = OmegaConf.to_container(compose([f"agent={agent}", *overrides]).agent, resolve=True)
    return {k: v for k, v in cfg.items() if k != "_target_"}


@pytest.fixture(scope="module")
def gt_agent():
    return MultiReActAgent(**kwargs("multireact_cap_gt"))


def episode(task: str, seed: int):
    env = gym.make(f"ravens/{task}-v0", level="seen").unwrapped
    obs, info = env.reset(seed=seed)
    return env, obs, info


def two_block_seed() -> int:
    """A put_block_in_bowl seed with at least two sub-goals (found by sampling, not hard-coded)."""
    from pipelines.tasks import get_task, load_suite

    task, level = get_task("ravens", "put_block_in_bowl"), load_suite("ravens").level("seen")
    return next(s for s in range(100000, 100100) if len(task.sample(level, s).subgoals) >= 2)


# ------------------------------------------------------------------ the loop on a real env
def test_the_loop_follows_the_captions_and_succeeds(gt_agent):
    env, obs, info = episode("put_block_in_bowl", two_block_seed())
    try:
        res = gt_agent.run_episode(env, obs, info)
        n = len(env.episode.subgoals)
        assert res.outcome == "success" and res.score == 1.0, res
        tools = [s["tool"] for s in res.trace]
        # the last act ends the episode (success), so the loop stops before asking for its reward
        assert tools[0] == "video_captioning" and tools[1:] == ["act", "get_reward"] * (n - 1) + ["act"]
        assert [s["reward"] for s in res.trace if s["tool"] == "get_reward"] == [pytest.approx(1 / n)] * (n - 1)
        assert [s["arg"] for s in res.trace if s["tool"] == "act"] == [g["text"] for g in env.episode.subgoals]
        assert res.trace[-1]["score"] == 1.0 and res.steps == n
    finally:
        env.close()


def test_the_simulators_cpu_time_is_not_compute(gt_agent):
    """Every env step burns 0.3 s of CPU inside the simulator's clock: sim_s carries it, cpu_s and compute_s
    (the loop's own work) do not."""
    import time

    env, obs, info = episode("put_block_in_bowl", two_block_seed())
    inner = env.step

    def burning_step(action):
        t = time.process_time()
        while time.process_time() - t < 0.3:
            pass
        return inner(action)

    env.step = burning_step
    try:
        res = gt_agent.run_episode(env, obs, info)
        acts = [s for s in res.trace if s["tool"] == "act"]
        assert acts and all(s["sim_s"] >= 0.3 for s in acts)
        assert all(0 <= s["cpu_s"] < 0.3 and 0 <= s["compute_s"] < 0.3 for s in acts), acts
        assert sum(s["cpu_s"] for s in res.trace) > 0  # the captioner, the planner and the actor did work
    finally:
        env.close()


class FailsOnce:
    """An actor that does nothing on its first sub-instruction, then defers to the real one."""

    def __init__(self, actor):
        self.actor, self.calls = actor, 0

    def describe(self) -> str:
        return "fails once"

    def begin(self, env, obs, info) -> None:
        self.actor.begin(env, obs, info)

    def act(self, sub_instruction: str) -> ActOutcome:
        self.calls += 1
        if self.calls == 1:
            return ActOutcome("the arm did not move", 0, True)
        return self.actor.act(sub_instruction)


def test_a_failed_sub_goal_is_retried(gt_agent):
    env, obs, info = episode("put_block_in_bowl", two_block_seed())
    real = gt_agent.actor
    gt_agent.actor = FailsOnce(real)
    try:
        res = gt_agent.run_episode(env, obs, info)
    finally:
        gt_agent.actor = real
        env.close()
    first = env.episode.subgoals[0]["text"]
    steps = [(s["tool"], s["arg"], s["reward"]) for s in res.trace[1:5]]
    assert steps[0] == ("act", first, None) and steps[1] == ("get_reward", 1, 0.0)
    assert steps[2] == ("act", first, None) and steps[3][:2] == ("get_reward", 1) and steps[3][2] > 0
    assert res.outcome == "success"


class Warms:
    """The real actor, recording when the loop warms it (loads its models) against its first act."""

    def __init__(self, actor):
        self.actor, self.log = actor, []

    def describe(self) -> str:
        return "warms"

    def warm(self) -> None:
        self.log.append("warm")

    def begin(self, env, obs, info) -> None:
        self.log.append("begin")
        self.actor.begin(env, obs, info)

    def act(self, sub_instruction: str) -> ActOutcome:
        self.log.append("act")
        return self.actor.act(sub_instruction)


def test_the_loop_loads_its_tools_before_the_first_timed_step(gt_agent, tmp_path):
    """A model's load is the process's one-off, not the first episode's compute: the loop warms every tool
    before its steps are timed; a missing model fails there, naming the stage that makes it."""
    from pipelines.agents.multireact_tools import LearnedCaptioner, LearnedReward

    env, obs, info = episode("put_block_in_bowl", two_block_seed())
    real = gt_agent.actor
    gt_agent.actor = Warms(real)
    try:
        gt_agent.run_episode(env, obs, info)
        log = gt_agent.actor.log
    finally:
        gt_agent.actor = real
        env.close()
    assert log[:2] == ["warm", "begin"] and "act" in log and "warm" not in log[1:]
    with pytest.raises(FileNotFoundError, match="train_captioner"):
        LearnedCaptioner(str(tmp_path / "none")).warm()
    with pytest.raises(FileNotFoundError, match="train_reward"):
        LearnedReward(str(tmp_path / "none")).warm()


class RecordsStart:
    """The ground-truth reward, also recording the start frame the loop passes and the frame now."""

    reads_start = True

    def __init__(self):
        from pipelines.agents.multireact_tools import GroundTruthReward

        self.gt, self.seen = GroundTruthReward(), []

    def describe(self) -> str:
        return "records start frames"

    def __call__(self, env, k, captions, start=None):
        self.seen.append((k, start, env.world.render("top")))
        return self.gt(env, k, captions)


def test_the_loop_passes_the_frame_where_the_sub_goal_started(gt_agent):
    """The learned reward compares the frame before the sub-goal's first act with the frame now; a
    retry keeps the first start frame (the sub-goal's state before any attempt)."""
    import numpy as np

    env, obs, info = episode("put_block_in_bowl", two_block_seed())
    real_actor, real_reward = gt_agent.actor, gt_agent.reward
    gt_agent.actor, gt_agent.reward = FailsOnce(real_actor), RecordsStart()
    try:
        first = env.world.render("top")
        res = gt_agent.run_episode(env, obs, info)
        seen = gt_agent.reward.seen
    finally:
        gt_agent.actor, gt_agent.reward = real_actor, real_reward
        env.close()
    assert res.outcome == "success" and [k for k, _, _ in seen[:2]] == [0, 0]
    (_, s0, now0), (_, s1, now1) = seen[:2]
    assert np.array_equal(s0, first) and np.array_equal(now0, first)   # the failed act moved nothing
    assert np.array_equal(s1, first) and not np.array_equal(now1, first)  # the retry: same start, block moved
    if len(seen) > 2:  # the next sub-goal starts where the first one ended (the scene may settle a little)
        diff = lambda a, b: float(np.abs(a.astype(float) - b).mean())  # noqa: E731
        assert seen[2][0] == 1 and diff(seen[2][1], now1) < diff(seen[2][1], first)


def test_the_step_budget_ends_the_episode():
    agent = MultiReActAgent(**kwargs("multireact_cap_gt", "agent.max_steps=3"))
    env, obs, info = episode("towers_of_hanoi", 100000)
    try:
        res = agent.run_episode(env, obs, info)
    finally:
        env.close()
    assert res.outcome == "timeout" and "step budget (3 steps)" in res.reason
    assert len(res.trace) == 3 and 0 < res.score < 1  # one of seven moves made


def test_without_reward_nothing_is_retried_and_react_acts_on_the_instruction():
    agent = MultiReActAgent(**kwargs("react_cap"))
    assert agent.tools == ("act", "finish") and agent.demo is None
    env, obs, info = episode("packing_shapes", 100001)
    try:
        res = agent.run_episode(env, obs, info)
    finally:
        env.close()
    # the abstract instruction is the one sub-instruction, carried out once, never retried
    assert res.trace[0]["tool"] == "act" and res.trace[0]["arg"] == env.episode.prompt
    assert [s["tool"] for s in res.trace[1:]] == ([] if res.outcome == "success" else ["finish"])


# ------------------------------------------------------------------ an LLM planner on a local server
class ScriptedServer:
    """An OpenAI-compatible endpoint on 127.0.0.1: ReAct requests get the scripted replies in turn;
    program requests (the CaP actor's, "Implement only main()") get the program in ``code``."""

    def __init__(self, replies: list[str], code: str):
        self.replies, self.code, self.requests = list(replies), code, []
        state = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:
                body = json.loads(self.rfile.read(int(self.headers.get("Content-Length", 0))))
                state.requests.append(body)
                text = body["messages"][-1]["content"]
                reply = f"```python\n{state.code}\n```" if "Implement only main()" in text else state.replies.pop(0)
                data = json.dumps({"choices": [{"index": 0, "message": {"role": "assistant",
                                                                         "content": reply}}]}).encode()
                self.send_response(200)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

            def log_message(self, *args) -> None:
                pass

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True).start()

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"


def test_a_malformed_llm_reply_is_a_recorded_step_and_the_loop_goes_on():
    code = (ROOT / "codebase" / "put_object_in_container.py").read_text()
    env, obs, info = episode("put_block_in_bowl", two_block_seed())
    first_sub, second_sub = (g["text"] for g in env.episode.subgoals[:2])
    replies = ["I would like to move the blocks now.",  # no Action line
               "Thought: what does the demonstration show?\nAction: video_captioning(video)",
               f'Thought: the first block.\nAction: act("{first_sub}")',
               "Thought: check it.\nAction: get_reward(1)",
               f"Thought: the next one.\nAction: act('{second_sub}')",
               "Thought: check it.\nAction: get_reward(2)",
               "Thought: done.\nAction: finish()"]
    srv = ScriptedServer(replies, code)
    try:
        llm = {"kind": "openai", "base_url": srv.base_url, "model": "test-model", "api_key_env": "NO_SUCH_KEY_ENV",
               "max_retries": 0, "timeout_s": 10}
        agent = MultiReActAgent(**(kwargs("multireact_cap_gt") | {"llm": llm}))
        assert agent.describe()["planner"].startswith("openai (test-model")
        res = agent.run_episode(env, obs, info)
    finally:
        srv.httpd.shutdown()
        srv.httpd.server_close()
        env.close()
    first = res.trace[0]
    assert first["malformed"] and first["tool"] == "" and 'no "Action:" line' in first["observation"]
    assert first["reply"] == replies[0]
    n = len(env.episode.subgoals)
    assert [s["tool"] for s in res.trace[1:5]] == ["video_captioning", "act", "get_reward", "act"]
    assert res.trace[3]["reward"] == pytest.approx(1 / n) and res.trace[4]["score"] == pytest.approx(2 / n)
    react = [r for r in srv.requests if "Implement only main()" not in r["messages"][-1]["content"]]
    assert "Observation: malformed reply" in react[1]["messages"][-1]["content"]  # the model sees its mistake
    assert f"Reward: {1 / n:g}" in react[4]["messages"][-1]["content"]
    assert len(srv.requests) - len(react) == 2  # the CaP actor asked the model for one program per act


# ------------------------------------------------------------------ the trace file through evaluate
def test_evaluate_writes_the_trace_beside_the_row(tmp_path):
    from pipelines import evaluate

    cfg = compose(["suite=ravens", "agent=multireact_cap_gt", "eval.episodes=1", "eval.tasks=[packing_shapes]",
                   "eval.levels=[seen]", "eval.workers=0", "eval.keyframes=0", f"eval.out_root={tmp_path}"])
    evaluate.run(cfg)
    run = tmp_path / "ravens" / "multireact_cap_gt"
    row = pd.read_parquet(run / "episodes.parquet").iloc[0]
    assert row["trace"] == f"traces/packing_shapes_seen_{cfg.eval.seed_start}.jsonl"
    lines = [json.loads(x) for x in (run / row["trace"]).read_text().splitlines()]
    assert [s["step"] for s in lines] == list(range(len(lines))) and len(lines) >= 2
    assert all(set(s) == TRACE_KEYS for s in lines)
    assert lines[0]["action"] == "video_captioning(video)" and lines[1]["action"].startswith('act("put the ')
    assert lines[-1]["score"] == row["score"]
    assert all(s["compute_s"] >= 0 and s["sim_s"] >= 0 and s["cpu_s"] >= 0 for s in lines)


# ------------------------------------------------------------------ pieces
def test_the_offline_planner_retries_k_times_then_moves_on():
    ctx = LoopContext("task", ("video_captioning", "act", "get_reward", "finish"), captions=["a", "b"])
    planner = OfflinePlanner(retries=1)

    def record(tool, arg, reward=None):
        ctx.steps.append(Step(len(ctx.steps), "", "", tool, arg, "", reward))

    seen = []
    for _ in range(8):
        d = planner.decide(ctx)
        seen.append((d.tool, d.arg))
        if d.tool == "finish":
            break
        record(d.tool, d.arg, 0.0 if d.tool == "get_reward" else None)  # every reward stays 0
    assert seen == [("act", "a"), ("get_reward", 1), ("act", "a"), ("get_reward", 1),
                    ("act", "b"), ("get_reward", 2), ("act", "b"), ("get_reward", 2)]


@pytest.mark.parametrize("reply, tool, arg", [
    ('Thought: x\nAction: act("put the red block in the blue bowl")', "act", "put the red block in the blue bowl"),
    ("thought: x\naction: act('move the small red disk to the left peg').", "act",
     "move the small red disk to the left peg"),
    ("Thought: x\nAction: get_reward(3)", "get_reward", 3),
    ("Action: `finish()`", "finish", None),
])
def test_replies_parse(reply, tool, arg):
    d = parse_reply(reply)
    assert (d.tool, d.arg, d.error) == (tool, arg, "")


@pytest.mark.parametrize("reply, why", [
    ("Action: fly()", "unknown tool"), ("Action: get_reward(first)", "get_reward needs"),
    ("Action: act()", "act needs"), ("Thought: nothing to do", 'no "Action:" line'),
    ("Action: put the block down", "is not a tool call"),
])
def test_malformed_replies_say_why(reply, why):
    assert why in parse_reply(reply).error


@pytest.mark.parametrize("override, message", [
    ("agent.max_steps=0", "max_steps"), ("agent.captioner.kind=psychic", "agent.captioner.kind"),
    ("agent.reward.kind=vibes", "agent.reward.kind"), ("agent.actor.kind=telepathy", "agent.actor.kind"),
    ("agent.demo.seed_offset=-5", "demo.seed_offset"),
])
def test_bad_configs_fail_early_naming_the_field(override, message):
    with pytest.raises(ValueError, match=message.replace(".", r"\.")):
        MultiReActAgent(**kwargs("multireact_cap_gt", override))


def test_the_demonstration_is_another_seed_outside_the_test_range():
    demo = OracleDemonstration(seed_offset=60000, test_seed_start=100000)
    assert demo.seed_for(100007) == 40007
    with pytest.raises(ValueError, match="raise demo.seed_offset"):
        OracleDemonstration(seed_offset=10, test_seed_start=100000).seed_for(100015)
    env, _, _ = episode("packing_shapes", 100003)
    try:
        frames = demo.record(env)
        assert frames.dtype.name == "uint8" and frames.shape[1:] == (128, 256, 3) and len(frames) > 5
        assert not (frames[0] == env.world.render("top")).all()  # another scene
    finally:
        demo.close()
        env.close()


# ------------------------------------------------------------------ the learned captioner's name constraint
def test_constrained_names_come_from_the_suite_and_the_demonstration_instruction():
    """``captioner.names: constrained``: colours are the suite's (every split's), pickable shapes the
    instruction's when it names any, with the other pickable shapes' words banned; nothing is
    constrained by an instruction that names no pickable shape (hanoi, kits), and ``free`` is free."""
    from pipelines.agents.multireact_tools import Demonstration, LearnedCaptioner
    from pipelines.tasks import load_suite

    cap = LearnedCaptioner("models/captioner", names="constrained")
    env = gym.make("ravens/packing_shapes-v0", level="unseen").unwrapped
    env.reset(seed=100000)
    colours = {c for lv in load_suite("ravens").levels.values() for c in lv.textures}

    def names(instruction: str) -> dict:
        return cap.name_set(env, Demonstration(None, instruction, 40000, ()))

    packing = names("pack the letter E in the brown box")
    assert set(packing["texture"]) == colours and {"orange", "white"} <= colours       # unseen colours too
    assert "letter E" in packing["shape"] and "letter V" not in packing["shape"] and "bowl" in packing["shape"]
    assert {"V", "A", "flower", "L-shaped"} <= set(packing["banned_words"])
    assert not {"letter", "E"} & set(packing["banned_words"])
    assert packing["needed_words"] == ["E", "letter"]
    pyramid = names("build a pyramid on the stand: the gray, red and cyan blocks on the bottom row ...")
    assert "block" in pyramid["shape"] and "letter" in pyramid["banned_words"]
    assert "block" not in pyramid["banned_words"]
    for free_of_shapes in ("move the tower from the right peg to the left peg",
                           "put each shape into the hole of the same shape in the kit"):
        n = names(free_of_shapes)
        assert n["shape"] is None and n["banned_words"] == n["needed_words"] == [] and set(n["texture"]) == colours
    assert LearnedCaptioner("models/captioner").name_set(env) is None
    with pytest.raises(ValueError, match="captioner.names"):
        LearnedCaptioner("models/captioner", names="loose")
    env.close()
