"""Stage `train_gcmp`: train RoboMP²'s perceptor (GCMP) on the refexp triplets and evaluate it (Table 7).

Recipe (default profile, the paper's in miniature): the vision tower comes from
``pretrain_vision`` (models/vision/) and stays frozen; phase ``base`` trains the projector, the
pointer heads and the whole small T5 (built from config, word embeddings initialised from
all-MiniLM-L6-v2's) on the references of ``gcmp.base.kinds`` (by name and by attribute: all four kinds
there trained worse at equal steps, by name alone too, conf/gcmp/default.yaml); phase ``adapt`` wraps
the T5 with LoRA (r = 8 on the attention's q and v) and trains the LoRA weights plus the projector
and heads on all four kinds (name, attribute, spatial, knowledge). The ``paper`` profile (conf/experiment/paper.yaml)
loads the published tower and flan-t5 by hub id or path, keeps them frozen and runs the
``adapt`` phase alone with the paper's hyper-parameters.

Because the tower is frozen, its cell features are computed once per training image and reused.

Evaluation, in the form of the paper's Table 7: mAP at IoU 0.3 / 0.5 / 0.75 on the simple and
complex test sets, in-distribution (L1) and on held-out objects (L2 swapped textures, L3 novel
shapes and textures), for GCMP, the classical perceptor (colour / shape heuristics, the stand-in
for detector + CLIP) and the ground-truth perceptor (simulator metadata + keyword parser); GCMP
also per kind. Plus inference latency per query (the tower included, and with the image's
features cached, as the program API reuses them for repeated queries on one image).

Outputs (``gcmp.out_dir``, models/gcmp/): ``config.json``, ``tokenizer/``, ``model.safetensors``
(base weights), ``adapter/`` (LoRA, peft format), ``metrics.json``; learning curve
``gcmp.curve`` (.csv / .json) and ``gcmp.figure`` (PNG). Checkpoints: ``gcmp.checkpoint_dir``
(a killed run resumes; a finished phase is not re-run).

Commands:
    python -m pipelines.train_gcmp
    python -m pipelines.train_gcmp gcmp.base.train.max_steps=20 gcmp.adapt.train.max_steps=20 gcmp.out_dir=/tmp/g
    python -m pipelines.train_gcmp --params params.yaml
    accelerate launch --multi_gpu --num_processes 2 -m pipelines.train_gcmp gcmp.threads=1
    (CPU-only: ``--multi_gpu`` starts 2 gloo processes via torchrun; ``--cpu --num_processes 2`` needs MPI)

Example:
    >>> r = RefexpRows.from_records([{"image": b"", "scene_id": "s", "ref_exp": "the red block",
    ...     "coordinates": [[1, 2, 3, 4]], "kind": "name", "complexity": "simple", "level": "L1",
    ...     "distribution": "id", "target_indices": [0]}])
    >>> len(r), r.queries, r.select(kinds=["spatial"]).queries
    (1, ['the red block'], [])
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch loads: see pipelines/models/__init__.py

import logging
import statistics
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf

from pipelines.config import ROOT, repo_path, stage_main, with_group

log = logging.getLogger("pipelines.train_gcmp")

TEST_SPLITS = ("test_simple_id", "test_complex_id", "test_simple_ood", "test_complex_ood")
COLUMNS = ["image", "scene_id", "ref_exp", "coordinates", "kind", "complexity", "level", "distribution",
           "target_indices"]


_abs = repo_path  # one definition: pipelines.config.repo_path


# ------------------------------------------------------------------------------ data
@dataclass
class RefexpRows:
    """Rows of refexp splits with images stored once per scene (``image_of[i]`` indexes ``images``)."""

    queries: list[str]
    boxes: list[list[list[float]]]
    kinds: list[str]
    complexity: list[str]
    levels: list[str]
    distribution: list[str]
    scene_ids: list[str]
    image_of: list[int]
    image_png: list[bytes]
    target_indices: list[list[int]] = field(default_factory=list)
    _decoded: list[np.ndarray] | None = None

    @classmethod
    def from_records(cls, records: Sequence[dict[str, Any]]) -> RefexpRows:
        index: dict[str, int] = {}
        pngs: list[bytes] = []
        image_of = []
        for r in records:
            sid = r["scene_id"]
            if sid not in index:
                index[sid] = len(pngs)
                img = r["image"]
                pngs.append(img["bytes"] if isinstance(img, dict) else img)
            image_of.append(index[sid])
        return cls([r["ref_exp"] for r in records], [[list(map(float, b)) for b in r["coordinates"]] for r in records],
                   [r["kind"] for r in records], [r["complexity"] for r in records], [r["level"] for r in records],
                   [r["distribution"] for r in records], [r["scene_id"] for r in records], image_of, pngs,
                   [list(r.get("target_indices") or []) for r in records])

    @classmethod
    def load(cls, refexp_dir: str | Path, split: str, limit: int | None = None) -> RefexpRows:
        """Rows of ``split`` from a refexp folder's parquet shards (errors name the folder and split)."""
        import pyarrow.parquet as pq

        files = sorted((Path(refexp_dir) / "data").glob(f"{split}-*.parquet"))
        if not files:
            raise FileNotFoundError(f"{refexp_dir}/data has no {split}-*.parquet: run the refexp stage first "
                                    f"(python -m pipelines.refexp)")
        recs: list[dict[str, Any]] = []
        for f in files:
            recs += pq.read_table(f, columns=COLUMNS).to_pylist()
        if limit is not None:
            recs = recs[:limit]
        return cls.from_records(recs)

    def __len__(self) -> int:
        return len(self.queries)

    def select(self, kinds: Sequence[str] | None = None, idx: Sequence[int] | None = None) -> RefexpRows:
        """A subset (by kind or by row index), sharing the decoded images."""
        keep = list(range(len(self))) if idx is None else list(idx)
        if kinds is not None:
            keep = [i for i in keep if self.kinds[i] in set(kinds)]
        sub = RefexpRows([self.queries[i] for i in keep], [self.boxes[i] for i in keep], [self.kinds[i] for i in keep],
                         [self.complexity[i] for i in keep], [self.levels[i] for i in keep],
                         [self.distribution[i] for i in keep], [self.scene_ids[i] for i in keep],
                         [self.image_of[i] for i in keep], self.image_png,
                         [self.target_indices[i] for i in keep] if self.target_indices else [])
        sub._decoded = self._decoded
        return sub

    @property
    def images(self) -> list[np.ndarray]:
        """Decoded (H, W, 3) uint8 images, one per scene."""
        if self._decoded is None:
            from pipelines.datasets.scenes import decode_rgb

            self._decoded = [decode_rgb(p) for p in self.image_png]
        return self._decoded


