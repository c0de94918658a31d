"""Stage `train_reward`: MultiReAct's CLIP-style reward, trained on demo frames and checked against ground truth.

Reads the demos stage's LeRobot dataset (``reward.demos_dir``, suite ``reward.suite``) and every
dataset of ``reward.more_suites`` (the ravens demos): per episode the top camera's frame 0 and the
settled last frame of every sub-goal (the boundary frames), and the sub-goals' sentences and
assertions (``meta/subgoals.jsonl``). Per suite, the last ``reward.test_per_task`` episodes of every
task (by seed) are held out for test, as for the captioner, and the ``reward.val_per_task`` before
them for validation (the curve points; tuning looks at these only). Training uses every suite's
remaining episodes together. The frozen tower's features of every boundary frame are computed
once and cached (:class:`pipelines.models.demo_clips.FrameCache`).

Training examples (:func:`pipelines.models.demo_clips.reward_examples`): (frame where the sub-goal
started, frame now, sub-instruction, holds) - after / before each sub-goal, with ``extended`` later
boundaries while the sub-goal still holds, with ``other_pairs`` earlier sub-goals' changes judged
against a later sentence (it does not hold yet), plus ``foreign_negatives`` (another episode's
sentence whose object is not in the scene).
Loss: positive-vs-negative cross-entropy + in-batch CLIP loss (:meth:`pipelines.models.reward.RewardModel.loss`).

Evaluation: agreement of the reward's decision (positive scores >= negative) with the ground
truth on the held-out episodes' direct pairs (the frame before and the frame after each
sub-goal, both judged from the sub-goal's start frame): ``test_id`` (held-out episodes of the
training tasks), ``val``, and, from ``reward.heldout_dir`` (the ``demos_heldout`` stage),
``test_L2`` (texture pools swapped) and ``test_L3`` (held-out shapes and textures); a further
suite's sets carry its name (``ravens/test_id``) and ``per_suite`` groups them; overall, before /
after, per sub-goal kind and per task, ``other_agreement`` on the "other" pairs (with the start
frame, "before" alone is easy: nothing changed), plus the extended pairs. The direct pairs alone do
not show that the reward reads the sentence: a detector of "the frame changed since the start"
(``change_detector``, computed beside) agrees on every one of them. ``discriminative_agreement`` pools
the pairs where it fails by construction - ``other`` (a real change that is not this sub-goal) and
``swapped`` (this change, another object's or place's sentence) - which a reward must read the
sentence to get right (the detector scores 0 there). Outputs:
``reward.out_dir`` (models/reward/: config.json, tokenizer/, model.safetensors, adapter/ when LoRA
is on, metrics.json), the learning curve (``reward.curve`` .csv/.json, ``reward.figure``), the
headline figures for DVC (``reward.headline``); checkpoints in ``reward.checkpoint_dir``.

Commands:
    python -m pipelines.train_reward
    python -m pipelines.train_reward reward.train.max_steps=30
    python -m pipelines.train_reward --params params.yaml
    accelerate launch --num_processes 2 --cpu -m pipelines.train_reward reward.train.threads=1

Example:
    >>> from pipelines.config import compose
    >>> cfg = with_group(compose(), "reward")
    >>> model_config(cfg).pool, cfg.reward.out_dir
    (2, 'models/reward')
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf

from pipelines.config import ROOT, repo_path, stage_main, with_group

log = logging.getLogger("pipelines.train_reward")


_abs = repo_path  # one definition: pipelines.config.repo_path


def model_config(cfg: DictConfig, episodes: Sequence = ()):
    """The :class:`~pipelines.models.reward.RewardConfig` of ``cfg.reward.model``; with the training
    ``episodes``, object tags (``reward.tag_heads``) named from the tower's classes."""
    from pipelines.models.demo_clips import object_tags
    from pipelines.models.reward import RewardConfig

    d = OmegaConf.to_container(cfg.reward.model, resolve=True)
    if episodes and d.get("clip_source", "config") == "config" and d.get("vision_source") not in ("scratch", "clip"):
        d["tags"] = object_tags(_abs(d["vision_source"]), list(cfg.reward.get("tag_heads") or []), episodes)
    try:
        return RewardConfig(**d)
    except TypeError as exc:
        raise ValueError(f"reward.model: {exc} (valid keys: {sorted(RewardConfig.__dataclass_fields__)})") from exc


