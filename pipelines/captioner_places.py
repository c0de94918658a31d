"""Where the captioner's place words come from: the moved slot's place against the labels, per move.

A diagnostic, in no stage's deps: for every towers-of-hanoi demo of ``data/demos_ravens`` it reads the
moved slot's place (:func:`pipelines.models.captioner.place_index` of where the slot's object went,
the word ``[POS]`` renders) at each sub-goal's key-frame transition and compares it with the peg the
sub-instruction names (the geometry's bound on the captions' pegs); on the held-out demos (the last
``--test-per-task`` seeds, as the stage holds them out) it also decodes the captions and compares their
peg and disk-size words. ``--strong F`` (repeatable) re-measures with :func:`split_move` run on the
cells changed at least F times the most changed one (0 = every changed cell, the model's own split).

Command (after ``dvc repro train_captioner``; ~40 s per ``--strong`` value on one thread):
    python -m pipelines.captioner_places --strong 0 --strong 0.5 [--out reports/bench/captioner_places.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Any

SIZES = ("small", "medium", "large")


@contextmanager
def strong_split(frac: float):
    """While active, slot evidence splits moves on the strongly changed cells only (``frac`` > 0)."""
    import torch

    import pipelines.models.captioner as cap

    real = cap.split_move
    if frac > 0:
        def split(w, grid, col_a, col_b, iters=8):
            return real(w * (w >= frac * w.amax(-1, keepdim=True)).to(w.dtype), grid, col_a, col_b, iters)
        cap.split_move = split
    try:
        with torch.no_grad():
            yield
    finally:
        cap.split_move = real


def measure(model_dir: Path, demos_dir: Path, repo_id: str, fracs: list[float], test_per_task: int = 4,
            task: str = "towers_of_hanoi") -> dict[str, Any]:
    """Per ``--strong`` value: the moved slot's place vs the labels over every demo of ``task``; and the
    held-out demos' decoded captions (pegs and sizes), with the model's own split."""
    import torch

    from pipelines.models.captioner import Captioner, parse_caption, place_index, select_frames
    from pipelines.models.demo_clips import load_demo_episodes, place_word, split_by_task, subgoal_transitions
    from pipelines.train_captioner import FrameStore, decode_set

    torch.set_num_threads(1)
    m = Captioner.from_pretrained(model_dir)
    places, nouns = m.places or ["left", "middle", "right"], list(m.config.place_nouns) or ["peg"]
    eps = [e for e in load_demo_episodes(demos_dir, "top", m.config.keyframes, repo_id, keep="keyframes")
           if e.task == task]
    if not eps:
        raise ValueError(f"captioner_places: no {task} demos in {demos_dir}")
    _, test = split_by_task(eps, test_per_task)
    store = FrameStore(m, {"all": eps, "test": test}, 16)
    enc = m.frame_encoder
    out: dict[str, Any] = {"model": str(model_dir), "demos": len(eps), "task": task, "geometry": {}}
    for frac in fracs:
        hits, wrong = [], []
        with strong_split(frac):
            for i, ep in enumerate(eps):
                frames = select_frames(ep.keyframes, m.config.frames, pad=m.config.pad_frames)
                ev = enc.video_evidence(store.video("all", i, frames)[None])
                span = enc.video_span(ev)
                ts = subgoal_transitions(frames, [int(s["end"]) - 1 for s in ep.sub_instructions])
                for k, (s, t) in enumerate(zip(ep.sub_instructions, ts, strict=True)):
                    want = place_word(s["text"], places, nouns)
                    if want is None:
                        continue
                    got = places[int(place_index(ev[t]["points"][:, :1, 1], span, enc.grid, len(places)))]
                    hits.append(got == want[1])
                    if got != want[1]:
                        wrong.append([ep.seed, k + 1])
        out["geometry"][str(frac)] = {"moves": len(hits), "place_right": round(sum(hits) / len(hits), 4),
                                      "wrong": wrong}
    pegs, sizes = [], []
    for ep, o in zip(test, decode_set(m, store, "test", test, 16), strict=True):
        pred = parse_caption(o.text())
        for i, ref in enumerate(ep.texts):
            p = pred[i] if i < len(pred) else ""
            want, got = place_word(ref, places, nouns), place_word(p, places, nouns)
            if want is not None:
                pegs.append(got is not None and got[1] == want[1])
            size = [w for w in ref.split() if w in SIZES]
            if size:
                sizes.append(size[0] in p.split())
    out["held_out_captions"] = {"demos": len(test), "pegs_right": f"{sum(pegs)}/{len(pegs)}",
                                "sizes_right": f"{sum(sizes)}/{len(sizes)}"}
    return out


def main(argv: list[str] | None = None) -> int:
    from pipelines.config import ROOT

    ap = argparse.ArgumentParser(prog="python -m pipelines.captioner_places", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default="models/captioner")
    ap.add_argument("--demos", default="data/demos_ravens/lerobot")
    ap.add_argument("--repo-id", default="local/ravens_demos")
    ap.add_argument("--strong", type=float, action="append", help="split on cells >= F x the most changed")
    ap.add_argument("--test-per-task", type=int, default=4)
    ap.add_argument("--out", default="")
    a = ap.parse_args(argv)
    res = measure(ROOT / a.model, ROOT / a.demos, a.repo_id, a.strong or [0.0], a.test_per_task)
    text = json.dumps(res, indent=1)
    print(text)
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(text + "\n")
        print(f"wrote {a.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
