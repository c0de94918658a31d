"""Benchmarks of MultiReAct's models: the captioner and the reward, training samples/s and inference latency.

:func:`bench_captioner_reward` measures, on this machine and with the default configs
(``conf/captioner/default.yaml``, ``conf/reward/default.yaml``):

- training throughput (samples/s: forward + backward + AdamW step, the frozen tower's features
  precomputed as in the stages), the captioner at a typical (3) and the maximum number of key
  frames, the reward at its configured batch size;
- inference latency: ``video_captioning`` on a demonstration video end to end (key frames from
  the pixels, tower, greedy generation) and ``sentence_reward`` on one (start, now) pair of images (tower
  included),
  median of ``repeats``.

Trained models (``models/captioner``, ``models/reward``) are used when present (generation
length depends on the weights); otherwise freshly built ones (their generation runs to
``max_new_tokens`` or stops at random, so captioner latency is then marked ``untrained``). The
video is the first multi-step episode of ``data/demos`` when it exists, else a synthetic one.

Command:
    python -m pipelines.models.bench_multireact [--out reports/bench/multireact.json]

Example (tiny models, ~10 s; tests/models/test_reward.py runs it as a slow test):
    >>> r = bench_captioner_reward(steps=1, repeats=1, tiny=True)  # doctest: +SKIP
    >>> sorted(r), r["captioner"]["train_samples_per_s"]["k3"] > 0  # doctest: +SKIP
    (['captioner', 'reward', 'threads'], True)
"""

from __future__ import annotations

import json
import statistics
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[2]
TINY = {"vision_source": "scratch", "vision": {"stem_channels": [4, 8], "dim": 16, "layers": 1, "heads": 2}}
TINY_GIT = {"hidden_size": 32, "num_hidden_layers": 1, "num_attention_heads": 2, "intermediate_size": 64}
TINY_TEXT = {"hidden_size": 32, "num_hidden_layers": 1, "num_attention_heads": 2, "intermediate_size": 64,
             "max_position_embeddings": 32}


def _median_ms(fn, repeats: int) -> float:
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return round(statistics.median(ts) * 1000, 2)


def _group(name: str) -> dict[str, Any]:
    from omegaconf import OmegaConf

    cfg = OmegaConf.load(ROOT / "conf" / name / "default.yaml")
    cfg = OmegaConf.merge({"seed": 0, "demos": {"out_dir": "data/demos", "repo_id": "local/vima_demos"}}, {name: cfg})
    return OmegaConf.to_container(cfg, resolve=True)[name]


def _demo_video(synthetic: bool = False) -> tuple[np.ndarray, str]:
    root = ROOT / "data" / "demos" / "lerobot"
    if (root / "meta" / "info.json").exists() and not synthetic:
        from pipelines.models.demo_clips import iter_episode_videos, read_sidecar

        lines = read_sidecar(root)
        want = next((i for i, m in enumerate(lines) if len(m["sub_instructions"]) >= 2), 0)
        for k, frames in iter_episode_videos(root):
            if k == want:
                return frames, f"data/demos episode {k} ({lines[k]['task']}, {len(frames)} frames)"
    rng = np.random.default_rng(0)
    return (rng.random((60, 128, 256, 3)) * 255).astype(np.uint8), "synthetic (60 random frames)"


def _timed_steps(model, batch_fn, steps: int) -> float:
    """Samples per second of forward + backward + AdamW over ``steps`` steps (one warm-up step first)."""
    params = [p for p in model.parameters() if p.requires_grad]
    if not params:  # a model loaded for inference is frozen: time the base phase (everything but the tower)
        params = [p for n, p in model.named_parameters() if ".tower." not in n]
        for p in params:
            p.requires_grad_(True)
    opt = torch.optim.AdamW(params, lr=1e-4)
    model.train()
    n = 0
    t = 0.0
    for s in range(steps + 1):
        batch = batch_fn()
        t0 = time.perf_counter()
        loss = model.loss(batch)[0]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if s:  # the first step warms up allocators and kernels
            t += time.perf_counter() - t0
            n += len(batch["input_ids"] if "input_ids" in batch else batch["positive"])
    model.eval()
    return round(n / max(t, 1e-9), 2)


