"""Stage `enrich`: the enriched test set (RoboMP²'s Table 3): evaluation episodes, reworded.

For every task in ``enrich.tasks``, every level it is in (``enrich.levels``) and the evaluation's
seeds (``enrich.seed_start`` / ``enrich.episodes``, by default ``eval``'s), the episode's
instruction is paraphrased (:mod:`pipelines.planning.paraphrase`: rules offline, an LLM with
``enrich.method=llm``) and written, with the original, to ``data/enriched/instructions.jsonl``
(one JSON object per line: suite, task, level, seed, prompt, text_prompt, original_prompt,
original_text, method). ``python -m pipelines.evaluate eval.instructions=data/enriched/instructions.jsonl``
then runs the same episodes with the new wording.

Also measured here (``reports/data/enriched.json``): RAMP's retrieval on the original and on the
reworded instructions (is a program of the episode's task ranked first?), per task.

Commands:
    python -m pipelines.enrich
    python -m pipelines.enrich enrich.tasks=[rotate] enrich.episodes=3
    python -m pipelines.enrich enrich.method=llm llm=openai     # paraphrases from a model, cached

Example:
    >>> import tempfile
    >>> from pipelines.config import compose
    >>> d = tempfile.mkdtemp()
    >>> m = run(compose(["enrich.tasks=[rotate]", "enrich.levels=[L1]", "enrich.episodes=2",
    ...                  f"enrich.out={d}/i.jsonl", f"enrich.metrics={d}/m.json"]))
    >>> m["episodes"], m["changed"]
    (2, 2)
"""

from __future__ import annotations

import json
import logging
import os
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from pipelines.config import ROOT, ConfigError, episodes_of, repo_path, stage_main

log = logging.getLogger("pipelines.enrich")


_abs = repo_path  # one definition: pipelines.config.repo_path


def _list(x) -> list:
    return [x] if isinstance(x, str) else list(x)


def paraphraser(cfg: DictConfig):
    """The paraphraser ``enrich.method`` names (``llm``: the ``llm`` group's backend, cached there)."""
    from pipelines.planning.paraphrase import LLMParaphraser, RuleParaphraser

    method = cfg.enrich.method
    if method == "rules":
        return RuleParaphraser()
    if method == "llm":
        from pipelines.planning.llm import make_backend

        llm = OmegaConf.to_container(cfg.llm, resolve=True)
        if llm.get("kind") == "offline":
            raise ConfigError("enrich.method=llm needs a language model: set llm=openai (or another backend); "
                              "the offline backend writes programs, not paraphrases")
        if llm.get("cache_dir") and not Path(llm["cache_dir"]).is_absolute():
            llm["cache_dir"] = str(ROOT / llm["cache_dir"])
        return LLMParaphraser(make_backend(llm))
    raise ConfigError(f"enrich.method must be 'rules' or 'llm', got {method!r}")


def episodes(cfg: DictConfig) -> list[tuple[str, str, int]]:
    """The (task, level, seed) triples to reword, in the evaluation's order."""
    from pipelines.tasks import task_names
    from pipelines.tasks.suite import suite_of

    ec, suite = cfg.enrich, suite_of(cfg)
    names = task_names(suite.name)
    tasks = names if ec.tasks in (None, "all") else _list(ec.tasks)
    bad = [t for t in tasks if t not in names]
    if bad:
        raise ConfigError(f"enrich.tasks: unknown task(s) {bad} of suite {suite.name}; valid: {names}")
    levels = None if ec.levels in (None, "all") else set(_list(ec.levels))
    if levels is not None and not levels <= set(suite.levels):
        raise ConfigError(f"enrich.levels: unknown {sorted(levels - set(suite.levels))}; valid: {suite.level_names()}")
    n = ec.episodes if ec.episodes is not None else episodes_of(cfg)  # null: the evaluation's count
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ConfigError(f"enrich.episodes must be a positive integer or null, got {ec.episodes!r}")
    seeds = range(int(ec.seed_start), int(ec.seed_start) + int(n))
    out = [(t, lv, s) for t, lv in suite.pairs() if t in tasks and (levels is None or lv in levels) for s in seeds]
    if not out:
        raise ConfigError(f"enrich.tasks={list(tasks)} x enrich.levels={ec.levels} selects no episode")
    return out