def tower_features(model, images: Sequence[np.ndarray], batch_size: int = 32):
    """Frozen tower features (n, cells, dim) of images, computed in batches."""
    import torch

    from pipelines.models.vision import images_to_tensor

    out = []
    with torch.no_grad():
        for s in range(0, len(images), batch_size):
            out.append(model.encode_image(images_to_tensor(np.stack(images[s:s + batch_size]))).cpu())
    return torch.cat(out) if out else torch.zeros(0)  # kept in host memory; batches move to the device


def predict_rows(model, rows: RefexpRows, cells=None, batch_size: int = 64):
    """GCMP predictions for every row (tower features computed once per image unless given)."""
    if cells is None:
        cells = tower_features(model, rows.images)
    preds = []
    for s in range(0, len(rows), batch_size):
        sl = range(s, min(len(rows), s + batch_size))
        c = cells[[rows.image_of[i] for i in sl]]
        preds += model.predict(None, [rows.queries[i] for i in sl], cells=c)
    return preds


# ------------------------------------------------------------------------------ building blocks
def model_config(cfg: DictConfig):
    from pipelines.models.gcmp import GCMPConfig

    d = OmegaConf.to_container(cfg.gcmp.model, resolve=True)
    d["image_size"] = (int(cfg.sim.image_height), int(cfg.sim.image_width))
    try:
        return GCMPConfig.from_dict(d)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"gcmp.model: {exc}") from exc


