"""Stage `pretrain_vision`: the shared vision tower, pretrained on dense simulator ground truth.

Web-scale pretrained towers cannot be downloaded here, and a tower trained from scratch by a
sequence loss alone learns too slowly on 2 cores; the simulator gives what the web gives the
published models: dense labels. Every 8 x 8 cell of the top image of the ``train`` scenes is
labelled from the segmentation with the category (dragged / base), texture, base colour and
shape of the object under it, or background, plus the object's box relative to the cell
(:func:`pipelines.models.vision.dense_targets`); a :class:`~pipelines.models.vision.VisionEncoder`
learns them with cross-entropy (background down-weighted) and a smooth-L1 box loss, under
random shifts of the image. GCMP, the captioner and the reward start from the result.

Outputs (``pretrain_vision.out_dir``, models/vision/): ``config.json``, ``model.safetensors``,
``metrics.json`` (per-cell accuracy of every head on val, test id and test ood (L2 / L3), over
all cells and over object cells; training steps, minutes, samples/s). Learning curve:
``pretrain_vision.curve`` (CSV + JSON) and ``pretrain_vision.figure`` (PNG). Checkpoints go to
``pretrain_vision.checkpoint_dir``; a killed run resumes from the newest one.

Commands:
    python -m pipelines.pretrain_vision
    python -m pipelines.pretrain_vision pretrain_vision.train.max_steps=50 pretrain_vision.out_dir=/tmp/vision
    python -m pipelines.pretrain_vision --params params.yaml
    accelerate launch --multi_gpu --num_processes 2 -m pipelines.pretrain_vision pretrain_vision.train.threads=1
    (on a CPU-only machine ``--multi_gpu`` starts 2 gloo processes via torchrun; accelerate's ``--cpu
    --num_processes 2`` starts one unless MPI is set up)

Example:
    >>> from pipelines.config import compose
    >>> cfg = with_group(compose(), "pretrain_vision")
    >>> vision_config(cfg, {"shape": ["background", "block"]}).grid, cfg.pretrain_vision.out_dir
    ((16, 32), 'models/vision')
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch loads: see pipelines/models/__init__.py

import logging
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf

from pipelines.config import repo_path, stage_main, with_group

log = logging.getLogger("pipelines.pretrain_vision")

#: scene object field behind each dense head
HEAD_FIELDS = {"kind": "shape_kind", "texture": "texture", "colour": "base_colour", "shape": "shape"}
COLUMNS = ["scene_id", "level", "distribution", "top_rgb", "top_seg", "objects"]


_abs = repo_path  # one definition: pipelines.config.repo_path


class SceneTensors:
    """Decoded top images, segmentations and per-object labels of a list of scene rows."""

    def __init__(self, rows: Sequence[dict[str, Any]], classes: dict[str, list[str]]):
        from pipelines.datasets.scenes import decode_rgb, decode_segmentation

        if not rows:
            raise ValueError("no scenes to read (is the split empty?)")
        self.scene_ids = [r["scene_id"] for r in rows]
        self.levels = [r["level"] for r in rows]
        self.images = np.stack([decode_rgb(r["top_rgb"]) for r in rows])
        self.segs = np.stack([decode_segmentation(r["top_seg"]) for r in rows])
        index = {h: {n: i for i, n in enumerate(names)} for h, names in classes.items()}
        self.labels = [{h: [index[h].get(o[HEAD_FIELDS[h]], -100) for o in r["objects"]] for h in classes}
                       for r in rows]
        self.boxes = [[o["box_top"] for o in r["objects"]] for r in rows]

    def __len__(self) -> int:
        return len(self.images)

    def batch(self, idx: Sequence[int], config, rng: np.random.Generator | None = None, max_shift: int = 0):
        """(images tensor, targets dict of tensors) for scenes ``idx``; random shifts when ``rng``."""
        import torch

        from pipelines.models.vision import dense_targets, images_to_tensor

        imgs, tg = [], []
        for i in idx:
            img, seg, boxes = self.images[i], self.segs[i], np.asarray(self.boxes[i], dtype=np.float32)
            if rng is not None and max_shift > 0:
                dx, dy = (int(v) for v in rng.integers(-max_shift, max_shift + 1, size=2))
                img, seg = shift(img, dx, dy), shift(seg, dx, dy, fill=-1)
                boxes = boxes + np.array([dx, dy, dx, dy], dtype=np.float32) if len(boxes) else boxes
            imgs.append(img)
            tg.append(dense_targets(seg, self.labels[i], boxes, config))
        targets = {k: torch.from_numpy(np.stack([t[k] for t in tg])) for k in tg[0]}
        return images_to_tensor(np.stack(imgs)), targets


def shift(a: np.ndarray, dx: int, dy: int, fill: int | None = None) -> np.ndarray:
    """``a`` translated by (dx, dy) pixels; uncovered pixels repeat the edge (or take ``fill``)."""
    h, w = a.shape[:2]
    pad = [(abs(dy), abs(dy)), (abs(dx), abs(dx))] + [(0, 0)] * (a.ndim - 2)
    p = np.pad(a, pad, mode="edge") if fill is None else np.pad(a, pad, constant_values=fill)
    y0, x0 = abs(dy) - dy, abs(dx) - dx
    return p[y0:y0 + h, x0:x0 + w]


def class_names(rows: Sequence[dict[str, Any]]) -> dict[str, list[str]]:
    """Per head: background + the sorted values seen in the training scenes."""
    from pipelines.models.vision import BACKGROUND

    return {h: [BACKGROUND, *sorted({o[f] for r in rows for o in r["objects"]})] for h, f in HEAD_FIELDS.items()}


def vision_config(cfg: DictConfig, classes: dict[str, list[str]]):
    """The :class:`~pipelines.models.vision.VisionConfig` of ``cfg.pretrain_vision.model``."""
    from pipelines.models.vision import VisionConfig

    d = OmegaConf.to_container(cfg.pretrain_vision.model, resolve=True)
    d["image_size"] = (int(cfg.sim.image_height), int(cfg.sim.image_width))
    try:
        return VisionConfig(**d, classes=classes)
    except TypeError as exc:
        raise ValueError(f"pretrain_vision.model: {exc} (valid keys: "
                         f"{sorted(set(VisionConfig.__dataclass_fields__) - {'classes', 'image_size'})})") from exc


def evaluate(model, data: SceneTensors, batch_size: int = 32) -> dict[str, float]:
    """Accuracies of every head over ``data``: per cell (``<head>_acc``, ``<head>_object_acc`` over the
    cells showing an object) and per object (``<head>_instance_acc``: one decision per object from its
    cells' mean logits, :func:`pipelines.models.vision.instance_accuracy`)."""
    import torch

    from pipelines.models.training import iterate_minibatches
    from pipelines.models.vision import cell_accuracy, instance_accuracy

    sums: dict[str, float] = {}
    weights: dict[str, float] = {}
    inst: dict[str, list[int]] = {}
    model.eval()
    with torch.no_grad():
        for sl in iterate_minibatches(len(data), batch_size):
            x, t = data.batch(range(sl.start, sl.stop), model.config)
            dev = next(model.parameters()).device
            logits = {k: v.cpu() for k, v in model.dense_logits(model(x.to(dev))).items()}
            acc = cell_accuracy(logits, t)
            for head, (right, total) in instance_accuracy(logits, t).items():
                c = inst.setdefault(head, [0, 0])
                c[0] += right
                c[1] += total
            n_fg = float((t["object"] >= 0).sum())
            n_all = float(t["object"].numel())
            for k, v in acc.items():
                if math.isnan(v):
                    continue
                wgt = n_fg if "object_acc" in k else n_all
                sums[k] = sums.get(k, 0.0) + v * wgt
                weights[k] = weights.get(k, 0.0) + wgt
    out = {k: round(sums[k] / weights[k], 4) for k in sorted(sums) if weights[k] > 0}
    out.update({f"{h}_instance_acc": round(r / n, 4) for h, (r, n) in sorted(inst.items()) if n})
    return out


def run(cfg: DictConfig) -> dict[str, Any]:
    """Pretrain the vision encoder; returns (and writes) its metrics."""
    import torch

    from pipelines.datasets.scenes import SceneStore, staged_output, write_json
    from pipelines.models.demo_clips import code_hash
    from pipelines.models.training import Phase, TrainConfig, train_phases
    from pipelines.models.vision import VisionEncoder, dense_loss

    cfg = with_group(cfg, "pretrain_vision")
    pc = cfg.pretrain_vision
    tc = TrainConfig.from_dict(OmegaConf.to_container(pc.train, resolve=True))
    torch.set_num_threads(int(tc.threads or torch.get_num_threads()))
    store = SceneStore(_abs(pc.scenes_dir))
    splits = [s for s in pc.train_splits if s in store.splits]
    if not splits:
        raise ValueError(f"pretrain_vision.train_splits {list(pc.train_splits)}: none is in {pc.scenes_dir} "
                         f"(splits there: {list(store.splits)})")
    train_rows = [r for s in splits for r in store.rows(s, COLUMNS)]
    classes = class_names(train_rows)
    vcfg = vision_config(cfg, classes)
    train = SceneTensors(train_rows, classes)
    val = SceneTensors(list(store.rows("val", COLUMNS)), classes) if "val" in store.splits else None
    test_rows = list(store.rows("test", COLUMNS)) if "test" in store.splits else []
    max_shift = int(pc.augment.max_shift_px)
    bg_weight = float(pc.background_weight)
    log.info("pretrain_vision: %d train scenes (%s), grid %s, classes %s", len(train), "+".join(splits), vcfg.grid,
             {h: len(v) - 1 for h, v in classes.items()})

    torch.manual_seed(tc.seed)
    model = VisionEncoder(vcfg)

    def batch_fn(step: int, rank: int, world: int):
        from pipelines.models.training import EpochSampler

        idx = EpochSampler(len(train), tc.batch_size, tc.seed).indices(step, rank, world)
        rng = np.random.default_rng([tc.seed, step, rank, 7])
        return train.batch(idx, vcfg, rng, max_shift)

    def loss_fn(m, batch):
        x, t = batch
        dev = next(m.parameters()).device
        return dense_loss(m.dense_logits(m(x.to(dev))), {k: v.to(dev) for k, v in t.items()}, bg_weight)

    def eval_fn(m, step):
        if val is None:
            return {}
        acc = evaluate(m, val, int(pc.eval_batch_size))
        return {f"val_{k}": acc[k] for k in ("texture_object_acc", "colour_object_acc", "shape_object_acc",
                                             "foreground_acc") if k in acc}

    trained = train_phases("vision", model, [Phase("pretrain", tc, batch_fn)], loss_fn,
                           checkpoint_dir=_abs(pc.checkpoint_dir), eval_fn=eval_fn,
                           fingerprint_base={"model": vcfg.to_dict(), "augment": max_shift, "bg": bg_weight,
                                             "scenes": store.meta.get("config"), "code": code_hash(*code_modules())})
    if not trained.is_main:
        return {}
    model = trained.model
    metrics: dict[str, Any] = {
        "profile": cfg.get("profile", "default"),
        "train": {**trained.phases["pretrain"], "scenes": len(train)},
        "grid": list(vcfg.grid), "classes": {h: len(v) - 1 for h, v in classes.items()},
    }
    if val is not None:
        metrics["val"] = evaluate(model, val, int(pc.eval_batch_size))
    for name, sel in (("test_id", lambda r: r["distribution"] == "id"),
                      ("test_ood", lambda r: r["distribution"] != "id"),
                      ("test_L2", lambda r: r["level"] == "L2"), ("test_L3", lambda r: r["level"] == "L3")):
        rows = [r for r in test_rows if sel(r)]
        if rows:
            metrics[name] = evaluate(model, SceneTensors(rows, classes), int(pc.eval_batch_size))
    for k in ("val", "test_id"):
        if k in metrics:
            metrics[f"{k}_object_acc_mean"] = round(float(np.mean([metrics[k][f"{h}_object_acc"]
                                                                   for h in classes])), 4)
    with staged_output(_abs(pc.out_dir)) as tmp:
        model.save_pretrained(tmp)
        write_json(tmp / "metrics.json", metrics)
    curve = trained.curve
    curve.save(_abs(str(pc.curve) + ".csv"), _abs(str(pc.curve) + ".json"))
    curve.save_split(_abs(str(pc.curve)))
    curve.plot(_abs(pc.figure), "vision tower pretraining (dense per-cell targets): loss and val per-cell accuracy")
    log.info("pretrain_vision: %s; val object-cell accuracy %s", trained.phases["pretrain"]["stopped_by"],
             metrics.get("val"))
    return metrics


def code_modules() -> list:
    """The modules whose source decides what this stage trains (in its checkpoint fingerprints)."""
    import sys

    import pipelines.models.training as training_mod
    import pipelines.models.vision as vision_mod

    return [sys.modules[__name__], training_mod, vision_mod]


def headline(cfg: DictConfig, metrics: dict):
    """Per-object accuracies (one decision per object, :func:`evaluate`): ``vision.id_shape_inst`` and
    ``vision.id_texture_inst`` (test scenes at L1), ``vision.l2_texture_inst`` (L2: texture pools swapped
    between roles) and ``vision.l2_shape_inst``; every head, split and per-cell figure: ``<out_dir>/metrics.json``."""
    from pipelines.headline import Headline, rnd

    def acc(split: str, head: str):
        return rnd(metrics.get(split, {}).get(f"{head}_instance_acc"))

    return Headline(cfg.pretrain_vision.get("headline"), "vision",
                    {"id_shape_inst": acc("test_id", "shape"), "id_texture_inst": acc("test_id", "texture"),
                     "l2_shape_inst": acc("test_L2", "shape"), "l2_texture_inst": acc("test_L2", "texture")})


def main(argv: Sequence[str] | None = None) -> int:
    return stage_main(run, argv, headline=headline, omp_wait_policy="ACTIVE")


if __name__ == "__main__":
    raise SystemExit(main())