def retrieval_accuracy(cfg: DictConfig, rows: Sequence[dict]) -> dict:
    """RAMP's top-1 / top-k task accuracy on the original and on the reworded instructions, overall and
    per task (the agents' retrieval config)."""
    from pipelines.planning.codebase import load_codebase
    from pipelines.planning.retrieval import RetrievalConfig, Retriever
    from pipelines.planning.rewriter import OfflineRewriter, suite_vocabulary

    rc = OmegaConf.to_container(cfg.retrieval, resolve=True)
    rc["doc_fields"] = tuple(rc.get("doc_fields", ("instruction", "annotation")))
    retriever = Retriever(load_codebase(_abs(cfg.index.codebase)), RetrievalConfig(**rc),
                          rewriter=OfflineRewriter(suite_vocabulary()))
    out: dict = {}
    for key, field in (("original", "original_text"), ("enriched", "text_prompt")):
        per: dict[str, list[tuple[bool, bool]]] = {}
        for r in rows:
            ranked = sorted(retriever.retrieve(r[field]), key=lambda h: h.rank)
            per.setdefault(r["task"], []).append((r["task"] in ranked[0].tasks,
                                                  any(r["task"] in h.tasks for h in ranked)))
        hits = [h for v in per.values() for h in v]
        out[key] = {"top1": round(sum(a for a, _ in hits) / len(hits), 4),
                    "topk": round(sum(b for _, b in hits) / len(hits), 4), "queries": len(hits),
                    "per_task": {t: round(sum(a for a, _ in v) / len(v), 4) for t, v in per.items()}}
    return out


def _write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


def run(cfg: DictConfig) -> dict:
    """Write the reworded instructions and their metrics; returns the metrics dict."""
    from tqdm import tqdm

    from pipelines.tasks import get_task
    from pipelines.tasks.suite import suite_of

    suite = suite_of(cfg)
    todo = episodes(cfg)
    para = paraphraser(cfg)
    rows = []
    quiet = bool(os.environ.get("PIPELINES_NO_PROGRESS"))
    for task, level, seed in tqdm(todo, desc="enrich", unit="ep", disable=quiet):
        ep = get_task(suite.name, task).sample(suite.level(level), int(seed))
        p = para.paraphrase(ep.prompt, ep.text_prompt, int(seed))
        rows.append({"suite": suite.name, "task": task, "level": level, "seed": int(seed), "prompt": p.prompt,
                     "text_prompt": p.text_prompt, "original_prompt": ep.prompt, "original_text": ep.text_prompt,
                     "method": p.method})
    changed = sum(r["prompt"] != r["original_prompt"] for r in rows)
    metrics = {"suite": suite.name, "episodes": len(rows), "changed": changed,
               "distinct_wordings": len({r["prompt"] for r in rows}),
               "methods": dict(Counter(r["method"] for r in rows)),
               "tasks": list(dict.fromkeys(r["task"] for r in rows)),
               "retrieval": retrieval_accuracy(cfg, rows)}
    _write_atomic(_abs(cfg.enrich.out), "".join(json.dumps(r) + "\n" for r in rows))
    _write_atomic(_abs(cfg.enrich.metrics), json.dumps(metrics, indent=1) + "\n")
    r = metrics["retrieval"]
    log.info("reworded %d of %d instructions; retrieval top-1 %.3f (original %.3f)", changed, len(rows),
             r["enriched"]["top1"], r["original"]["top1"])
    return metrics


def headline(cfg: DictConfig, metrics: dict):
    """``enrich.original_top1`` and ``enrich.reworded_top1``: RAMP's retrieval top-1 on the original and
    on the reworded instructions; counts and methods: ``enrich.metrics``."""
    from pipelines.headline import Headline, rnd

    r = metrics.get("retrieval", {})
    return Headline(cfg.enrich.get("headline"), "enrich",
                    {"original_top1": rnd(r.get("original", {}).get("top1")),
                     "reworded_top1": rnd(r.get("enriched", {}).get("top1"))})


def main(argv: Sequence[str] | None = None) -> int:
    return stage_main(run, argv, headline=headline)


if __name__ == "__main__":
    raise SystemExit(main())