def _inputs(model, cache, name: str, examples: Sequence):
    """The vision side's inputs of examples of one set: (B, ...) current frames, or (B, 2, ...) (start, now)."""
    import torch

    now = torch.stack([cache.get(name, ex.episode, ex.frame) for ex in examples])
    if model.config.frames > 1:
        start = torch.stack([cache.get(name, ex.episode, ex.start) for ex in examples])
        now = torch.stack([start, now], 1)
    if not model.caches_features:
        now = model.pixel_values(now)
    return now


def _texts(model, examples: Sequence) -> tuple[list[str], list[str], list[str]]:
    """(positives, negatives, sentences): from the sentences (``condition: sentence``) or the labels' pairs."""
    sentences = [ex.text for ex in examples]
    if model.config.condition == "sentence":
        pos, neg = model.assertions(sentences)
        return pos, neg, sentences
    return [ex.positive for ex in examples], [ex.negative for ex in examples], sentences


def judge_examples(model, cache, name: str, examples: Sequence, batch_size: int) -> np.ndarray:
    """The reward's decision (positive >= negative) for every example of one set."""
    out = []
    for s in range(0, len(examples), batch_size):
        part = examples[s:s + batch_size]
        pos, neg, sentences = _texts(model, part)
        out.append(model.judge(_inputs(model, cache, name, part), pos, neg, features=True, sentences=sentences))
    return np.concatenate(out) if out else np.zeros(0, dtype=bool)


def agreement(model, cache, name: str, episodes: list, examples: Sequence, batch_size: int) -> dict[str, Any]:
    """Agreement with the ground truth on the direct pairs (the frame before and after each sub-goal):
    overall, before / after, per sub-goal kind and per task; ``other_agreement`` on the "other" pairs
    (another sub-goal's change judged against this one's sentence) and ``all_agreement`` on both."""
    if not examples:
        return {"pairs": 0}
    said = judge_examples(model, cache, name, examples, batch_size)
    truth = np.array([ex.holds for ex in examples])
    ok = said == truth
    direct = np.array([ex.direct for ex in examples])
    other = np.array([ex.pair == "other" for ex in examples])
    swapped = np.array([ex.pair == "swapped" for ex in examples])

    def rate(mask) -> float | None:
        return round(float(ok[mask].mean()), 4) if mask.any() else None

    # what a detector of "something changed since the start frame" says (it never reads the sentence): it is
    # right on every direct pair (before: start = now) and wrong on every discriminative one
    changed = np.array([ex.start != ex.frame for ex in examples])
    discriminative = other | swapped

    def base_rate(mask) -> float | None:
        return round(float((changed == truth)[mask].mean()), 4) if mask.any() else None

    kinds = np.array([episodes[ex.episode].sub_instructions[ex.subgoal].get("kind", "?") for ex in examples])
    tasks = np.array([episodes[ex.episode].task for ex in examples])
    return {"pairs": int(direct.sum()), "agreement": rate(direct), "after_agreement": rate(direct & truth),
            "before_agreement": rate(direct & ~truth), "said_holds_rate": round(float(said[direct].mean()), 4),
            "other_pairs": int(other.sum()), "other_agreement": rate(other), "all_agreement": rate(direct | other),
            "swapped_pairs": int(swapped.sum()), "swapped_agreement": rate(swapped),
            "discriminative_agreement": rate(discriminative),
            "change_detector": {"agreement": base_rate(direct), "discriminative_agreement": base_rate(discriminative)},
            "per_kind": {k: {"pairs": int((direct & (kinds == k)).sum()), "agreement": rate(direct & (kinds == k)),
                             "other_agreement": rate(other & (kinds == k)),
                             "swapped_agreement": rate(swapped & (kinds == k))} for k in sorted(set(kinds))},
            "per_task": {t: {"pairs": int((direct & (tasks == t)).sum()), "agreement": rate(direct & (tasks == t)),
                             "other_agreement": rate(other & (tasks == t))} for t in sorted(set(tasks))}}


