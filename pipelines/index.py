"""Stage `index`: retrieval indexes over codebase/ and RAMP retrieval accuracy (paper Tables 4-5).

Writes to ``data/index/``: ``manifest.json`` (program ids, tasks and content hashes) and
``sbert_vectors.npy`` (+ ``.json``: the corpus the vectors belong to) for the sentence-embedding
scorer; and to ``reports/data/index.json`` (``index.metrics``; headline: ``index.headline``): retrieval accuracy on
instructions sampled from the suite (the single-modal text prompt of ``index.episodes`` seeds per
task, at each task's first level): is a program of the episode's task ranked first (top-1) /
among the returned ones (top-k)?
Per coarse scorer (TF-IDF, BM25, sentence embeddings; coarse stage only) and per lambda of the
full coarse-to-fine pipeline, plus the ablations (no coarse, no rewriter, no rerank, random).

Commands:
    python -m pipelines.index
    python -m pipelines.index index.episodes=10 index.lambdas=[0,0.25,1]

Example:
    >>> from pipelines.planning.rewriter import suite_vocabulary
    >>> vocab = suite_vocabulary()
    >>> "red swirl" in vocab.textures and "L-shaped block" in vocab.shapes
    True
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Sequence

from omegaconf import DictConfig, OmegaConf

from pipelines.config import repo_path, stage_main

log = logging.getLogger("pipelines.index")


_abs = repo_path  # one definition: pipelines.config.repo_path


def sample_instructions(suite_name: str, episodes: int, seed_start: int) -> list[tuple[str, str]]:
    """(task, text prompt) pairs: ``episodes`` seeds per task at its first level."""
    from pipelines.tasks import get_task, load_suite, task_names

    suite = load_suite(suite_name)
    out = []
    for task in task_names(suite_name):
        level = suite.level(suite.levels_of(task)[0])
        t = get_task(suite_name, task)
        for s in range(seed_start, seed_start + episodes):
            out.append((task, t.sample(level, s).text_prompt))
    return out


def accuracy(retriever, queries: Sequence[tuple[str, str]], random_k: int | None = None) -> dict:
    """Top-1 and top-k task accuracy of ``retriever`` on (task, instruction) pairs."""
    top1 = topk = 0
    for k, (task, text) in enumerate(queries):
        hits = retriever.random_baseline(random_k, seed=k) if random_k else retriever.retrieve(text)
        ranked = sorted(hits, key=lambda h: h.rank)
        top1 += task in ranked[0].tasks
        topk += any(task in h.tasks for h in ranked)
    n = max(1, len(queries))
    return {"top1": round(top1 / n, 4), "topk": round(topk / n, 4), "queries": len(queries)}


def _config(cfg: DictConfig, **changes):
    from pipelines.planning.retrieval import RetrievalConfig

    base = OmegaConf.to_container(cfg.retrieval, resolve=True)
    base.update(changes)
    base["doc_fields"] = tuple(base.get("doc_fields", ("instruction", "annotation")))
    return RetrievalConfig(**base)


def run(cfg: DictConfig) -> dict:
    """Build the indexes and measure retrieval accuracy; returns the metrics dict."""
    from pipelines.planning.codebase import load_codebase, manifest, program_document
    from pipelines.planning.retrieval import Retriever, SbertScorer, load_sentence_model
    from pipelines.planning.rewriter import OfflineRewriter, suite_vocabulary

    ic = cfg.index
    programs = load_codebase(_abs(ic.codebase))
    out_dir = _abs(ic.out_dir)
    tmp_dir = out_dir.with_name(f".{out_dir.name}.tmp{os.getpid()}")
    tmp_dir.mkdir(parents=True, exist_ok=True)
    man = manifest(programs)
    (tmp_dir / "manifest.json").write_text(json.dumps(man, indent=1) + "\n")
    model = load_sentence_model()
    base_cfg = _config(cfg)
    sbert = SbertScorer(model).fit([program_document(p, base_cfg.doc_fields) for p in programs])
    sbert.save_vectors(tmp_dir / "sbert_vectors.npy")

    queries = sample_instructions(cfg.suite.name, int(ic.episodes), int(ic.seed_start))
    rewriter = OfflineRewriter(suite_vocabulary())

    def retriever(**changes) -> Retriever:
        return Retriever(programs, _config(cfg, **changes), sentence_model=model, rewriter=rewriter)

    metrics: dict = {"programs": len(programs), "queries": len(queries),
                     "tasks_covered": sorted({t for p in programs for t in p.tasks}),
                     "coarse": {}, "lambda": {}, "ablations": {}}
    k = int(base_cfg.fine_k)
    for method in ("tfidf", "bm25", "sbert"):
        metrics["coarse"][method] = accuracy(retriever(method=method, use_rerank=False, coarse_k=k,
                                                       fine_k=k), queries)
    for lam in ic.lambdas:
        metrics["lambda"][f"{float(lam):g}"] = accuracy(retriever(lam=float(lam)), queries)
    metrics["ablations"] = {
        "full": accuracy(retriever(), queries),
        "without_coarse": accuracy(retriever(use_coarse=False), queries),
        "without_rewriter": accuracy(retriever(use_rewriter=False), queries),
        "without_rerank": accuracy(retriever(use_rerank=False), queries),
        "without_ramp_random": accuracy(retriever(), queries, random_k=k),
    }
    metrics["config"] = OmegaConf.to_container(cfg.retrieval, resolve=True)
    # move into place only when complete, so a killed run leaves no half-written index
    if out_dir.exists():
        import shutil

        shutil.rmtree(out_dir)
    os.replace(tmp_dir, out_dir)
    mpath = _abs(ic.metrics)
    mpath.parent.mkdir(parents=True, exist_ok=True)
    mtmp = mpath.with_name(f".{mpath.name}.tmp{os.getpid()}")
    mtmp.write_text(json.dumps(metrics, indent=1) + "\n")
    os.replace(mtmp, mpath)
    log.info("indexed %d programs; full RAMP top-1 %.3f", len(programs), metrics["ablations"]["full"]["top1"])

    return metrics


def headline(cfg: DictConfig, metrics: dict):
    """``index.top1`` and ``index.topk``: full RAMP (the configured retriever) on the suite's
    instructions; per scorer, lambda and ablation: ``index.metrics`` (the report's Tables 4-5)."""
    from pipelines.headline import Headline, rnd

    full = metrics.get("ablations", {}).get("full", {})
    return Headline(cfg.index.get("headline"), "index", {"top1": rnd(full.get("top1")), "topk": rnd(full.get("topk"))})


def main(argv: Sequence[str] | None = None) -> int:
    return stage_main(run, argv, headline=headline)


if __name__ == "__main__":
    raise SystemExit(main())
