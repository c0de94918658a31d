"""CaP- and Instruct2Act-style planners: one fixed, human-selected prompt of k examples, no retrieval.

RoboMP²'s Table 1 compares its retrieved examples against planners whose prompt holds the same
hand-picked examples for every instruction (Code as Policies; Instruct2Act, which also perceives
with a detector + CLIP, our ``classical`` perceptor). This agent is that baseline: the prompt
shows ``examples`` (program ids from ``codebase/``) in the order given, whatever the instruction.

A suite whose tasks need other skills has its own fixed examples (``suite_examples``: ravens,
where the whole abstract instruction gets one program, as MultiReAct's CaP baseline).

With the ``offline`` backend (no language model) it executes the shown example that best matches
the instruction (ranked by the same scorers RAMP uses, but only among the k fixed examples), and
every table names it so: the fair offline counterpart of "fixed examples vs retrieved examples".
With a real backend the model writes the program from the fixed prompt.

Example:
    >>> from omegaconf import OmegaConf
    >>> from pipelines.config import compose
    >>> cfg = OmegaConf.to_container(compose(["agent=cap"]).agent)
    >>> agent = FixedPromptAgent(**{k: v for k, v in cfg.items() if k != "_target_"})
    >>> agent.describe()["backend"]
    'offline (executes the best-matching of the 5 fixed examples)'
    >>> code, hits = agent.plan("Rotate the red block 30 degrees.", seed=0)
    >>> hits[0].program_id
    'rotate_by_angle'
"""

from __future__ import annotations

from typing import Any

from pipelines.agents.ramp import RampAgent


class FixedPromptAgent(RampAgent):
    """A planner prompted with the same k examples for every instruction (see the module docstring)."""

    def __init__(self, name: str = "cap", examples: list[str] | tuple[str, ...] = (),
                 suite_examples: dict[str, list[str]] | None = None, **kw: Any):
        if kw.get("ablation", "none") != "none":
            raise ValueError(f"agent {name!r}: a fixed-prompt planner has no retrieval to ablate")
        super().__init__(name=name, **kw)
        self.examples, self.matcher = self._example_set(name, "examples", examples)
        # a suite whose tasks need other skills (ravens) has a fixed prompt of its own
        self.suite_sets = {suite: self._example_set(name, f"suite_examples.{suite}", ids)
                           for suite, ids in (suite_examples or {}).items()}
        self._default = (self.examples, self.matcher)

    def _example_set(self, name: str, field: str, examples) -> tuple[list, Any]:
        """(the fixed examples, a matcher ranking only them), checked against the codebase."""
        from pipelines.planning.retrieval import RetrievalConfig, Retriever
        from pipelines.planning.rewriter import OfflineRewriter, suite_vocabulary

        ids = list(examples)
        if not ids:
            raise ValueError(f"agent {name!r}: {field} must list the program ids of the fixed prompt")
        known = {p.id: p for p in self.programs}
        missing = [i for i in ids if i not in known]
        if missing:
            raise ValueError(f"agent {name!r}: {field}: no program(s) {missing} in the codebase; "
                             f"known: {sorted(known)}")
        if len(set(ids)) != len(ids):
            raise ValueError(f"agent {name!r}: {field} lists a program twice: {ids}")
        shown = [known[i] for i in ids]
        k = len(ids)
        base = {f: getattr(self.retrieval_config, f) for f in self.retrieval_config.__dataclass_fields__}
        # the best match among the fixed examples only: RAMP's scorers, every example a candidate
        return shown, Retriever(shown, RetrievalConfig(**(base | {"coarse_k": k, "fine_k": k})),
                                rewriter=OfflineRewriter(suite_vocabulary()))

    def describe(self) -> dict[str, Any]:
        d = super().describe()
        k = len(self.examples)
        d |= {"retriever": f"none (a fixed prompt of {k} examples: {', '.join(p.id for p in self.examples)})",
              "examples": [p.id for p in self.examples]}
        if self.suite_sets:
            d["suite_examples"] = {s: [p.id for p in ex] for s, (ex, _) in self.suite_sets.items()}
        if self.offline:
            d["backend"] = f"offline (executes the best-matching of the {k} fixed examples)"
        return d

    def run_episode(self, env, obs: dict, info: dict):
        """The episode with its suite's fixed prompt (``suite_examples``), else the default one."""
        suite = getattr(getattr(env, "suite", None), "name", None)
        self.examples, self.matcher = self.suite_sets.get(suite, self._default)
        return super().run_episode(env, obs, info)

    def plan(self, instruction: str, seed: int, images: dict | None = None,
             template: str | None = None) -> tuple[str | None, list]:
        """(program source or None, the fixed examples ranked by how well they match the text prompt;
        the template is not read: the baseline's prompt is fixed, not retrieved)."""
        from pipelines.planning.extract import extract_program
        from pipelines.planning.llm import PlanContext

        ranked = sorted(self.matcher.retrieve(instruction), key=lambda h: h.rank)
        messages = self.prompt_messages(self.examples, instruction, images)  # the same prompt every time
        ctx = PlanContext(instruction, examples=[self.matcher.program(h.program_id) for h in ranked])
        reply = self.backend.complete(messages, context=ctx)
        return extract_program(reply), ranked