def load_sets(rc: DictConfig) -> tuple[dict[str, list], dict[str, str]]:
    """Episodes per set: ``train`` (every suite's), then per suite ``val`` / ``test_id`` (the last
    ``val_per_task`` / ``test_per_task`` episodes of each task, by seed) and the held-out levels
    (``test_L2`` ...); the primary suite's sets keep their plain names, another suite's are prefixed
    (``ravens/test_id``). Returns (sets, the suite of each set)."""
    from pipelines.models.demo_clips import load_demo_episodes, split_by_task

    sources = {str(rc.get("suite", "vima")): {"demos_dir": rc.demos_dir, "heldout_dir": rc.get("heldout_dir"),
                                              "repo_id": rc.repo_id}}
    for name, spec in (rc.get("more_suites") or {}).items():
        if spec:
            sources[str(name)] = dict(spec)
    sets: dict[str, list] = {"train": []}
    suite_of: dict[str, str] = {}
    for k, (suite, spec) in enumerate(sources.items()):
        prefix = "" if k == 0 else f"{suite}/"
        root = _abs(spec["demos_dir"])
        if k and not (root / "meta" / "info.json").exists():
            log.warning("reward: %s does not exist: suite %s is skipped (run its demos stage)", root, suite)
            continue
        eps = load_demo_episodes(root, rc.camera, None, spec["repo_id"], keep="boundaries")
        train, test = split_by_task(eps, int(rc.test_per_task))
        train, val = split_by_task(train, int(rc.get("val_per_task", 0)))
        sets["train"] += train
        for split, part in (("val", val), ("test_id", test)):
            sets[prefix + split], suite_of[prefix + split] = part, suite
        held = _abs(spec["heldout_dir"]) if spec.get("heldout_dir") else None
        if held is not None and (held / "meta" / "info.json").exists():
            for ep in load_demo_episodes(held, rc.camera, None, spec["repo_id"], keep="boundaries"):
                sets.setdefault(f"{prefix}test_{ep.level}", []).append(ep)
                suite_of[f"{prefix}test_{ep.level}"] = suite
        elif held is not None:
            log.warning("reward: %s does not exist: no out-of-distribution evaluation of %s (run the demos_heldout "
                        "stage)", held, suite)
    _release_memory()  # decoding keeps whole videos for a while (GBs); only the boundary frames stay
    return sets, suite_of


def _release_memory() -> None:
    """Give freed heap memory back to the OS (glibc keeps it otherwise: RSS stayed at 7 GB after loading)."""
    import ctypes
    import gc

    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):  # not glibc: nothing to trim
        pass


