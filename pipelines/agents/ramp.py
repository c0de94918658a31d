"""The RAMP agent (RoboMP²'s planner): retrieve programs, prompt an LLM, run its program sandboxed.

Per episode: the instruction (the episode's single-modal text prompt) goes through the
coarse-to-fine retriever over ``codebase/``, and with ``query: both`` (the default) so does the
prompt's template, the same instruction with its image placeholders ("Put the less daxer {dragged}
into the {base}."), no pixels: each program keeps the better of its two scores. The text rendering
alone loses what the images stood for (novel_adj's demo sentences vanish from "Put the darker letter
T into the ...", which then ranks a plain put-into program first), the template alone loses the
words that tell sweeps apart; ``query: text`` is the text prompt alone. The top examples (most relevant last unless the
reorder ablation is on) and the program API's docs form the prompt (paper Fig. 7); the LLM
backend's reply is reduced to one program (``extract_program``), which runs in the sandbox
against the program API backed by the configured perceptor.

Outcomes: no usable program -> ``planning_error``; a program that is rejected or raises ->
``code_error`` (the reason names the failing call); a program that ran but left the task undone
-> the env's verdict (``execution_failure`` / ``timeout``).

The default backend is ``offline``: it returns the top-1 retrieved program unchanged (an honest
retrieval-only baseline, named so in every table), so results measure retrieval + the codebase.

Example:
    >>> from omegaconf import OmegaConf
    >>> from pipelines.config import compose
    >>> agent = RampAgent(**{k: v for k, v in OmegaConf.to_container(compose(["agent=ramp"]).agent).items()
    ...                      if k != "_target_"})
    >>> agent.describe()["backend"]
    'offline (top-1 retrieved program)'
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

from pipelines.agents.base import EpisodeResult, finish
from pipelines.config import ROOT

ABLATIONS = ("none", "without_coarse", "without_rewriter", "without_reorder", "without_rerank",
             "without_ramp")
#: what the retriever is asked: the text prompt and the prompt's template, or the text prompt alone
QUERIES = ("both", "text")


class RampAgent:
    """Retrieval-augmented planner + sandboxed execution of the generated program."""

    def __init__(self, name: str = "ramp", codebase: str = "codebase", perceptor: str = "ground_truth",
                 retrieval: dict | None = None, llm: dict | None = None, ablation: str = "none",
                 max_actions: int = 30, timeout_s: float = 20.0, prompt_images: bool = False,
                 query: str = "both", perceptor_options: dict | None = None):
        from pipelines.perception import make_perceptor
        from pipelines.planning.codebase import load_codebase
        from pipelines.planning.llm import make_backend
        from pipelines.planning.retrieval import RetrievalConfig, Retriever
        from pipelines.planning.rewriter import OfflineRewriter, suite_vocabulary

        if ablation not in ABLATIONS:
            raise ValueError(f"agent.ablation must be one of {ABLATIONS}, got {ablation!r}")
        if query not in QUERIES:
            raise ValueError(f"agent.query must be one of {QUERIES}, got {query!r}")
        self.name, self.ablation, self.query = name, ablation, query
        root = Path(codebase)
        self.programs = load_codebase(root if root.is_absolute() else ROOT / root)
        rc = dict(retrieval or {})
        rc["doc_fields"] = tuple(rc.get("doc_fields", ("instruction", "annotation")))
        rc |= {"without_coarse": {"use_coarse": False}, "without_rewriter": {"use_rewriter": False},
               "without_reorder": {"reverse_order": False}, "without_rerank": {"use_rerank": False}}.get(ablation, {})
        self.retrieval_config = RetrievalConfig(**rc)
        self.retriever = Retriever(self.programs, self.retrieval_config,
                                   rewriter=OfflineRewriter(suite_vocabulary()))
        llm_cfg = dict(llm or {"kind": "offline"})
        if llm_cfg.get("cache_dir") and not Path(llm_cfg["cache_dir"]).is_absolute():
            llm_cfg["cache_dir"] = str(ROOT / llm_cfg["cache_dir"])
        self.backend = make_backend(llm_cfg)
        self.perceptor_name = perceptor
        self.perceptor_options = dict(perceptor_options or {})
        try:
            self.perceptor = make_perceptor(perceptor, **self.perceptor_options)
        except TypeError as exc:  # an option the perceptor does not take
            raise ValueError(f"agent.perceptor_options {self.perceptor_options} do not fit perceptor "
                             f"{perceptor!r}: {exc}") from exc
        self.max_actions, self.timeout_s = max_actions, timeout_s
        self.prompt_images = bool(prompt_images)  # RoboMP²'s multimodal planner: the prompt's images too
        if self.prompt_images and self.offline:
            raise ValueError(f"agent {name!r} shows the planner the prompt's images (prompt_images: true): it needs "
                             "a language model (e.g. llm=openai); the offline backend would ignore them and give "
                             "the text-only numbers under another name")
        self._calls = 0

    @property
    def offline(self) -> bool:
        """True when the backend is the deterministic offline one (no language model)."""
        from pipelines.planning.llm import CachedBackend, OfflineBackend

        b = self.backend.inner if isinstance(self.backend, CachedBackend) else self.backend
        return isinstance(b, OfflineBackend)

    def describe(self) -> dict[str, Any]:
        """What produced this agent's rows (tables print it)."""
        return {"agent": self.name, "ablation": self.ablation, "backend": self.backend.describe(),
                "retriever": self.retriever.describe(), "query": self.query, "perceptor": self.perceptor_name,
                **({"perceptor_options": self.perceptor_options} if self.perceptor_options else {}),
                "programs": len(self.programs), "planner_input": self.planner_input}

    @property
    def planner_input(self) -> str:
        """What the planner reads: the text prompt alone, or text + the prompt's images."""
        return "text + prompt images" if self.prompt_images else "text only"

    def prompt_messages(self, examples: list, instruction: str, images: dict | None = None,
                        rewritten: str | None = None) -> list:
        """The planner prompt (paper Fig. 7): API docs, the examples in the order given, the instruction,
        and with ``prompt_images`` each placeholder's top-camera image after its name."""
        from pipelines.planning.api import api_docs
        from pipelines.planning.prompt import build_prompt

        shown = {f"{{{k}}}": a["rgb_top"] for k, a in (images or {}).items() if "rgb_top" in a} \
            if self.prompt_images else {}
        return build_prompt(api_docs(), examples, instruction, images=shown)

    def retrieve(self, instruction: str, template: str | None = None) -> list:
        """The retriever's hits for the instruction; with ``query: both`` and a template (the prompt with
        its image placeholders), also for the template, each program at the better of its two final
        scores, the best ``fine_k`` re-ranked."""
        import dataclasses

        hits = self.retriever.retrieve(instruction)
        if self.query != "both" or not template or template.strip() == instruction.strip():
            return hits
        best = {h.program_id: h for h in hits}
        for h in self.retriever.retrieve(template):
            if h.program_id not in best or h.final > best[h.program_id].final:
                best[h.program_id] = h
        order = sorted(best.values(), key=lambda h: (-h.final, h.rank, h.program_id))[:len(hits)]
        return [dataclasses.replace(h, rank=k + 1) for k, h in enumerate(order)]

    def plan(self, instruction: str, seed: int, images: dict | None = None,
             template: str | None = None) -> tuple[str | None, list]:
        """(program source or None, the hits used) for one instruction (and its template, see
        :meth:`retrieve`)."""
        from pipelines.planning.extract import extract_program
        from pipelines.planning.llm import PlanContext

        if self.ablation == "without_ramp":
            hits = self.retriever.random_baseline(self.retrieval_config.fine_k, seed=seed)
        else:
            hits = self.retrieve(instruction, template)
        ranked = sorted(hits, key=lambda h: h.rank)
        shown = self.retriever.order_for_prompt(hits)
        examples = [self.retriever.program(h.program_id) for h in shown]
        messages = self.prompt_messages(examples, instruction, images)
        ctx = PlanContext(instruction, examples=[self.retriever.program(h.program_id) for h in ranked],
                          rewritten=self.retriever.rewrite(instruction))
        reply = self.backend.complete(messages, context=ctx)
        return extract_program(reply), ranked

    def run_episode(self, env, obs: dict, info: dict) -> EpisodeResult:
        from pipelines.planning.run import run_codebase_program

        instruction = env.episode.text_prompt
        images = info.get("prompt_assets") if self.prompt_images else None
        if self.prompt_images and images is None and hasattr(env, "prompt_assets"):
            images = env.prompt_assets()
        code, _ = self.plan(instruction, seed=int(env.episode.seed), images=images, template=env.episode.prompt)
        if code is None:
            return EpisodeResult(False, 0.0, 0, "planning_error", "the LLM reply holds no usable program")
        phash = hashlib.sha256(code.encode()).hexdigest()[:12]
        outcome = run_codebase_program(env, code, self.perceptor, obs=obs, info=info,
                                       max_actions=self.max_actions, timeout_s=self.timeout_s)
        steps = env.state.steps
        final = env.last_info if getattr(env, "last_info", None) else {}
        if final.get("outcome") not in (None, "ongoing"):
            return finish(final, steps, phash)
        status = str(getattr(outcome.status, "value", outcome.status))
        if status != "ok":
            # any rejected or failing program is a code_error; the message says which call failed
            # (with the ground-truth perceptor a missing object means the wrong program was retrieved)
            return EpisodeResult(False, float(final.get("score", 0.0)), steps, "code_error",
                                 f"{status}: {outcome.message}"[:500], phash)
        return EpisodeResult(False, float(final.get("score", 0.0)), steps, "execution_failure",
                             "the program finished before the task was done", phash)