def build_model(cfg: DictConfig, corpus: Sequence[str] = ()):
    """A fresh GCMP of ``cfg.gcmp.model`` (tower loaded, tokenizer with location tokens)."""
    import torch

    from pipelines.models.gcmp import GCMP, build_vision
    from pipelines.models.tokenizer import build_tokenizer, location_tokens

    mc = model_config(cfg)
    vision = build_vision(mc, ROOT)
    gh, gw = vision.grid
    grid = (gh // mc.merge, gw // mc.merge)
    extra = location_tokens(grid, mc.offset_bins, mc.size_bins) if mc.answer_format == "location" else []
    src = mc.tokenizer if mc.tokenizer in ("wordpiece", "corpus") else mc.tokenizer
    tok = build_tokenizer(src, corpus=[mc.prompt.format(query=q) for q in corpus] or None, extra_tokens=extra)
    torch.manual_seed(int(cfg.gcmp.seed))
    return GCMP(mc, tok, vision=vision, root=ROOT)


@dataclass
class Batches:
    """Training batches for one phase: rows, cached tower cells, deterministic sampling."""

    rows: RefexpRows
    cells: Any
    batch_size: int
    seed: int

    def __call__(self, step: int, rank: int, world: int) -> dict[str, Any]:
        from pipelines.models.training import EpochSampler

        idx = EpochSampler(len(self.rows), self.batch_size, self.seed).indices(step, rank, world)
        out = {"queries": [self.rows.queries[i] for i in idx], "boxes": [self.rows.boxes[i] for i in idx]}
        if self.cells is None:  # tower run on every batch (gcmp.cache_features: false)
            from pipelines.models.vision import images_to_tensor

            out["images"] = images_to_tensor(np.stack([self.rows.images[self.rows.image_of[i]] for i in idx]))
        else:
            out["cells"] = self.cells[[self.rows.image_of[i] for i in idx]]
        return out


def gcmp_loss(model, batch: dict[str, Any]):
    """Loss of one batch (tokenising inside, so batches stay plain data)."""
    m = model.module if hasattr(model, "module") else model  # DDP wraps under accelerate
    tok = m.tokenize(batch["queries"])
    dev = m.device
    inputs = {"cells": batch["cells"].to(dev)} if "cells" in batch else {"images": batch["images"].to(dev)}
    return model({**inputs, "input_ids": tok["input_ids"].to(dev), "attention_mask": tok["attention_mask"].to(dev),
                  "boxes": batch["boxes"]})


def val_metrics(model, rows: RefexpRows, cells, batch_size: int) -> dict[str, float]:
    """mAP@0.5 on simple and complex val rows (learning-curve points)."""
    from pipelines.models.gcmp import detection_metrics

    out = {}
    for name in ("simple", "complex"):
        idx = [i for i in range(len(rows)) if rows.complexity[i] == name]
        if not idx:
            continue
        sub = rows.select(idx=idx)
        preds = predict_rows(model, sub, cells, batch_size)
        m = detection_metrics([(p.boxes, p.scores) for p in preds], sub.boxes, (0.5,))
        out[f"val_{name}_mAP@0.5"] = m["mAP@0.5"]
    return out


def _phase(cfg: DictConfig, name: str, rows: RefexpRows, cells, **kw):
    """:class:`~pipelines.models.training.Phase` ``name`` (``base`` | ``adapt``): its config, the training
    rows of its kinds, their batches; ``kw``: ``prepare`` / ``param_groups`` of the phase."""
    from pipelines.models.training import Phase, TrainConfig

    pc = cfg.gcmp[name]
    tc = TrainConfig.from_dict(OmegaConf.to_container(pc.train, resolve=True))
    kinds = list(pc.kinds)
    replay = replay_factors(pc.get("replay"), kinds, f"gcmp.{name}.replay")
    sub = rows.select(kinds=kinds)
    if not len(sub):
        raise ValueError(f"gcmp.{name}.kinds {kinds}: no training rows of these kinds")
    if replay:
        sub = sub.select(idx=[i for i in range(len(sub)) for _ in range(replay.get(sub.kinds[i], 1))])
    log.info("gcmp phase %s: %d rows (%s%s), %d steps", name, len(sub), ",".join(kinds),
             f"; replayed {replay}" if replay else "", tc.max_steps)
    fp: dict[str, Any] = {"kinds": kinds, "rows": len(sub)}
    if replay:
        fp["replay"] = replay
    return Phase(name, tc, Batches(sub, cells, tc.batch_size, tc.seed), fingerprint=fp, **kw)


def replay_factors(spec: Any, kinds: Sequence[str], where: str) -> dict[str, int]:
    """``{kind: k}``: each row of that kind appears k times in the phase's epoch (k >= 1; the others once).

    >>> replay_factors({"name": 3}, ["name", "spatial"], "gcmp.adapt.replay")
    {'name': 3}
    >>> replay_factors(None, ["name"], "x")
    {}
    """
    if spec is None:
        return {}
    spec = OmegaConf.to_container(spec) if isinstance(spec, DictConfig) else spec
    if not isinstance(spec, dict):
        raise ValueError(f"{where} must be a mapping kind -> repeat count (e.g. {{name: 3}}), got {spec!r}")
    out = {}
    for k, v in spec.items():
        if k not in kinds:
            raise ValueError(f"{where}: kind {k!r} is not among the phase's kinds {list(kinds)}")
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise ValueError(f"{where}.{k} must be an integer >= 1, got {v!r}")
        if v > 1:
            out[str(k)] = v
    return out


def lora_param_groups(model, cfg: DictConfig) -> list[dict[str, Any]]:
    """LoRA weights at the phase's lr, the other trained modules at ``modules_lr_scale`` times it."""
    lora, other = [], []
    for n, p in model.named_parameters():
        if p.requires_grad:
            (lora if "lora_" in n else other).append(p)
    ac = cfg.gcmp.adapt
    return [{"params": lora, "lr_scale": float(ac.lora_lr_scale), "weight_decay": 0.0},
            {"params": other, "lr_scale": float(ac.modules_lr_scale)}]


# ------------------------------------------------------------------------------ evaluation
def scene_contexts(scenes_dir: str | Path, scene_ids: set[str]) -> dict[str, Any]:
    """PerceptionContext (ground-truth objects) of each test scene, for the ground-truth perceptor."""
    from pipelines.datasets.scenes import SceneStore
    from pipelines.perception.base import ObjectInfo, PerceptionContext

    store = SceneStore(_abs(scenes_dir))
    out = {}
    for split in store.splits:
        for r in store.rows(split, ["scene_id", "objects"]):
            if r["scene_id"] in scene_ids:
                objs = tuple(ObjectInfo(int(o["index"]), o["shape"], o["texture"],
                                        f"{o['texture_display']} {o['shape_display']}",
                                        tuple(float(v) for v in o["box_top"]))
                             for o in r["objects"])
                out[r["scene_id"]] = PerceptionContext(camera="top", objects=objs)
    return out


def make_baseline(name: str):
    """A baseline perceptor (classical, ground_truth) from the registry."""
    from pipelines.perception import make_perceptor

    return make_perceptor(name)


def perceptor_predictions(perceptor, rows: RefexpRows, contexts: dict[str, Any] | None):
    from pipelines.perception.base import PerceptionContext

    preds = []
    for i in range(len(rows)):
        ctx = (contexts or {}).get(rows.scene_ids[i], PerceptionContext())
        try:
            dets = perceptor.locate(rows.images[rows.image_of[i]], rows.queries[i], ctx)
        except Exception as exc:  # noqa: BLE001 - a perceptor crash is that query's miss, logged
            log.warning("%s crashed on %r: %s", perceptor.name, rows.queries[i], exc)
            dets = []
        preds.append(([list(d.box) for d in dets], [float(d.score) for d in dets]))
    return preds


def measure_latency(model, rows: RefexpRows, n: int) -> dict[str, float]:
    """Median / p90 ms per single query: with the tower (cold image) and with cached tower features."""
    import torch

    from pipelines.models.vision import images_to_tensor

    n = min(n, len(rows))
    cold, warm = [], []
    model.eval()
    with torch.no_grad():
        for i in range(n):
            img = images_to_tensor(rows.images[rows.image_of[i]])
            t = time.perf_counter()
            cells = model.encode_image(img)
            model.predict(None, [rows.queries[i]], cells=cells)
            cold.append(1000 * (time.perf_counter() - t))
            t = time.perf_counter()
            model.predict(None, [rows.queries[i]], cells=cells)
            warm.append(1000 * (time.perf_counter() - t))
    cold, warm = cold[2:] or cold, warm[2:] or warm  # first calls warm up kernels

    def p90(x: list[float]) -> float:
        return float(np.percentile(x, 90))

    return {"ms_per_query": round(statistics.median(cold), 1), "ms_per_query_p90": round(p90(cold), 1),
            "ms_per_query_cached_image": round(statistics.median(warm), 1),
            "ms_per_query_cached_image_p90": round(p90(warm), 1), "queries": n,
            "threads": torch.get_num_threads()}


def evaluate(cfg: DictConfig, model) -> dict[str, Any]:
    """Table 7: mAP@0.3 / 0.5 / 0.75 per test split and perceptor; GCMP per kind; latency."""
    from pipelines.models.gcmp import detection_metrics

    ec = cfg.gcmp.eval
    refexp_dir = _abs(cfg.gcmp.refexp_dir)
    thresholds = tuple(float(t) for t in ec.iou)
    table: dict[str, dict[str, Any]] = {}
    per_kind: dict[str, dict[str, Any]] = {}
    per_level: dict[str, dict[str, Any]] = {}
    splits = {s: RefexpRows.load(refexp_dir, s, ec.get("limit")) for s in ec.splits}
    contexts = scene_contexts(cfg.gcmp.scenes_dir, {sid for r in splits.values() for sid in r.scene_ids}) \
        if "ground_truth" in ec.perceptors else {}
    for split, rows in splits.items():
        t = time.perf_counter()
        preds = {}
        if "gcmp" in ec.perceptors:
            g = predict_rows(model, rows, None, int(ec.batch_size))
            preds["gcmp"] = [(p.boxes, p.scores) for p in g]
        for name in ec.perceptors:
            if name != "gcmp":
                preds[name] = perceptor_predictions(make_baseline(name), rows, contexts)
        for name, pr in preds.items():
            table.setdefault(name, {})[split] = detection_metrics(pr, rows.boxes, thresholds)
        if "gcmp" in preds:
            for kind in sorted(set(rows.kinds)):
                idx = [i for i in range(len(rows)) if rows.kinds[i] == kind]
                per_kind.setdefault(split, {})[kind] = detection_metrics(
                    [preds["gcmp"][i] for i in idx], [rows.boxes[i] for i in idx], thresholds)
            for level in sorted(set(rows.levels)):
                idx = [i for i in range(len(rows)) if rows.levels[i] == level]
                per_level.setdefault(split, {})[level] = detection_metrics(
                    [preds["gcmp"][i] for i in idx], [rows.boxes[i] for i in idx], thresholds)
        log.info("evaluated %s (%d queries) in %.1f s: %s", split, len(rows), time.perf_counter() - t,
                 {k: v[split]["mAP@0.5"] for k, v in table.items()})
    out: dict[str, Any] = {"table7": table, "gcmp_per_kind": per_kind, "gcmp_per_level": per_level}
    if "gcmp" in ec.perceptors and int(ec.latency_queries) > 0:
        first = next(iter(splits.values()))
        out["latency"] = measure_latency(model, first, int(ec.latency_queries))
    return out


def code_modules() -> list:
    """The modules whose source decides what this stage trains (in its checkpoint fingerprints)."""
    import sys

    import pipelines.models.gcmp as gcmp_mod
    import pipelines.models.tokenizer as tokenizer_mod
    import pipelines.models.training as training_mod
    import pipelines.models.vision as vision_mod

    return [sys.modules[__name__], gcmp_mod, tokenizer_mod, training_mod, vision_mod]


def headline(ev: dict[str, Any]) -> dict[str, float]:
    """Flat headline numbers for `dvc metrics show` (GCMP mAP@0.5 per split, drop id -> ood)."""
    g = ev.get("table7", {}).get("gcmp", {})
    out = {f"gcmp_{s}_mAP@0.5": g[s]["mAP@0.5"] for s in TEST_SPLITS if s in g}
    for kind in ("simple", "complex"):
        a, b = g.get(f"test_{kind}_id"), g.get(f"test_{kind}_ood")
        if a and b:
            out[f"gcmp_{kind}_ood_drop@0.5"] = round(a["mAP@0.5"] - b["mAP@0.5"], 2)
    if "latency" in ev:
        out["gcmp_ms_per_query"] = ev["latency"]["ms_per_query"]
    return out


# ------------------------------------------------------------------------------ the stage
def run(cfg: DictConfig) -> dict[str, Any]:
    """Train (phases base + adapt, or adapt alone), evaluate, save; returns the metrics."""
    import torch

    from pipelines.datasets.scenes import staged_output, write_json
    from pipelines.models.demo_clips import code_hash, tower_hash
    from pipelines.models.gcmp import apply_lora
    from pipelines.models.training import train_phases

    cfg = with_group(cfg, "gcmp")
    gc = cfg.gcmp
    for ph in ("base", "adapt"):  # fail before the data and the tower load
        replay_factors(gc[ph].get("replay"), list(gc[ph].kinds), f"gcmp.{ph}.replay")
    if gc.get("threads"):
        torch.set_num_threads(int(gc.threads))
    t_start = time.perf_counter()
    refexp_dir = _abs(gc.refexp_dir)
    train = RefexpRows.load(refexp_dir, "train", gc.get("train_limit"))
    val = RefexpRows.load(refexp_dir, "val", gc.eval.get("val_queries"))
    model = build_model(cfg, corpus=train.queries)
    t = time.perf_counter()
    cache = bool(gc.get("cache_features", True)) and model.config.freeze_vision
    train_cells = tower_features(model, train.images) if cache else None
    val_cells = tower_features(model, val.images)
    log.info("tower features of %d + %d images in %.1f s", len(train.images) if cache else 0, len(val.images),
             time.perf_counter() - t)

    lc = gc.lora
    plan = [_phase(cfg, "base", train, train_cells)] if gc.base.enabled else []
    plan.append(_phase(cfg, "adapt", train, train_cells,
                       prepare=lambda m: apply_lora(m, int(lc.r), int(lc.alpha), float(lc.dropout),
                                                    list(lc.target_modules), list(lc.train_modules)),
                       param_groups=lambda m: lora_param_groups(m, cfg)))
    eval_bs = int(gc.eval.batch_size)
    trained = train_phases("gcmp", model, plan, gcmp_loss, checkpoint_dir=_abs(gc.checkpoint_dir),
                           fingerprint_base={"model": OmegaConf.to_container(gc.model, resolve=True),
                                             "lora": OmegaConf.to_container(lc, resolve=True),
                                             "seed": int(gc.seed), "code": code_hash(*code_modules()),
                                             "tower": tower_hash(gc.model.vision_source)},
                           eval_fn=lambda m, step: val_metrics(m, val, val_cells, eval_bs))
    model, curve, phases = trained.model, trained.curve, trained.phases
    if not trained.is_main:
        return {}
    model.eval()
    ev = evaluate(cfg, model)
    metrics: dict[str, Any] = {
        "profile": cfg.get("profile", "default"),
        **headline(ev),
        "train_minutes": trained.minutes,
        "phases": phases,
        "stage_minutes": round((time.perf_counter() - t_start) / 60, 2),
        **ev,
        "data": {"train_rows": len(train), "train_images": len(train.images), "val_rows": len(val)},
        "model": {"answer_format": model.config.answer_format, "grid": list(model.grid),
                  "vision_source": model.config.vision_source, "lm_source": model.config.lm_source,
                  "lora": OmegaConf.to_container(lc, resolve=True)},
    }
    with staged_output(_abs(gc.out_dir)) as tmp:
        model.save_pretrained(tmp)
        write_json(tmp / "metrics.json", metrics)
    curve.save(_abs(str(gc.curve) + ".csv"), _abs(str(gc.curve) + ".json"))
    curve.save_split(_abs(str(gc.curve)))
    curve.plot(_abs(gc.figure),
               "GCMP: training loss and val mAP@0.5 (phase base: gcmp.base.kinds, full; adapt: LoRA, all kinds)")
    return metrics


def dvc_headline(cfg: DictConfig, metrics: dict):
    """``gcmp.<simple|complex>_<id|ood>_map50`` (Table 7's mAP@0.5 of GCMP, in distribution and on held-out
    objects) and ``gcmp.ms_per_query``; every IoU, kind and perceptor: ``<out_dir>/metrics.json``."""
    from pipelines.headline import Headline, rnd

    g = metrics.get("table7", {}).get("gcmp", {})
    numbers = {f"{s.removeprefix('test_')}_map50": rnd(g.get(s, {}).get("mAP@0.5"), 2) for s in TEST_SPLITS}
    numbers["ms_per_query"] = rnd(metrics.get("latency", {}).get("ms_per_query"), 1)
    return Headline(cfg.gcmp.get("headline"), "gcmp", numbers)


def main(argv: Sequence[str] | None = None) -> int:
    return stage_main(run, argv, headline=dvc_headline, omp_wait_policy="ACTIVE")


if __name__ == "__main__":
    raise SystemExit(main())
