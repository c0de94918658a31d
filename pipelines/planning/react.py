"""MultiReAct's planner: the reason-act prompt, its reply parser, and the offline and LLM planners.

The loop (``pipelines/agents/multireact.py``) asks a planner for one decision at a time: a thought
and a tool call. The context is the abstract instruction and every earlier step as
``Thought / Action / Observation / Reward`` lines (c_t = {i_1, o_1, a_1, r_1, ..., i_t, o_t}).
Tools (only the enabled ones are offered):

- ``video_captioning(video)``: the sub-instructions the demonstration video shows, numbered 1..n;
- ``act("<sub-instruction>")``: the low-level actor carries one sub-instruction out;
- ``get_reward(k)``: whether sub-instruction k holds now (1/n when it does, 0 when not);
- ``finish()``: stop.

Planners:

- :class:`OfflinePlanner` (deterministic, no model, named so in every table): caption the
  video, then follow the sub-instructions in order; with a reward, retry one whose reward stays 0
  up to ``retries`` times, then go on; without a video the abstract instruction is the only
  sub-instruction.
- :class:`LLMPlanner`: any backend of :mod:`pipelines.planning.llm`; its reply is parsed by
  :func:`parse_reply`, and a reply that does not parse is a :class:`Decision` with ``error`` set
  (the loop records it as a step and asks again), never an exception.

Example:
    >>> d = parse_reply('Thought: the first block next.\\nAction: act("put the red block in the blue bowl")')
    >>> d.tool, d.arg, d.error
    ('act', 'put the red block in the blue bowl', '')
    >>> parse_reply("I will now move the block.").error
    'no "Action:" line'
    >>> ctx = LoopContext("put the red blocks in a blue bowl", tools=("act", "get_reward"))
    >>> OfflinePlanner(retries=1).decide(ctx).arg
    'put the red blocks in a blue bowl'
"""

from __future__ import annotations

import ast
import re
from dataclasses import dataclass, field
from typing import Any

from pipelines.planning.llm import LLMBackend, Message

__all__ = ["TOOLS", "Decision", "LLMPlanner", "LoopContext", "OfflinePlanner", "Step", "parse_reply",
           "react_messages"]

#: tool name -> how the prompt shows it
TOOLS = {
    "video_captioning": ("video_captioning(video)", "the sub-instructions the demonstration video shows, numbered"),
    "act": ('act("<sub-instruction>")', "the robot carries out one sub-instruction (a short imperative sentence)"),
    "get_reward": ("get_reward(k)", "whether sub-instruction k holds now: 1/n when it does (n sub-instructions), "
                   "0 when it does not"),
    "finish": ("finish()", "stop: the task is done or cannot be done"),
}


@dataclass(frozen=True)
class Decision:
    """One planner decision: a thought and a tool call, or ``error`` (a reply that did not parse)."""

    thought: str
    tool: str = ""
    arg: Any = None
    reply: str = ""  # the model's raw reply ("" for the offline planner)
    error: str = ""

    @property
    def action(self) -> str:
        """The tool call as the prompt writes it."""
        if self.error:
            return ""
        if self.tool == "act":
            return 'act("' + str(self.arg).replace('"', "'") + '")'
        if self.tool == "get_reward":
            return f"get_reward({self.arg})"
        return "video_captioning(video)" if self.tool == "video_captioning" else f"{self.tool}()"


@dataclass
class Step:
    """One recorded step of the loop (a line of the episode's trace)."""

    step: int
    thought: str
    action: str
    tool: str
    arg: Any
    observation: str
    reward: float | None = None
    malformed: bool = False
    reply: str = ""
    score: float = 0.0  # the task's partial credit after the step
    env_steps: int = 0  # robot actions so far
    compute_s: float = 0.0  # wall time of the step outside the simulator
    sim_s: float = 0.0  # wall time of the step inside the simulator (env steps, demonstration)
    cpu_s: float = 0.0  # the process's CPU time (all threads) of the step outside the simulator

    def to_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


@dataclass
class LoopContext:
    """What the planner sees: the abstract instruction, the enabled tools and the steps so far."""

    instruction: str
    tools: tuple[str, ...]
    steps: list[Step] = field(default_factory=list)
    captions: list[str] | None = None  # the last video_captioning result


# ---------------------------------------------------------------------------- parsing
_ACTION = re.compile(r"^\s*Action\s*:\s*(.*)$", re.IGNORECASE | re.MULTILINE)
_THOUGHT = re.compile(r"^\s*Thought\s*:\s*(.*)$", re.IGNORECASE | re.MULTILINE)
_CALL = re.compile(r"^`*\s*([A-Za-z_]\w*)\s*\((.*)\)\s*`*\s*\.?$", re.DOTALL)