def run(cfg: DictConfig) -> dict[str, Any]:
    """Train and evaluate the reward model; returns (and writes) its metrics."""
    import torch

    from pipelines.datasets.scenes import staged_output, write_json
    from pipelines.models.captioner import Renamer
    from pipelines.models.demo_clips import (
        FrameCache,
        code_hash,
        dataset_hash,
        renamable_classes,
        reward_examples,
        sidecar_hash,
        swapped_examples,
        tower_hash,
    )
    from pipelines.models.reward import RewardModel, apply_lora, build_tokenizer
    from pipelines.models.training import EpochSampler, Phase, TrainConfig, train_phases, trainable_summary

    cfg = with_group(cfg, "reward")
    rc = cfg.reward
    mcfg = model_config(cfg)
    tc = TrainConfig.from_dict(OmegaConf.to_container(rc.train, resolve=True)) if rc.train.max_steps else None
    lc = OmegaConf.to_container(rc.lora, resolve=True)
    ltc = TrainConfig.from_dict(lc["train"]) if lc["enabled"] else None
    if tc is None and ltc is None:
        raise ValueError("reward: nothing to train (train.max_steps is 0 and lora.enabled is false)")
    threads = (tc or ltc).threads
    if threads:
        torch.set_num_threads(int(threads))

    # -- data
    t0 = time.perf_counter()
    demos = _abs(rc.demos_dir)
    sets, suite_of = load_sets(rc)
    train_eps = sets["train"]
    others = bool(rc.get("other_pairs", True))
    train_ex = reward_examples(train_eps, extended=bool(rc.extended), others=others)
    swapped = str(rc.model.get("condition", "sentence")) == "sentence"  # counterfactual sentences need no pairs
    if swapped and bool(rc.get("swapped_pairs", False)):
        train_ex += swapped_examples(train_eps)
    evals = {name: reward_examples(eps, others=True) + (swapped_examples(eps) if swapped else [])
             for name, eps in sets.items() if name != "train"}
    log.info("reward: %s episodes, %d training pairs, eval pairs %s, loaded in %.1f s",
             {k: len(v) for k, v in sets.items()}, len(train_ex), {k: len(v) for k, v in evals.items()},
             time.perf_counter() - t0)

    # -- model
    mcfg = model_config(cfg, train_eps)  # object tags named from the training episodes
    corpus = sorted({t for ep in train_eps for s in ep.sub_instructions for t in (s["positive"], s["negative"])})
    if mcfg.condition == "sentence":
        texts = sorted({s["text"] for ep in train_eps for s in ep.sub_instructions})
        corpus = texts + [mcfg.positive_template.format("") + " " + mcfg.negative_template.format("")]
    tok = build_tokenizer(mcfg, corpus + [t for names in mcfg.tags.values() for t in names])
    torch.manual_seed(int(cfg.seed))
    model = RewardModel(mcfg, tok, root=ROOT)
    prepare = model.base.vision_model.features if model.caches_features else (lambda x: x)
    cache = FrameCache(sets, prepare, int(rc.eval_batch_size), half=model.caches_features)
    foreign = float(rc.get("foreign_negatives", 0.0))
    rename_p = float(rc.get("rename_objects", 0.0))
    renamers = {h: Renamer(mcfg.tags[h], renamable_classes(_abs(mcfg.vision_source), h, train_eps))
                for h in mcfg.tags} if rename_p > 0 else {}
    present = [{str(o.get("description")) for o in ep.objects} for ep in train_eps]
    eval_n = rc.get("eval_pairs")
    curve_sets = [n for n in sets if n.endswith("val")] or [n for n in sets if n.endswith("test_id")]

    def make_batch_fn(config: TrainConfig):
        def batch_fn(step: int, rank: int, world: int):
            idx = EpochSampler(len(train_ex), config.batch_size, config.seed).indices(step, rank, world)
            exs = [train_ex[i] for i in idx]
            # foreign sentences: a sub-goal of another episode whose object is not in this scene cannot hold
            rng = np.random.default_rng([config.seed, step, rank, 11])
            for j in np.nonzero(rng.random(len(exs)) < foreign)[0]:
                other = train_ex[int(rng.integers(len(train_ex)))]
                moved = (train_eps[other.episode].sub_instructions[other.subgoal].get("objects") or [None])[0]
                if other.episode != exs[j].episode and moved not in present[exs[j].episode]:
                    exs[j] = dataclasses.replace(exs[j], positive=other.positive, negative=other.negative,
                                                 text=other.text, holds=False)
            pos, neg, sentences = _texts(model, exs)
            batch: dict[str, Any] = {}
            if renamers and rng.random() < rename_p:  # counterfactual object names (assertions and tags alike)
                batch["renaming"] = {}
                for head, r in renamers.items():
                    perm = r.permutation(rng)
                    pos, neg, sentences = ([r.apply(t, perm)[0] for t in texts] for texts in (pos, neg, sentences))
                    batch["renaming"][head] = r.apply("", perm)[1]
            return {**batch, "pixel_values": _inputs(model, cache, "train", exs), "positive": pos, "negative": neg,
                    "sentence": sentences, "holds": torch.tensor([ex.holds for ex in exs])}
        return batch_fn

    def eval_fn(m, step):  # curve points on the validation sets (tuning never looks at the test sets)
        out = {}
        for name in curve_sets:
            exs = evals[name][: int(eval_n)] if eval_n else evals[name]
            res = agreement(m, cache, name, sets[name], exs, int(rc.eval_batch_size))
            if res.get("pairs"):
                key = name.replace("/", "_")
                out[f"{key}_agreement"] = res["agreement"] or 0.0
                for extra in ("other", "swapped"):
                    if res.get(f"{extra}_agreement") is not None:
                        out[f"{key}_{extra}_agreement"] = res[f"{extra}_agreement"]
        return out

    def loss_fn(m, batch):
        return m.loss(batch)

    trained_on = [demos] + [_abs(spec["demos_dir"]) for spec in (rc.get("more_suites") or {}).values()
                            if spec and (_abs(spec["demos_dir"]) / "meta" / "info.json").exists()]
    base_fp = {"model": mcfg.to_dict(), "seed": int(cfg.seed), "data": sidecar_hash(demos), "foreign": foreign,
               "dataset": [dataset_hash(d) for d in trained_on],  # the frames' bytes, not only the labels
               "rename": rename_p, "others": others, "swapped": bool(rc.get("swapped_pairs", False)),
               "sets": {k: len(v) for k, v in sets.items()},
               "more_suites": OmegaConf.to_container(rc.get("more_suites") or {}, resolve=True),
               "code": code_hash(*code_modules()), "tower": tower_hash(mcfg.vision_source),
               "extended": bool(rc.extended),
               "test_per_task": int(rc.test_per_task), "val_per_task": int(rc.get("val_per_task", 0))}
    plan = [Phase("base", tc, make_batch_fn(tc))] if tc is not None else []
    if ltc is not None:
        plan.append(Phase("lora", ltc, make_batch_fn(ltc), fingerprint={"lora": {k: v for k, v in lc.items()
                                                                                  if k != "train"}},
                          prepare=lambda m: apply_lora(m, int(lc["r"]), int(lc["alpha"]), float(lc["dropout"]),
                                                       tuple(lc["target_modules"]), tuple(lc["train_modules"]))))
    trained = train_phases("reward", model, plan, loss_fn, checkpoint_dir=_abs(rc.checkpoint_dir),
                           fingerprint_base=base_fp, eval_fn=eval_fn)
    model, curve, phases = trained.model, trained.curve, trained.phases
    if not trained.is_main:
        return {}

    # -- evaluation
    model.eval()
    bs = int(rc.eval_batch_size)
    metrics: dict[str, Any] = {
        "profile": cfg.get("profile", "default"),
        "train": {"phases": phases, "minutes": trained.minutes,
                  "episodes": len(train_eps), "pairs": len(train_ex), "vocabulary": len(tok),
                  **trainable_summary(model)},
        "train_agreement": agreement(model, cache, "train", train_eps, reward_examples(train_eps), bs).get("agreement"),
    }
    t1 = time.perf_counter()
    for name, exs in evals.items():
        if not exs:
            continue
        metrics[name] = agreement(model, cache, name, sets[name], exs, bs)
        metrics[name]["extended"] = agreement(model, cache, name, sets[name],
                                              reward_examples(sets[name], extended=True), bs).get("agreement")
    metrics["per_suite"] = {}
    for name, suite in suite_of.items():  # the same figures, grouped by suite (issue 11: vima and ravens)
        if metrics.get(name, {}).get("pairs"):
            metrics["per_suite"].setdefault(suite, {})[name.split("/")[-1]] = {
                k: metrics[name][k] for k in ("pairs", "agreement", "after_agreement", "before_agreement",
                                              "other_pairs", "other_agreement", "all_agreement",
                                              "swapped_pairs", "swapped_agreement", "discriminative_agreement")}
    metrics["latency_ms_per_pair"] = _latency(model, evals.get("test_id", []))
    metrics["eval_seconds"] = round(time.perf_counter() - t1, 1)
    if metrics.get("test_id", {}).get("pairs"):
        metrics["test_id_agreement"] = metrics["test_id"]["agreement"]
        metrics["test_id_other_agreement"] = metrics["test_id"]["other_agreement"]
        metrics["test_id_discriminative_agreement"] = metrics["test_id"]["discriminative_agreement"]
        ood = [metrics[k]["agreement"] for k in metrics if k.startswith("test_L") and metrics[k].get("agreement")]
        if ood:
            metrics["test_ood_agreement"] = round(float(np.mean(ood)), 4)
        metrics["target_agreement"] = float(rc.target_agreement)
        metrics["target_reached"] = bool((metrics["test_id_agreement"] or 0) >= float(rc.target_agreement))
    for name in suite_of:
        if "/" in name and name.endswith("test_id") and metrics.get(name, {}).get("pairs"):
            metrics[f"{name.split('/')[0]}_agreement"] = metrics[name]["agreement"]
    with staged_output(_abs(rc.out_dir)) as tmp:
        model.save_pretrained(tmp)
        write_json(tmp / "metrics.json", metrics)
        (tmp / "README.md").write_text(readme(rc, metrics))
    curve.save(_abs(str(rc.curve) + ".csv"), _abs(str(rc.curve) + ".json"))
    curve.save_split(_abs(str(rc.curve)))  # <curve>_train.csv / <curve>_eval.csv for dvc plots
    curve.plot(_abs(rc.figure), "reward (CLIP-style dual encoder): loss and validation agreement with ground truth",
               metrics=[f"{n.replace('/', '_')}_agreement" for n in curve_sets] + ["pair_acc"])
    log.info("reward: held-out agreement %s (ood %s)", metrics.get("test_id_agreement"),
             metrics.get("test_ood_agreement"))
    return metrics