def bench_captioner(steps: int = 5, repeats: int = 5, tiny: bool = False) -> dict[str, Any]:
    """Captioner training samples/s (3 and the maximum of key frames) and video_captioning latency."""
    from pipelines.models.captioner import (
        PLACE_POINTER,
        POINTER_WORDS,
        Captioner,
        CaptionerConfig,
        build_word_tokenizer,
        format_caption,
        video_captioning,
    )

    g = _group("captioner")
    saved = ROOT / g["out_dir"]
    trained = (saved / "config.json").exists() and not tiny
    if trained:
        model = Captioner.from_pretrained(saved)
    else:
        mc = dict(g["model"], **(dict(TINY, git=TINY_GIT, max_new_tokens=8) if tiny else {}))
        tower = ROOT / mc["vision_source"] / "config.json"
        if not tiny and not tower.exists():
            mc.update(vision_source="scratch", vision={})
        elif not tiny and not mc.get("tags"):   # the stage names the tower's classes as its demos say them
            classes = json.loads(tower.read_text()).get("classes", {})
            mc["tags"] = {h: ["" if i == 0 else n.replace("_", " ") for i, n in enumerate(classes[h])]
                          for h in g.get("tag_heads") or [] if h in classes}
        if not mc.get("tags"):   # object slots copy tag words: without trained tags, no slots
            mc["slots"] = False
        words = [w for names in (mc.get("tags") or {}).values() for w in names]
        model = Captioner(CaptionerConfig(**mc), build_word_tokenizer(
            ["put the red block into the blue bowl to the peg", *words, *POINTER_WORDS, PLACE_POINTER]), root=ROOT)
    bs = int(g["train"]["batch_size"])
    if model.config.slots:   # pointer words and their slots, as the stage's targets have them
        caption = format_caption(["put the [TEX] [SHP] into the [TEX] [SHP]", "move the [TEX] [SHP] to the "
                                  + ("[POS]" if model.places else "left") + " peg"])
    else:
        caption = format_caption(["put the red swirl block into the blue bowl", "rotate the green letter A 90 degrees"])
    h, w = model.config.image_size

    def batch_of(k: int):
        def make():
            feats = model.frame_features(torch.rand(bs, k, 3, h, w))
            batch = {"pixel_values": model.video_inputs(feats), **model.encode_texts([caption] * bs)}
            if model.config.slots:
                ptr = torch.isin(batch["input_ids"], torch.tensor(model.pointer_ids))
                labels = torch.full_like(batch["input_ids"], -100)
                slots = [2, 2, 3, 3, 2 * (k - 1), 2 * (k - 1)] + ([2 * (k - 1)] if model.places else [])
                labels[ptr] = torch.tensor(slots * bs)
                batch["pointer_labels"] = labels
            return batch
        return make

    k_max = model.config.frames
    train = {"k3": _timed_steps(model, batch_of(min(3, k_max)), steps),
             f"k{k_max}": _timed_steps(model, batch_of(k_max), steps)}
    video, source = _demo_video(synthetic=tiny)
    if video.shape[1:3] != (h, w):
        video = (np.random.default_rng(0).random((60, h, w, 3)) * 255).astype(np.uint8)
        source = f"synthetic (60 random {h}x{w} frames)"
    out = video_captioning(video, model=model)
    latency = _median_ms(lambda: video_captioning(video, model=model), repeats)
    from pipelines.models.captioner import VideoCaptioner

    return {"trained": trained, "batch_size": bs, "train_samples_per_s": train, "video": source,
            "video_frames": int(len(video)), "frames_read": len(VideoCaptioner(model).frames_of(video)),
            "video_captioning_ms": latency, "sub_instructions": len(out),
            "parameters": int(sum(p.numel() for p in model.parameters()))}


def bench_reward(steps: int = 5, repeats: int = 5, tiny: bool = False) -> dict[str, Any]:
    """Reward training samples/s and sentence_reward latency (start and current image, tower included)."""
    from pipelines.models.reward import RewardConfig, RewardModel, build_tokenizer, sentence_reward

    g = _group("reward")
    saved = ROOT / g["out_dir"]
    trained = (saved / "config.json").exists() and not tiny
    sentence = "put the red block into the blue bowl"
    if trained:
        model = RewardModel.from_pretrained(saved)
    else:
        mc = dict(g["model"], **(dict(TINY, text=TINY_TEXT, pooler={"dim": 32, "layers": 1, "heads": 2})
                                 if tiny else {}))
        if not tiny and not (ROOT / mc["vision_source"] / "config.json").exists():
            mc.update(vision_source="scratch", vision={})
        if not mc.get("tags") and "slots" in RewardConfig.__dataclass_fields__:   # no trained tags, no slots
            mc["slots"] = False
        cfg = RewardConfig(**mc)
        model = RewardModel(cfg, build_tokenizer(cfg, [sentence, "not"]), root=ROOT)
    bs = int(g["train"]["batch_size"])
    h, w = model.config.image_size
    frames = (model.config.frames,) if model.config.frames > 1 else ()
    (pos,), (neg,) = model.assertions([sentence])

    def make():
        return {"pixel_values": model.pixel_values(torch.rand(bs, *frames, 3, h, w)), "positive": [pos] * bs,
                "negative": [neg] * bs, "sentence": [sentence] * bs, "holds": torch.arange(bs) % 2 == 0}

    train = _timed_steps(model, make, steps)
    rng = np.random.default_rng(0)
    start, img = ((rng.random((h, w, 3)) * 255).astype(np.uint8) for _ in range(2))
    sentence_reward(start, img, sentence, 2, model=model)
    latency = _median_ms(lambda: sentence_reward(start, img, sentence, 2, model=model), repeats)
    x = torch.rand(64, *frames, 3, h, w)
    batched = _median_ms(lambda: model.judge(x, [pos] * 64, [neg] * 64, sentences=[sentence] * 64),
                         max(1, repeats // 2))
    return {"trained": trained, "batch_size": bs, "train_samples_per_s": train, "subgoal_reward_ms": latency,
            "judge_batch64_ms_per_image": round(batched / 64, 3),
            "parameters": int(sum(p.numel() for p in model.parameters()))}


def bench_captioner_reward(steps: int = 5, repeats: int = 5, threads: int | None = 2, tiny: bool = False
                           ) -> dict[str, Any]:
    """Both models' training samples/s and inference latency (see the module docstring)."""
    if threads:
        torch.set_num_threads(int(threads))
    torch.manual_seed(0)
    return {"threads": torch.get_num_threads(), "captioner": bench_captioner(steps, repeats, tiny),
            "reward": bench_reward(steps, repeats, tiny)}


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    out = None
    if "--out" in args:
        k = args.index("--out")
        out = Path(args[k + 1])
        del args[k:k + 2]
    res = bench_captioner_reward()
    text = json.dumps(res, indent=1)
    print(text)
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