def parse_reply(reply: str, tools: tuple[str, ...] = tuple(TOOLS)) -> Decision:
    """The decision in an LLM reply (``Thought: ...`` and ``Action: tool(args)`` lines); a reply that
    does not parse gives a Decision with ``error`` saying why."""
    text = str(reply or "")
    th = _THOUGHT.search(text)
    thought = th.group(1).strip() if th else ""
    m = _ACTION.search(text)
    if not m:
        return Decision(thought, reply=text, error='no "Action:" line')
    call = _CALL.match(m.group(1).strip())
    if not call:
        return Decision(thought, reply=text, error=f"the action {m.group(1).strip()[:80]!r} is not a tool call")
    tool, raw = call.group(1), call.group(2).strip()
    if tool not in tools:
        return Decision(thought, reply=text, error=f"unknown tool {tool!r}; the tools are {list(tools)}")
    if tool == "act":
        try:
            arg = ast.literal_eval(raw) if raw[:1] in "\"'" else raw
        except (ValueError, SyntaxError):
            return Decision(thought, reply=text, error=f"act needs one quoted sub-instruction, got {raw[:80]!r}")
        if not isinstance(arg, str) or not arg.strip():
            return Decision(thought, reply=text, error="act needs a non-empty sub-instruction")
        return Decision(thought, "act", arg.strip(), text)
    if tool == "get_reward":
        try:
            k = int(raw)
        except ValueError:
            return Decision(thought, reply=text, error=f"get_reward needs the number of a sub-instruction, got {raw!r}")
        return Decision(thought, "get_reward", k, text)
    return Decision(thought, tool, None, text)


# ---------------------------------------------------------------------------- prompt
SYSTEM = ("You control a robot arm on a tabletop through tools. Solve the task step by step. Reply with exactly "
          "two lines:\nThought: <your reasoning>\nAction: <one tool call>")


def react_messages(ctx: LoopContext) -> list[Message]:
    """The ReAct prompt: the tools, the task, and every step so far as Thought / Action / Observation /
    Reward lines."""
    tools = "\n".join(f"- {TOOLS[t][0]}: {TOOLS[t][1]}" for t in ctx.tools)
    lines = [f"Tools:\n{tools}", f"Task: {ctx.instruction}"]
    if "video_captioning" in ctx.tools:
        lines.append("A demonstration video of the same task in another scene is available as `video`.")
    for s in ctx.steps:
        lines.append(f"Thought: {s.thought}")
        lines.append(f"Action: {s.action or s.reply.strip()[:200]}")
        lines.append(f"Observation: {s.observation}")
        if s.reward is not None:
            lines.append(f"Reward: {s.reward:g}")
    lines.append("Your next Thought and Action:")
    return [Message("system", SYSTEM), Message("user", "\n".join(lines))]


# ---------------------------------------------------------------------------- planners
class OfflinePlanner:
    """Deterministic, no language model (see the module docstring)."""

    def __init__(self, retries: int = 2):
        if not isinstance(retries, int) or retries < 0:
            raise ValueError(f"planner retries must be an integer >= 0, got {retries!r}")
        self.retries = retries

    def describe(self) -> str:
        return (f"offline (follows the captioned sub-instructions in order; retries one whose reward stays 0 "
                f"up to {self.retries} times)")

    def decide(self, ctx: LoopContext) -> Decision:
        if "video_captioning" in ctx.tools and ctx.captions is None:
            return Decision("First I read the demonstration: which sub-instructions does it show?",
                            "video_captioning")
        plan = ctx.captions if ctx.captions else [ctx.instruction]
        k, tries, last = 0, 0, None  # current sub-instruction, its attempts, the last tool
        for s in ctx.steps:
            if s.tool == "act":
                tries += 1
                last = "act"
                if "get_reward" not in ctx.tools:  # no reward: never retry
                    k, tries = k + 1, 0
            elif s.tool == "get_reward":
                last = "get_reward"
                if (s.reward or 0) > 0 or tries > self.retries:
                    k, tries = k + 1, 0
        if k >= len(plan):
            return Decision("Every sub-instruction has been carried out.", "finish")
        if last == "act" and "get_reward" in ctx.tools:
            return Decision(f"Did sub-instruction {k + 1} succeed?", "get_reward", k + 1)
        if tries:
            return Decision(f"Sub-instruction {k + 1} does not hold yet: try it again.", "act", plan[k])
        return Decision(f"Next, sub-instruction {k + 1} of {len(plan)}.", "act", plan[k])


class LLMPlanner:
    """A language model through any backend (:mod:`pipelines.planning.llm`), prompted ReAct-style."""

    def __init__(self, backend: LLMBackend, max_tokens: int = 256):
        self.backend, self.max_tokens = backend, max_tokens

    def describe(self) -> str:
        return f"{self.backend.describe()} (ReAct prompt)"

    def decide(self, ctx: LoopContext) -> Decision:
        reply = self.backend.complete(react_messages(ctx), max_tokens=self.max_tokens)
        return parse_reply(reply, ctx.tools)
