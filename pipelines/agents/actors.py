"""MultiReAct's low-level actors: a_t = pi(o_t, i_t), one sub-instruction at a time.

An actor is told the episode once (:meth:`Actor.begin`) and then carries out sub-instructions
(:meth:`Actor.act`), each returning an :class:`ActOutcome` whose ``observation`` is the text the
planner reads. Actors are built by name (``actor.kind``) with lazy imports:

- ``cap`` (:class:`CaPActor`): the sub-instruction becomes a program over the program API,
  retrieved from ``codebase/`` by RAMP's retriever (with an LLM backend: generated from the
  retrieved examples), run in the sandbox on the episode (``pipelines.planning.run``).
- ``il`` (:class:`ImitationActor`): the CLIPort-style network of ``models/actor`` (stage
  ``train_actor``) picks and places from the top image and the sub-instruction's sentence
  embedding: one robot action per ``act`` (the planner's retries give it more).

Example:
    >>> import gymnasium as gym, pipelines.tasks
    >>> env = gym.make("ravens/packing_shapes-v0", level="seen").unwrapped
    >>> obs, info = env.reset(seed=100000)
    >>> actor = make_actor({"kind": "cap"})
    >>> actor.begin(env, obs, info)
    >>> out = actor.act(env.episode.subgoals[0]["text"])
    >>> out.program, out.actions, env.last_info["outcome"]
    ('put_object_in_container', 1, 'success')
    >>> env.close()
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Any, Protocol

__all__ = ["ACTORS", "ActOutcome", "Actor", "CaPActor", "ImitationActor", "make_actor"]


@dataclass(frozen=True)
class ActOutcome:
    """What one act() did: the planner's observation, robot actions taken, and the program (if any)."""

    observation: str
    actions: int
    ok: bool
    program: str = ""
    program_hash: str = ""


class Actor(Protocol):
    def begin(self, env: Any, obs: dict, info: dict) -> None:
        """Start an episode (``env`` reset; ``obs`` / ``info`` from the reset)."""
        ...

    def act(self, sub_instruction: str) -> ActOutcome:
        """Carry out one sub-instruction in the episode."""
        ...

    def describe(self) -> str:
        ...


class CaPActor:
    """Code-as-policies actor over RAMP's retriever and the program API (see the module docstring)."""

    def __init__(self, codebase: str = "codebase", perceptor: str = "ground_truth", retrieval: dict | None = None,
                 llm: dict | None = None, max_actions: int = 20, timeout_s: float = 20.0):
        from pipelines.agents.ramp import RampAgent

        # RAMP's planner as it is (retrieve -> prompt -> backend -> extract), one sub-instruction at a time
        self.planner = RampAgent(name="cap_actor", codebase=codebase, perceptor=perceptor, retrieval=retrieval,
                                 llm=llm, max_actions=max_actions, timeout_s=timeout_s)
        self.api = None

    def describe(self) -> str:
        how = "top-1 retrieved program" if self.planner.offline else "generated from the retrieved programs"
        return f"cap ({how}, {self.planner.perceptor_name} perceptor)"

    def begin(self, env: Any, obs: dict, info: dict) -> None:
        from pipelines.planning.api import ProgramAPI

        self.api = ProgramAPI(env, self.planner.perceptor, obs, info)
        self.seed = int(env.episode.seed)

    def warm(self) -> None:
        """Load the retriever's sentence model and template vectors now (the loop's first timed act would)."""
        self.planner.retriever.warm()

    def act(self, sub_instruction: str) -> ActOutcome:
        from pipelines.planning.run import run_on_api

        if self.api is None:
            raise RuntimeError("CaPActor.act before begin()")
        code, hits = self.planner.plan(sub_instruction, seed=self.seed)
        top = hits[0].program_id if hits else ""
        if code is None:
            return ActOutcome("no usable program for this sub-instruction", 0, False, top)
        phash = hashlib.sha256(code.encode()).hexdigest()[:12]
        self.api.instruction = sub_instruction
        out = run_on_api(self.api, code, max_actions=self.planner.max_actions, timeout_s=self.planner.timeout_s)
        status = str(getattr(out.status, "value", out.status))
        n = len(out.actions)
        what = f"program {top}" if self.planner.offline else f"a program written from {top} and others"
        if status != "ok":
            return ActOutcome(f"{what} failed after {n} action(s): {status}: {out.message}"[:300], n, False, top, phash)
        said = f"; it says: {out.return_value}" if out.return_value not in (None, "None") else ""
        return ActOutcome(f"{what} ran: {n} action(s){said}"[:300], n, True, top, phash)


class ImitationActor:
    """The imitation-learning actor: one pick / place (or push) from :class:`pipelines.models.actor.ILActor`
    per sub-instruction attempt, on the env's current top image."""

    def __init__(self, model: str = "models/actor", threads: int | None = 1, llm: dict | None = None):
        from pathlib import Path

        from pipelines.config import ROOT

        del llm  # the network needs no language model
        p = Path(model)
        self.model_dir = p if p.is_absolute() else ROOT / p
        if not (self.model_dir / "config.json").exists():
            raise ValueError(f"agent.actor (il): no trained actor at {self.model_dir} (run `dvc repro train_actor` "
                             "or `python -m pipelines.train_actor`)")
        self.threads = threads
        self._net = None
        self.env = self.obs = None

    @property
    def net(self):
        if self._net is None:
            from pipelines.models.actor import ILActor

            self._net = ILActor.from_pretrained(self.model_dir, threads=self.threads)
        return self._net

    def describe(self) -> str:
        return f"il (CLIPort-style pick / place heat maps, {self.model_dir.name})"

    def warm(self) -> None:
        """Load the network and its sentence model now (the loop's first timed act would)."""
        from pipelines.planning.retrieval import load_sentence_model

        _ = self.net
        load_sentence_model()   # cached per process: the network's first embedding finds it loaded

    def begin(self, env: Any, obs: dict, info: dict) -> None:
        self.env, self.obs = env, obs

    def act(self, sub_instruction: str) -> ActOutcome:
        if self.env is None:
            raise RuntimeError("ImitationActor.act before begin()")
        action = self.net.act(self.env, self.obs, sub_instruction)
        obs, _, _, _, info = self.env.step(action)
        self.obs = obs
        where = f"{[round(float(v), 3) for v in action['pose0']]} -> {[round(float(v), 3) for v in action['pose1']]}"
        failed = str(info.get("reason", "")) if info.get("outcome") == "execution_failure" else ""
        text = f"one {action['primitive']} {where}" + (f": {failed}" if failed else "")
        return ActOutcome(text[:300], 1, not failed)


ACTORS = {"cap": CaPActor, "il": ImitationActor}


def make_actor(cfg: dict | None) -> Actor:
    """An actor from ``{kind, ...options}``; an unknown kind lists the valid ones."""
    spec = dict(cfg or {})
    kind = spec.pop("kind", None)
    if kind not in ACTORS:
        raise ValueError(f"agent.actor.kind must be one of {sorted(ACTORS)}, got {kind!r}")
    try:
        return ACTORS[kind](**spec)
    except TypeError as exc:
        raise ValueError(f"agent.actor ({kind}): {exc}") from None