def _latency(model, examples: Sequence, n: int = 20) -> float | None:
    """Milliseconds per single reward from the image(s) (tower included)."""
    import torch

    if not examples:
        return None
    shape = (1, model.config.frames, 3, *model.config.image_size) if model.config.frames > 1 else \
        (1, 3, *model.config.image_size)
    x = torch.rand(*shape)
    pos, neg, sentences = _texts(model, examples[:1])
    with torch.no_grad():
        model.judge(x, pos, neg, sentences=sentences)
        t = time.perf_counter()
        for _ in range(n):
            model.judge(x, pos, neg, sentences=sentences)
    return round((time.perf_counter() - t) / n * 1000, 2)


def readme(rc: DictConfig, metrics: dict[str, Any]) -> str:
    """The README of the model folder: what it is, how to load it, its headline figures."""
    def f(v) -> str:
        return "-" if v is None else f"{v:.3f}"

    rows = "\n".join(f"| {k} | {v['pairs']} | {f(v['agreement'])} | {f(v['after_agreement'])} | "
                     f"{f(v['before_agreement'])} | {v.get('other_pairs', 0)} | {f(v.get('other_agreement'))} | "
                     f"{v.get('swapped_pairs', 0)} | {f(v.get('swapped_agreement'))} | "
                     f"{f(v.get('discriminative_agreement'))} |"
                     for k, v in metrics.items() if isinstance(v, dict) and v.get("pairs")
                     and k.split("/")[-1].startswith(("test_", "val")))
    return f"""# {rc.out_dir}: MultiReAct reward (CLIP-style dual encoder)

Written by `python -m pipelines.train_reward` (stage `train_reward`), profile `{metrics['profile']}`, from
`{rc.demos_dir}`: {metrics['train']['episodes']} training episodes, {metrics['train']['pairs']} (frame, assertion)
pairs, {metrics['train']['minutes']} training minutes. Files: `config.json`, `tokenizer/`, `model.safetensors`
(every non-LoRA weight, the frozen tower's included), `adapter/` when LoRA is on, `metrics.json`.

```python
from pipelines.models.reward import sentence_reward
r = sentence_reward(start_frame, frame, "put the red block into the blue bowl", n_subgoals,
                    model="{rc.out_dir}")   # 1/N or 0
```

Agreement of the reward's decision (positive >= negative) with the ground truth on the frame before and
the frame after each held-out sub-goal, both judged from the frame where the sub-goal started ("agreement");
"other": the change of an earlier sub-goal judged against a later one's sentence (it must not hold yet);
"swapped": the sub-goal's own change judged against a sentence naming another object, place or angle;
"discriminative": other and swapped pooled. A detector of "the frame changed" (it never reads the sentence)
agrees on every direct pair and on no discriminative one: only the discriminative column shows the reward
reads what the sentence says.
Sets: `val` / `test_id` (held-out episodes of the training tasks), `test_L2` / `test_L3` (other levels),
prefixed by the suite for suites other than the first (`ravens/test_id`).

| set | pairs | agreement | after | before | other pairs | other | swapped pairs | swapped | discriminative |
|---|---|---|---|---|---|---|---|---|---|
{rows}

Target (issue 5): agreement >= {rc.target_agreement} (reached: {metrics.get('target_reached')}).
"""


