"""Model benchmarks: training samples/s and inference latency of the vision tower, GCMP and the IL actor.

``bench_models()`` builds each model at its configured size (conf/pretrain_vision, conf/gcmp),
times a few AdamW training steps on synthetic inputs of the real shapes (128 x 256 images,
refexp-like prompts and answers) and single-query inference, and returns a JSON-ready dict;
``python -m pipelines.bench models`` writes it to reports/bench/models.json. Trained weights are
used when models/vision and models/gcmp exist (latency does not depend on them; answers'
lengths do a little), random ones otherwise. The captioner and the reward add their own entries
through :data:`BENCHES`.

Example:
    >>> out = bench_models(steps=1, queries=1, only=["vision"])
    >>> out["vision"]["train_samples_per_s"] > 0 and out["vision"]["infer_ms_per_image"] > 0
    True
"""

from __future__ import annotations

import os
import platform
import statistics
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np


def _cfg():
    from pipelines.config import compose
    from pipelines.config import with_group

    return with_group(with_group(compose(), "pretrain_vision"), "gcmp")


def _timed(fn: Callable[[], Any], n: int, warmup: int = 1) -> list[float]:
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return out


def bench_vision(steps: int = 5, queries: int = 20) -> dict[str, Any]:
    """Vision tower: training samples/s (dense loss, configured batch) and ms per image."""
    import torch

    from pipelines.config import ROOT
    from pipelines.models.vision import VisionEncoder, dense_loss
    from pipelines.pretrain_vision import vision_config

    cfg = _cfg()
    path = ROOT / cfg.pretrain_vision.out_dir
    if (path / "config.json").exists():
        model, trained = VisionEncoder.from_pretrained(path), True
    else:
        classes = {"kind": ["background", "a", "b"], "texture": ["background"] + [f"t{i}" for i in range(43)],
                   "colour": ["background"] + [f"c{i}" for i in range(12)],
                   "shape": ["background"] + [f"s{i}" for i in range(19)]}
        model, trained = VisionEncoder(vision_config(cfg, classes)), False
    bs = int(cfg.pretrain_vision.train.batch_size)
    x = torch.rand(bs, 3, *model.config.image_size)
    g = torch.Generator().manual_seed(0)
    targets = {h: torch.randint(0, len(n), (bs, x.shape[2] // 8 * (x.shape[3] // 8)), generator=g)
               for h, n in model.config.classes.items()}
    targets["object"] = targets[next(iter(model.config.classes))] - 1
    targets["box"] = torch.randn(bs, targets["object"].shape[1], 4, generator=g)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)

    def step():
        loss, _ = dense_loss(model.dense_logits(model(x)), targets)
        opt.zero_grad()
        loss.backward()
        opt.step()

    model.train()
    t_train = _timed(step, steps)
    model.eval()
    one = x[:1]
    with torch.no_grad():
        t_inf = _timed(lambda: model(one), queries, warmup=2)
    return {"trained_weights": trained, "batch_size": bs, "parameters": sum(p.numel() for p in model.parameters()),
            "train_samples_per_s": round(bs / statistics.median(t_train), 2),
            "train_s_per_step": round(statistics.median(t_train), 3),
            "infer_ms_per_image": round(1000 * statistics.median(t_inf), 2)}


def bench_gcmp(steps: int = 5, queries: int = 20) -> dict[str, Any]:
    """GCMP: training samples/s per phase (cached tower features) and ms per query (cold and cached)."""
    import torch

    from pipelines.config import ROOT
    from pipelines.models.gcmp import GCMP, apply_lora
    from pipelines.models.vision import VisionEncoder
    from pipelines.train_gcmp import build_model, gcmp_loss

    cfg = _cfg()
    trained = (ROOT / cfg.gcmp.out_dir / "config.json").exists()
    if not (ROOT / cfg.gcmp.model.vision_source).exists() and not str(cfg.gcmp.model.vision_source).startswith("hf:"):
        cfg.gcmp.model.vision_source = "scratch"  # no pretrained tower yet: same shapes, random weights
        cfg.gcmp.model.vision = {k: v for k, v in cfg.pretrain_vision.model.items()}
    model = build_model(cfg, corpus=["the red block"])
    rng = np.random.default_rng(0)
    queries_text = ["the red swirl block", "all blue objects", "the object to the right of the green square, "
                    "second from the right", "the object that can hold water"]
    out: dict[str, Any] = {"trained_weights": trained}
    with torch.no_grad():
        cells = model.encode_image(torch.rand(1, 3, *model.config.image_size))
    for phase in ("base", "adapt"):
        if phase == "adapt":
            lc = cfg.gcmp.lora
            apply_lora(model, int(lc.r), int(lc.alpha), float(lc.dropout), list(lc.target_modules),
                       list(lc.train_modules))
        bs = int(cfg.gcmp[phase].train.batch_size)
        params = [p for p in model.parameters() if p.requires_grad]
        opt = torch.optim.AdamW(params, lr=1e-4)
        boxes = [[[float(x), float(y), float(x) + 20, float(y) + 20]
                  for x, y in rng.uniform(0, 100, (1 + k % 3, 2))] for k in range(bs)]
        batch = {"cells": cells.expand(bs, -1, -1).clone(), "queries": [queries_text[k % 4] for k in range(bs)],
                 "boxes": boxes}

        def step(batch=batch, opt=opt):
            loss, _ = gcmp_loss(model, batch)
            opt.zero_grad()
            loss.backward()
            opt.step()

        model.train()
        t = _timed(step, steps)
        out[phase] = {"batch_size": bs, "trainable": sum(p.numel() for p in params),
                      "train_samples_per_s": round(bs / statistics.median(t), 2),
                      "train_s_per_step": round(statistics.median(t), 3)}
    if trained:  # latency of the real model (its answers have their real lengths)
        model = GCMP.from_pretrained(ROOT / cfg.gcmp.out_dir, root=ROOT)
    model.eval()
    img, q, source = torch.rand(1, 3, *model.config.image_size), ["the red swirl block"], "random image"
    refexp = ROOT / cfg.gcmp.refexp_dir
    if trained and (refexp / "data").is_dir():  # a real scene and reference: answers of their real length
        from pipelines.models.vision import images_to_tensor
        from pipelines.train_gcmp import RefexpRows

        rows = RefexpRows.load(refexp, "test_simple_id", 1)
        img, q, source = images_to_tensor(rows.images[0]), rows.queries[:1], f"test_simple_id: {rows.queries[0]!r}"
    out["latency_input"] = source
    with torch.no_grad():
        cold = _timed(lambda: model.predict(None, q, cells=model.encode_image(img)), queries, warmup=2)
        c = model.encode_image(img)
        warm = _timed(lambda: model.predict(None, q, cells=c), queries, warmup=1)
        tower = _timed(lambda: model.encode_image(img), queries, warmup=1)
    threads = torch.get_num_threads()
    if threads > 1:  # small-matrix decoding: one thread can beat two under a passive OpenMP wait policy
        torch.set_num_threads(1)
        with torch.no_grad():
            one = _timed(lambda: model.predict(None, q, cells=model.encode_image(img)), queries, warmup=2)
        torch.set_num_threads(threads)
        out["infer_ms_per_query_1_thread"] = round(1000 * statistics.median(one), 2)
    out["omp_wait_policy"] = os.environ.get("OMP_WAIT_POLICY")
    out["parameters"] = sum(p.numel() for p in model.parameters())
    out["infer_ms_per_query"] = round(1000 * statistics.median(cold), 2)
    out["infer_ms_per_query_cached_image"] = round(1000 * statistics.median(warm), 2)
    out["tower_ms_per_image"] = round(1000 * statistics.median(tower), 2)
    out["tower"] = "VisionEncoder" if isinstance(model.vision, VisionEncoder) else type(model.vision).__name__
    return out


def bench_actor(steps: int = 5, queries: int = 20) -> dict[str, Any]:
    """MultiReAct's imitation-learning actor (conf/actor): training samples/s (pick + place + rotation loss,
    the configured batch, half its steps pick-place turns) and ms per act (one image, greedy pick, place and
    rotation), at the threads :func:`bench_models` set; trained weights when models/actor exists."""
    import torch

    from pipelines.config import ROOT, compose, with_group
    from pipelines.models.actor import ActorNet
    from pipelines.train_actor import model_config

    cfg = with_group(compose(), "actor")
    path = ROOT / cfg.actor.out_dir
    trained = (path / "config.json").exists()
    net = ActorNet.from_pretrained(path) if trained else ActorNet(model_config(cfg))
    c = net.config
    H, W = c.image_size
    bs = int(cfg.actor.train.batch_size)
    g = torch.Generator().manual_seed(0)
    uv = lambda: torch.rand(bs, 2, generator=g) * torch.tensor([W - 1.0, H - 1.0])  # noqa: E731
    batch = {"images": torch.rand(bs, 3, H, W, generator=g), "lang": torch.randn(bs, c.lang_dim, generator=g),
             "pick_uv": uv(), "place_uv": uv(), "rotation_bin": torch.randint(0, c.n_rotations, (bs,), generator=g),
             "turn": torch.arange(bs) % 2 == 0}
    net.train()
    opt = torch.optim.AdamW(net.parameters(), lr=1e-3)

    def step():
        loss, _ = net.loss(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()

    t = _timed(step, steps, warmup=1)
    net.eval()
    img, lang = batch["images"][:1], batch["lang"][:1]
    with torch.no_grad():
        act = _timed(lambda: net.predict(img, lang), queries, warmup=1)
    return {"trained_weights": trained, "batch_size": bs, "threads": torch.get_num_threads(),
            "parameters": sum(p.numel() for p in net.parameters()),
            "train_samples_per_s": round(bs / statistics.median(t), 2),
            "train_ms_per_step": round(1000 * statistics.median(t), 1),
            "infer_ms_per_act": round(1000 * statistics.median(act), 2)}


#: name -> benchmark function(steps, queries) -> dict; the captioner and reward register theirs here
BENCHES: dict[str, Callable[..., dict[str, Any]]] = {"vision": bench_vision, "gcmp": bench_gcmp,
                                                     "actor": bench_actor}


def bench_models(steps: int = 5, queries: int = 20, only: Sequence[str] | None = None,
                 threads: int = 2) -> dict[str, Any]:
    """Every registered model benchmark (or ``only`` those), with the machine described."""
    import torch

    torch.set_num_threads(threads)
    out: dict[str, Any] = {"machine": {"python": platform.python_version(), "torch": torch.__version__,
                                       "cpus": os.cpu_count(), "threads": torch.get_num_threads(),
                                       "load_average_1min": round(os.getloadavg()[0], 2)
                                       if hasattr(os, "getloadavg") else None},
                           "steps": steps, "queries": queries}
    for name, fn in BENCHES.items():
        if only is None or name in only:
            out[name] = fn(steps, queries)
    return out