def code_modules() -> list:
    """The modules whose source decides what this stage trains (in its checkpoint fingerprints)."""
    import pipelines.models.captioner as captioner_mod  # the pooler's cell selection and grid embedding
    import pipelines.models.demo_clips as demo_clips_mod
    import pipelines.models.reward as model_mod
    import pipelines.models.training as training_mod
    import pipelines.models.vision as vision_mod

    return [model_mod, captioner_mod, demo_clips_mod, training_mod, vision_mod]


def headline(cfg: DictConfig, metrics: dict):
    """``reward.agreement`` (with the simulator's ground truth, held-out frames of the training tasks),
    ``reward.ood_agreement`` (L2 / L3, their mean) and ``reward.<suite>_agreement`` for every further
    suite (ravens); per kind, task and level: ``<out_dir>/metrics.json``."""
    from pipelines.headline import Headline, rnd

    numbers = {"agreement": rnd(metrics.get("test_id_agreement")),
               "ood_agreement": rnd(metrics.get("test_ood_agreement"))}
    for suite in cfg.reward.get("more_suites") or {}:  # each further suite's held-out agreement (ravens)
        numbers[f"{suite}_agreement"] = rnd(metrics.get(f"{suite}_agreement"))
    return Headline(cfg.reward.get("headline"), "reward", numbers)


def main(argv: Sequence[str] | None = None) -> int:
    return stage_main(run, argv, headline=headline, omp_wait_policy="ACTIVE")


if __name__ == "__main__":
    raise SystemExit(main())
