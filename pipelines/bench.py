"""Benchmarks (scripts, not timed tests): each writes a JSON file under reports/bench/.

Commands:
    python -m pipelines.bench sim                 # reports/bench/sim.json
    python -m pipelines.bench sim --episodes 20 --cores 0
    python -m pipelines.bench sim --suites ravens --episodes 10
    python -m pipelines.bench planning            # reports/bench/planning.json
    python -m pipelines.bench data                # reports/bench/data.json
    python -m pipelines.bench eval                # reports/bench/eval.json (1 vs 2 worker processes)
    python -m pipelines.bench models --cores all  # reports/bench/models.json (vision, GCMP, captioner, reward)
    OMP_WAIT_POLICY=ACTIVE python -m pipelines.bench models --cores all --out reports/bench/models_omp_active.json
    python -m pipelines.bench omp                 # reports/bench/omp.json: training speed per OpenMP wait policy
    python -m pipelines.bench sentence            # reports/bench/sentence.json: the sentence model per backend
    python -m pipelines.bench perception          # reports/bench/perception.json: pixel perceptors on vima L1
    python -m pipelines.bench codec               # reports/bench/codec.json: the tower through each demo codec
    python -m pipelines.bench rotation            # reports/bench/rotation.json: turns read from the demos' pixels
    python -m pipelines.bench colours             # reports/bench/colours.json: plain colours read from the pixels

``sentence`` loads the bundled all-MiniLM-L6-v2 with each backend of
:func:`pipelines.planning.retrieval.load_sentence_model` (``light``, ``sentence_transformers``) in a fresh
process each: seconds to import and load, to encode the first text, ms per text (a 16-token instruction and a
256-token document), whether torch got imported, and the largest difference between the two backends' vectors.

``perception`` renders ``--episodes`` seeds (from the evaluation seeds) of eight vima tasks (or ``--tasks``) at
L1 (a task's first level) and scores the pixel perceptors against the simulator's objects: the vision tower's
objects (:func:`pipelines.perception.tower_objects.tower_objects`, what ``gcmp``'s ``describe`` says) on the table
and the prompt images (found at IoU >= 0.5, named exactly as the prompt names them, spurious; ``by_shape``
per image kind and shape), and how often
``locate(description)`` on the table image hits the described object (IoU >= 0.5) for ``gcmp`` (its
answer checked by the tower, the default), ``gcmp_decoder`` (``verify: none``: the decoder alone) and
``classical``. Needs ``models/gcmp``.

``codec`` passes ``--episodes`` x 15 test_id scenes of ``data/scenes`` (300 by default) through h264 at each
(crf, pixel format) of ``--settings`` (the demos' encoder, :func:`codec_roundtrip`) and scores the vision tower
of ``models/vision`` on the decoded images against the raw renders it was pretrained on: per-object
(``*_instance_acc``) and per-cell accuracy, mean absolute pixel error and bytes per frame (an upper bound: the
scenes are unrelated images, a demo's frames are not). Needs ``data/scenes`` and ``models/vision``.

``rotation`` reads every "rotate the X N degrees" sub-goal of the demo datasets of ``--demos`` (a comma list
of ``lerobot/`` folders; the vima demos and their held-out set by default) and estimates N from the frames at
the sub-goal's boundaries with :func:`pipelines.models.demo_clips.estimate_rotation` (pixels only): per task
and dataset the share exact (to the 5 degrees the labels round to), within 10 degrees, and snapped to the
angles the first dataset's sub-instructions say (:func:`~pipelines.models.demo_clips.snap_angle`: what a copy
pointer with that vocabulary would write), with the worst misses. Needs the demos stages' outputs.

``colours`` names the moved object and the base of every sub-goal of the demo datasets of ``--demos`` (the
ravens demos by default) from the key frames the captioner reads around it (:func:`~pipelines.models.captioner.
select_frames` of the model config's key frames, the transition :func:`~pipelines.models.demo_clips.
subgoal_transitions` gives) with :func:`pipelines.models.demo_clips.slot_colours` over the sim's plain colours,
against the labels' textures: per task the share right, none found, and the commonest confusions. Needs the demos
stages' outputs (and ``conf/captioner``'s key-frame options).

``sim`` measures render frames/s per camera (RGB and segmentation), physics steps/s, and oracle
episodes/s (and mean score) per task of every suite, all in one process pinned to one core
(``--cores``, a comma list of CPU ids; ``--cores all`` to not pin). An oracle episode counts
everything a user pays for: sampling, building the MuJoCo model, settling, prompt-asset images,
both cameras rendered after every action, and the success check.

``omp`` runs the ``models`` training benchmark (vision tower and GCMP) in a fresh process per
OpenMP wait policy (PASSIVE, ACTIVE, and the library default, on 2 threads; PASSIVE on 1), interleaved
over ``--episodes``/10 rounds (at least 2) so a load change hits every setting alike, and records the
1-minute load average before each (a loaded machine favours PASSIVE: read the figure beside it).

``models`` times training steps (samples/s) and single-query inference (ms) of the vision tower,
GCMP, the captioner and the reward at their configured sizes, with the trained weights under
models/ when they exist (:mod:`pipelines.models.bench`, :mod:`pipelines.models.bench_multireact`).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

from pipelines.config import ROOT


def _pin(cores: str) -> list[int]:
    if cores != "all" and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {int(c) for c in cores.split(",")})
    return sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []


def bench_sim(episodes: int, seed_start: int = 300000, tasks: list[str] | None = None,
              suites: list[str] | None = None) -> dict:
    """Render, physics and oracle-episode throughput, per task of every suite (or the given ones)."""
    import mujoco
    import numpy as np

    from pipelines.agents.oracle import OracleAgent
    from pipelines.sim import ObjectInstance, World
    from pipelines.tasks import load_suite, task_names
    from pipelines.tasks import suites as all_suites
    from pipelines.tasks.env import TabletopEnv

    out: dict = {}
    objs = [ObjectInstance(s, t, x=x, y=y) for s, t, x, y in [
        ("block", "red", 0.4, 0.2), ("bowl", "blue_swirl", 0.6, -0.2), ("letter_a", "granite", 0.35, -0.3),
        ("star", "tiger", 0.65, 0.3), ("heart", "red_polka_dot", 0.5, 0.0), ("pallet", "wooden", 0.3, 0.35)]]
    w = World(objs)
    w.settle()
    n = 300
    render = {}
    for cam in ("top", "front"):
        w.render(cam)
        t = time.perf_counter()
        for _ in range(n):
            w.render(cam)
        rgb = n / (time.perf_counter() - t)
        t = time.perf_counter()
        for _ in range(n):
            w.segmentation(cam)
        seg = n / (time.perf_counter() - t)
        render[cam] = {"rgb_fps": round(rgb, 1), "segmentation_fps": round(seg, 1)}
    out["render"] = {"resolution": [w.config.image_height, w.config.image_width], **render}
    # physics: 6 free bodies resting in contact with the table
    steps = 20000
    t = time.perf_counter()
    mujoco.mj_step(w.model, w.data, nstep=steps)
    out["physics"] = {"steps_per_s": round(steps / (time.perf_counter() - t)), "free_bodies": len(objs),
                      "timestep_s": w.config.timestep}
    w.close()

    agent = OracleAgent()
    out["oracle"] = {"observation": "rgb top + front after every action, prompt assets at reset"}
    for suite_name in suites or all_suites():
        suite = load_suite(suite_name)
        names = [t for t in task_names(suite_name) if not tasks or t in tasks]
        if not names:
            continue
        per_task = {}
        for task in names:
            level = suite.levels_of(task)[0]
            env = TabletopEnv(suite, task, level, segmentation=False, render_assets=True)
            env.reset(seed=seed_start - 1)  # warm-up (first GL upload, imports)
            wins, acts, score = 0, 0, 0.0
            t = time.perf_counter()
            for s in range(seed_start, seed_start + episodes):
                obs, info = env.reset(seed=s)
                res = agent.run_episode(env, obs, info)
                wins += res.success
                acts += res.steps
                score += res.score
            dt = time.perf_counter() - t
            settings = {k: v for k, v in (getattr(env.task, "world_overrides", {}) or {}).items()}
            env.close()
            per_task[task] = {"level": level, "episodes": episodes, "episodes_per_s": round(episodes / dt, 2),
                              "actions_per_episode": round(acts / episodes, 2),
                              "success_rate": round(wins / episodes, 3), "mean_score": round(score / episodes, 3),
                              "objects": len(env.episode.objects), "world_overrides": settings}
            print(f"  {suite_name}/{task:28s} {per_task[task]['episodes_per_s']:7.2f} ep/s", file=sys.stderr)
        out["oracle"][suite_name] = {
            "tasks": per_task,
            "mean_episodes_per_s": round(float(np.mean([v["episodes_per_s"] for v in per_task.values()])), 2),
            "min_episodes_per_s": round(float(min(v["episodes_per_s"] for v in per_task.values())), 2)}
    return out


def bench_eval(episodes: int, agent: str = "ramp", workers: tuple[int, ...] = (1, 2)) -> dict:
    """Evaluation throughput with 1 and N worker processes (the same rows, in the same order).

    ``episodes_per_s`` includes starting the workers (each builds the agent once: seconds for RAMP's
    sentence model), as a user pays it; ``steady_episodes_per_s`` counts from the first row to the
    last, what a long evaluation runs at.
    """
    from pipelines import evaluate
    from pipelines.config import compose

    sel = [f"agent={agent}", f"eval.episodes={episodes}", "eval.keyframes=0"]
    triples = evaluate.selection(compose(sel))
    out: dict = {"agent": agent, "episodes": len(triples), "runs": {}}
    rows = {}
    for w in workers:
        seen: list[float] = []
        t = time.perf_counter()
        df = evaluate.run_episodes(compose([*sel, f"eval.workers={w}"]), triples,
                                   on_row=lambda row, seen=seen: seen.append(time.perf_counter()))
        dt = time.perf_counter() - t
        rows[w] = df.drop(columns="wall_time_s")
        steady = (len(seen) - 1) / (seen[-1] - seen[0]) if len(seen) > 1 and seen[-1] > seen[0] else 0.0
        out["runs"][str(w)] = {"workers": w, "seconds": round(dt, 2), "episodes_per_s": round(len(triples) / dt, 2),
                               "startup_s": round(seen[0] - t, 2) if seen else None,
                               "steady_episodes_per_s": round(steady, 2)}
        print(f"  {w} worker(s): {len(triples) / dt:.2f} ep/s overall, {steady:.2f} ep/s once started",
              file=sys.stderr)
    base = out["runs"][str(workers[0])]
    for w in workers[1:]:
        r = out["runs"][str(w)]
        r["speedup"] = round(r["episodes_per_s"] / base["episodes_per_s"], 2)
        r["steady_speedup"] = round(r["steady_episodes_per_s"] / base["steady_episodes_per_s"], 2) \
            if base["steady_episodes_per_s"] else None
        r["rows_identical"] = bool(rows[w].equals(rows[workers[0]]))
    return out


def bench_planning() -> dict:
    """Retrieval latency per scorer and sandbox executor overhead (planning issue)."""
    from pipelines.planning import retrieval
    from pipelines.planning.codebase import load_codebase

    root = ROOT / "codebase"
    if not any(root.glob("*.py")):
        root = ROOT / "tests" / "planning" / "fixtures" / "codebase"
    programs = load_codebase(root)
    queries = [p.instruction for p in programs][:20] * 3
    out: dict = {"codebase": str(root.relative_to(ROOT)), "programs": len(programs), "scorers": {}}
    docs = [retrieval.program_document(p) if hasattr(retrieval, "program_document") else p.instruction
            for p in programs]
    for method in ("tfidf", "bm25", "sbert"):
        scorer = retrieval.make_scorer(method)
        scorer.fit(docs)
        out["scorers"][method] = {"ms_per_query": round(retrieval.measure_latency(scorer, queries), 3)}
    # the full RAMP query: rewrite + TF-IDF coarse top-5 + sentence-embedding rerank to top-2
    from pipelines.planning.rewriter import OfflineRewriter, suite_vocabulary

    full = retrieval.Retriever(programs, retrieval.RetrievalConfig(), rewriter=OfflineRewriter(suite_vocabulary()))
    full.retrieve(queries[0])  # loads the sentence model and caches the template vectors
    t = time.perf_counter()
    for q in queries:
        full.retrieve(q)
    out["ramp_retrieve_with_rerank_ms_per_query"] = round(1000 * (time.perf_counter() - t) / len(queries), 3)
    try:
        from pipelines.planning.sandbox import measure_overhead

        out["executor_overhead_ms"] = round(float(measure_overhead()), 3)
    except ImportError:
        out["executor_overhead_ms"] = None
    return out


def _write(name: str, result: dict, out: str | None = None) -> Path:
    path = Path(out) if out else ROOT / "reports" / "bench" / f"{name}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(result, indent=1) + "\n")
    os.replace(tmp, path)
    return path


def codec_roundtrip(images, crf: int, pix_fmt: str, codec: str = "h264", gop: int = 2):
    """``images`` (N, H, W, 3) uint8 encoded as one video at (``crf``, ``pix_fmt``) with PyAV, as the demos stage
    encodes its episodes, and decoded again: (decoded images, bytes of the encoded stream).

    >>> import numpy as np
    >>> x = np.random.default_rng(0).integers(0, 255, (4, 32, 64, 3), dtype=np.uint8)
    >>> fine, coarse = codec_roundtrip(x, 0, "yuv444p")[0], codec_roundtrip(x, 40, "yuv420p")[0]
    >>> fine.shape == x.shape, bool(np.abs(fine - x.astype(int)).mean() < np.abs(coarse - x.astype(int)).mean())
    (True, True)
    """
    import io

    import av
    import numpy as np

    buf = io.BytesIO()
    with av.open(buf, "w", format="mp4") as box:
        stream = box.add_stream(codec, rate=10)
        stream.width, stream.height, stream.pix_fmt = images.shape[2], images.shape[1], pix_fmt
        stream.options = {"crf": str(crf), "g": str(gop)}
        for im in images:
            for packet in stream.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(im), format="rgb24")):
                box.mux(packet)
        for packet in stream.encode():
            box.mux(packet)
    size = buf.getbuffer().nbytes
    buf.seek(0)
    with av.open(buf) as box:
        out = np.stack([f.to_ndarray(format="rgb24") for f in box.decode(video=0)])
    return out, size


def bench_codec(scenes: int = 300, settings: tuple[str, ...] = ("raw", "30:yuv420p", "30:yuv444p", "23:yuv444p",
                                                                   "18:yuv444p", "0:yuv444p")) -> dict[str, Any]:
    """The vision tower's accuracy on ``scenes`` test_id scenes, raw and through each ``crf:pix_fmt`` setting."""
    import numpy as np

    from pipelines.datasets.scenes import SceneStore
    from pipelines.models.vision import VisionEncoder
    from pipelines.pretrain_vision import COLUMNS, SceneTensors, evaluate

    tower_dir = ROOT / "models" / "vision"
    classes = json.loads((tower_dir / "config.json").read_text())["classes"]
    rows = [r for r in SceneStore(ROOT / "data" / "scenes").rows("test", COLUMNS) if r["distribution"] == "id"]
    data = SceneTensors(rows[:scenes], classes)
    model = VisionEncoder.from_pretrained(tower_dir)
    raw = data.images.copy()
    out: dict[str, Any] = {"scenes": len(data), "image": list(raw.shape[1:3]), "settings": {}}
    for setting in settings:
        if setting == "raw":
            data.images, size = raw, None
        else:
            crf, pix = setting.split(":")
            data.images, size = codec_roundtrip(raw, int(crf), pix)
        acc = evaluate(model, data)
        out["settings"][setting] = {
            **{k: v for k, v in acc.items() if k.endswith("_instance_acc") or k.endswith("_object_acc")},
            "pixel_error": round(float(np.abs(data.images.astype(np.int16) - raw).mean()), 3),
            "bytes_per_frame": None if size is None else int(size // len(raw))}
    data.images = raw
    return out


ROTATE_TEXT = r"rotate the (.+?) (\d+) degrees( clockwise)?"


def bench_rotation(roots: tuple[str, ...] = ("data/demos/lerobot", "data/demos_heldout/lerobot")) -> dict[str, Any]:
    """How well the pixel rotation estimate reads the angle of every rotation sub-goal of the demos at ``roots``,
    from the sub-goal's boundary frames (``boundaries``) and from the captioner's key frames around it
    (``keyframes``: the last key frame at or before its start, the key frame after it nearest its settled end)."""
    import re
    from collections import defaultdict

    from pipelines.models.demo_clips import angle_distance, estimate_rotation, load_demo_episodes, snap_angle

    rx = re.compile(ROTATE_TEXT)
    vocab: list[int] = []
    out: dict[str, Any] = {"roots": list(roots), "datasets": {}}

    def angle(a, z) -> int | None:
        est = estimate_rotation(a, z)
        return None if est is None else est.degrees

    for n_root, root in enumerate(roots):
        path = Path(root) if Path(root).is_absolute() else ROOT / root
        if not path.exists():
            raise FileNotFoundError(f"bench rotation: {path} does not exist (run the demos stages first)")
        cases = []
        for ep in load_demo_episodes(path, keep="keyframes+boundaries"):
            b, kf, last = ep.boundaries, sorted(ep.keyframes), ep.length - 1
            for j, sub in enumerate(ep.sub_instructions):
                m = rx.search(sub["text"])
                if not m:
                    continue
                true = int(m.group(2)) * (-1 if m.group(3) else 1)
                k0 = max([k for k in kf if k <= b[j]], default=kf[0])
                after = [k for k in kf if k > k0] or [kf[-1]]
                k1 = min(after, key=lambda k: abs(k - b[j + 1]))
                cases.append((ep.task, ep.seed, true, {
                    "boundaries": angle(ep.frames[min(b[j], last)], ep.frames[min(b[j + 1], last)]),
                    "keyframes": angle(ep.frames[k0], ep.frames[k1])}))
        if n_root == 0:
            vocab = sorted({c[2] for c in cases})
        res: dict[str, Any] = {}
        for frames in ("boundaries", "keyframes"):
            per: dict[str, dict[str, Any]] = defaultdict(lambda: {"n": 0, "exact": 0, "within_10": 0, "snapped": 0,
                                                                  "none": 0})
            misses = []
            for task, seed, true, ests in cases:
                est = ests[frames]
                for key in (task, "all"):
                    r = per[key]
                    r["n"] += 1
                    if est is None:
                        r["none"] += 1
                        continue
                    r["exact"] += int(angle_distance(est, true) == 0)
                    r["within_10"] += int(angle_distance(est, true) <= 10)
                    r["snapped"] += int(snap_angle(est, vocab) == true)
                if est is None or angle_distance(est, true) > 10:
                    misses.append({"task": task, "seed": seed, "true": true, "estimate": est})
            for r in per.values():
                for k in ("exact", "within_10", "snapped"):
                    r[f"{k}_rate"] = round(r[k] / r["n"], 4) if r["n"] else None
            res[frames] = {"per_task": dict(per), "misses": misses[:20]}
        out["datasets"][root] = res
    out["vocabulary"] = vocab
    return out


def bench_colours(roots: tuple[str, ...] = ("data/demos_ravens/lerobot",)) -> dict[str, Any]:
    """How well :func:`~pipelines.models.demo_clips.slot_colours` names the plain colours of every sub-goal's moved
    object (its ``objects`` [0]) and base ([1], where it has a plain colour) of the demos at ``roots``, from the
    key-frame transition the captioner reads the sub-goal on."""
    from collections import Counter, defaultdict

    from pipelines.config import compose
    from pipelines.models.captioner import select_frames
    from pipelines.models.demo_clips import load_demo_episodes, slot_colours, subgoal_transitions
    from pipelines.train_captioner import resolve_palette

    cc = compose([]).captioner.model
    kcfg, k = dict(cc.keyframes), int(cc.frames)
    palette = resolve_palette("plain")
    out: dict[str, Any] = {"roots": list(roots), "palette": sorted(palette), "frames": k, "datasets": {}}
    for root in roots:
        path = Path(root) if Path(root).is_absolute() else ROOT / root
        if not path.exists():
            raise FileNotFoundError(f"bench colours: {path} does not exist (run the demos stages first)")
        hits: dict[str, dict[str, list[int]]] = defaultdict(lambda: {"moved": [], "base": []})
        none: dict[str, Counter] = defaultdict(Counter)
        wrong: dict[str, Counter] = defaultdict(Counter)
        for ep in load_demo_episodes(path, "top", kcfg, keep="keyframes"):
            frames = select_frames(ep.keyframes, k, pad=bool(cc.pad_frames))
            ts = subgoal_transitions(frames, [int(s["end"]) - 1 for s in ep.sub_instructions])
            by = {str(o.get("description")): o for o in ep.objects}
            for sub, t in zip(ep.sub_instructions, ts, strict=True):
                got = slot_colours(ep.frames[frames[t - 1]], ep.frames[frames[t]], palette)
                descs = sub.get("objects") or []
                for r, role in enumerate(("moved", "base")):
                    o = by.get(str(descs[r])) if r < len(descs) else None
                    want = None if o is None else str(o.get("texture"))
                    if want not in palette:
                        continue
                    name = None if got is None else (got.moved, got.base)[r]
                    for key in (ep.task, "all"):
                        hits[key][role].append(int(name == want))
                        if name is None:
                            none[key][role] += 1
                    if name is not None and name != want:
                        wrong[ep.task][f"{role}: {want} -> {name}"] += 1
        out["datasets"][root] = {
            task: {role: {"n": len(v), "right": round(sum(v) / len(v), 4) if v else None,
                          "none": none[task][role]} for role, v in roles.items()}
                  | ({"confusions": dict(wrong[task].most_common(5))} if task in wrong else {})
            for task, roles in sorted(hits.items())}
    return out


def bench_omp(rounds: int = 2, steps: int = 8) -> dict[str, Any]:
    """Training samples/s of the vision tower and GCMP per (OMP_WAIT_POLICY, threads), each in a fresh
    process (the policy is read when torch loads); medians over ``rounds`` interleaved rounds."""
    import statistics
    import subprocess

    settings = [("PASSIVE", 2), ("ACTIVE", 2), ("default", 2), ("PASSIVE", 1)]
    code = ("import json,sys; from pipelines.models.bench import bench_models; "
            f"r = bench_models(steps={steps}, queries=1, only=['vision', 'gcmp'], threads=int(sys.argv[1])); "
            "g = {f'gcmp_{k}': v['train_samples_per_s'] for k, v in r['gcmp'].items() "
            "if isinstance(v, dict) and 'train_samples_per_s' in v}; "
            "print(json.dumps({'vision': r['vision']['train_samples_per_s'], **g}))")
    runs: dict[str, list[dict[str, float]]] = {}
    for _ in range(rounds):
        for policy, threads in settings:
            env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
            if policy != "default":
                env["OMP_WAIT_POLICY"] = policy
            else:
                env["PIPELINES_OMP_DEFAULT"] = "1"  # pipelines.models would otherwise pick PASSIVE
            load = os.getloadavg()[0]
            out = subprocess.run([sys.executable, "-c", code, str(threads)], env=env, capture_output=True,
                                 text=True, cwd=str(Path(__file__).resolve().parents[1]))
            if out.returncode:
                raise RuntimeError(f"bench omp ({policy}, {threads} threads) failed:\n{out.stderr[-2000:]}")
            row = json.loads(out.stdout.strip().splitlines()[-1])
            runs.setdefault(f"{policy}/{threads}", []).append({**row, "load_average_1min": round(load, 2)})
    models = [m for m in next(iter(runs.values()))[0] if m != "load_average_1min"]
    table = {k: {m: round(statistics.median(r[m] for r in v), 2) for m in models}
             | {"load_average_1min": [r["load_average_1min"] for r in v]} for k, v in runs.items()}
    best = {m: max(table, key=lambda k: table[k][m]) for m in models}
    return {"samples_per_s": table, "fastest": best, "rounds": rounds, "steps": steps}


_SENTENCE_PROBE = """
import json, sys, time
t0 = time.perf_counter()
from pipelines.planning.retrieval import embed, load_sentence_model
m = load_sentence_model("cpu", sys.argv[1])
t1 = time.perf_counter()
short, long = sys.argv[2], sys.argv[3]
embed(m, [short])
t2 = time.perf_counter()
def per_text(text, n):
    t = time.perf_counter()
    for k in range(n):
        embed(m, [text + " " * (k % 2)])  # no cache anywhere: the same sentence, re-encoded
    return 1000 * (time.perf_counter() - t) / n
out = {"import_and_load_s": round(t1 - t0, 3), "first_encode_s": round(t2 - t1, 3),
       "ms_per_instruction": round(per_text(short, 40), 2), "ms_per_document": round(per_text(long, 5), 2),
       "torch_imported": "torch" in sys.modules, "vector": embed(m, [short, long]).tolist()}
print(json.dumps(out))
"""


def bench_sentence() -> dict[str, Any]:
    """The sentence model per backend, each in a fresh process (import costs are what this measures)."""
    import subprocess

    import numpy as np

    short = "put the red swirl block into the yellow bowl, then restore it"
    long = " ".join(["rotate the green paisley letter G by 120 degrees and put it on the pallet"] * 30)
    res: dict[str, Any] = {}
    for backend in ("light", "sentence_transformers"):
        out = subprocess.run([sys.executable, "-c", _SENTENCE_PROBE, backend, short, long], capture_output=True,
                             text=True, cwd=str(ROOT))
        if out.returncode:
            raise RuntimeError(f"bench sentence ({backend}) failed:\n{out.stderr[-2000:]}")
        res[backend] = json.loads(out.stdout.strip().splitlines()[-1])
    a, b = (np.asarray(res[k].pop("vector"), np.float32) for k in ("light", "sentence_transformers"))
    return {"backends": res, "max_abs_difference": float(np.abs(a - b).max()),
            "cosine_min": float((a * b).sum(1).min())}


PERCEPTION_TASKS = ("visual_manipulation", "rotate", "rearrange", "scene_understanding", "novel_noun",
                    "follow_order", "same_shape", "manipulate_old_neighbor")


def bench_perception(episodes: int, tasks: list[str] | None = None, vision: str | None = None) -> dict[str, Any]:
    """Pixel perceptors against the simulator's objects on vima L1 (see the module docstring); ``vision``: the
    tower objects (``describe``) from this vision tower's folder instead of GCMP's own (a retrained tower
    measured before GCMP is trained on it; ``locate`` stays GCMP's)."""
    from collections import defaultdict

    import gymnasium as gym
    import numpy as np

    import pipelines.tasks  # noqa: F401  (registers the environments)
    from pipelines.perception import make_perceptor
    from pipelines.perception.ground_truth import parse_query
    from pipelines.perception.tower_objects import box_iou
    from pipelines.planning.api import ProgramAPI

    gt, gcmp, classical = (make_perceptor(n) for n in ("ground_truth", "gcmp", "classical"))
    decoder = make_perceptor("gcmp", verify="none")  # the GCMP decoder's answer, unchecked by the tower
    namer = gcmp
    if vision:  # another tower names the objects: a perceptor of its own whose model's tower is replaced
        from pipelines.models.vision import VisionEncoder

        namer = make_perceptor("gcmp")
        namer.model.vision = VisionEncoder.from_pretrained(vision).eval()
    tower = {"objects": 0, "found": 0, "named": 0, "spurious": 0, "images": 0}
    # per image kind (the table, a prompt image) and shape: objects, found, named (where the naming fails)
    by_shape: dict[str, dict[str, list[int]]] = {"table": defaultdict(lambda: [0, 0, 0]),
                                                 "prompt": defaultdict(lambda: [0, 0, 0])}
    hits = {"gcmp": [0, 0], "gcmp_decoder": [0, 0], "classical": [0, 0]}
    t0 = time.perf_counter()
    from pipelines.tasks.suite import load_suite

    vima = load_suite("vima")
    for task in tasks or PERCEPTION_TASKS:
        level = vima.levels_of(task)[0]   # L1, or the one level of an L4-only task (sweep_without_touching)
        for seed in range(100000, 100000 + episodes):
            env = gym.make(f"vima/{task}-v0", level=level)
            try:
                obs, info = env.reset(seed=seed)
                api = ProgramAPI(env, gt, obs, info)
                table = api.get_image()
                truth = [(o.name, o.box) for o in api.all_objects()]
                seen = [api._asset_seen(k) for k in info["prompt_assets"]]  # (kind, objects, asset)
                images = [(table, truth)] + [(a["rgb_top"], [(s.label, s.box) for s in objs]) for _, objs, a in seen]
                for n_img, (img, objs) in enumerate(images):
                    dets = namer.describe(img)
                    kind = by_shape["table" if n_img == 0 else "prompt"]
                    tower["images"] += 1
                    tower["objects"] += len(objs)
                    iou = box_iou(np.array([b for _, b in objs]).reshape(-1, 4),
                                  np.array([d.box for d in dets]).reshape(-1, 4))
                    for i, (name, _) in enumerate(objs):
                        shape = (parse_query(name).shapes or ("?",))[0]
                        kind[shape][0] += 1
                        if iou.shape[1] and iou[i].max() >= 0.5:
                            named = dets[int(iou[i].argmax())].label.lower() == name.lower()
                            tower["found"] += 1
                            tower["named"] += named
                            kind[shape][1] += 1
                            kind[shape][2] += named
                    tower["spurious"] += int((iou.max(0) < 0.5).sum()) if iou.shape[0] else len(dets)
                for name, b in truth:
                    for key, p in (("gcmp", gcmp), ("gcmp_decoder", decoder), ("classical", classical)):
                        d = p.locate(table, name)
                        hits[key][0] += bool(d) and box_iou(np.array([d[0].box]), np.array([b]))[0, 0] >= 0.5
                        hits[key][1] += 1
            finally:
                env.close()
    n = max(1, tower["objects"])
    return {"episodes_per_task": episodes, "tasks": list(tasks or PERCEPTION_TASKS), "vision": vision or "gcmp's own",
            "tower_objects": {**tower, "found_rate": round(tower["found"] / n, 4),
                              "named_rate": round(tower["named"] / n, 4),
                              "by_shape": {k: {sh: {"objects": o, "found": f, "named": m,
                                                    "named_rate": round(m / max(1, o), 4)}
                                               for sh, (o, f, m) in sorted(v.items())}
                                           for k, v in by_shape.items()}},
            "locate_by_name_hit_rate": {k: {"hits": int(h), "queries": q, "rate": round(h / max(1, q), 4)}
                                        for k, (h, q) in hits.items()},
            "seconds": round(time.perf_counter() - t0, 1)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pipelines.bench", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=["sim", "planning", "data", "models", "eval", "omp", "sentence",
                                           "perception", "codec", "rotation", "colours"])
    ap.add_argument("--episodes", type=int, default=20, help="oracle episodes per task (sim)")
    ap.add_argument("--tasks", default="", help="comma list of tasks (sim, perception; default all / eight)")
    ap.add_argument("--vision", default="", help="perception: name the objects with this vision tower folder")
    ap.add_argument("--suites", default="", help="comma list of suites (sim; default all)")
    ap.add_argument("--cores", default="", help="CPU ids to pin to, or 'all' (default: one core, 0; eval: all)")
    ap.add_argument("--agent", default="ramp", help="agent config (eval)")
    ap.add_argument("--settings", default="", help="comma list of raw | crf:pix_fmt (codec)")
    ap.add_argument("--demos", default="", help="comma list of demo lerobot/ folders (rotation, colours)")
    ap.add_argument("--out", default="", help="JSON path (default reports/bench/<what>.json)")
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error("--episodes must be >= 1")
    cores = _pin(args.cores or ("all" if args.what == "eval" else "0"))
    meta = {"machine": platform.machine(), "cpus_used": cores, "python": platform.python_version(),
            "date": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    if args.what == "sim":
        import mujoco

        result = {"benchmark": "sim", **meta, "mujoco": mujoco.__version__,
                  "gl": os.environ.get("MUJOCO_GL"),
                  **bench_sim(args.episodes, tasks=[t for t in args.tasks.split(",") if t] or None,
                              suites=[t for t in args.suites.split(",") if t] or None)}
    elif args.what == "eval":
        result = {"benchmark": "eval", **meta, **bench_eval(max(1, args.episodes // 5), args.agent)}
    elif args.what == "planning":
        result = {"benchmark": "planning", **meta, **bench_planning()}
    elif args.what == "perception":
        result = {"benchmark": "perception", **meta,
                  **bench_perception(args.episodes, tasks=[t for t in args.tasks.split(",") if t] or None,
                                     vision=args.vision or None)}
    elif args.what == "codec":
        sel = tuple(x for x in args.settings.split(",") if x)
        result = {"benchmark": "codec", **meta, **(bench_codec(args.episodes * 15, sel) if sel
                                                   else bench_codec(args.episodes * 15))}
    elif args.what == "rotation":
        roots = tuple(x for x in args.demos.split(",") if x)
        result = {"benchmark": "rotation", **meta, **(bench_rotation(roots) if roots else bench_rotation())}
    elif args.what == "colours":
        roots = tuple(x for x in args.demos.split(",") if x)
        result = {"benchmark": "colours", **meta, **(bench_colours(roots) if roots else bench_colours())}
    elif args.what == "sentence":
        result = {"benchmark": "sentence", **meta, **bench_sentence()}
    elif args.what == "omp":
        result = {"benchmark": "omp", **meta, **bench_omp(rounds=max(2, args.episodes // 10))}
    elif args.what == "models":
        from pipelines.models.bench import bench_models
        from pipelines.models.bench_multireact import bench_captioner_reward

        threads = max(1, len(cores)) if args.cores != "all" else 2
        result = {"benchmark": "models", **meta, **bench_models(threads=threads),
                  **{k: v for k, v in bench_captioner_reward(threads=threads).items() if k != "threads"}}
    else:
        from pipelines.datasets.demos import bench_demos

        result = {"benchmark": "data", **meta, "refexp": bench_refexp(200),
                  "demos": bench_demos(max(10, args.episodes))}
    path = _write(args.what, result, args.out or None)
    print(json.dumps(result, indent=1))
    print(f"wrote {path}", file=sys.stderr)
    return 0



def bench_refexp(n: int = 200, seed_start: int = 90000) -> dict[str, Any]:
    """Throughput of the two data stages on ``n`` fresh L1 scenes, in a temporary folder.

    Returns scenes/s of the ``scenes`` stage (sampling, World build, settle, two cameras RGB +
    segmentation, PNG encoding, parquet), triplets/s of the ``refexp`` stage (reading the scenes,
    verifying every candidate, writing parquet + arrow + card), the end-to-end triplets/s, and
    bytes per triplet. ``pipelines.bench data`` calls it; seeds ``seed_start..`` stay below 100000.
    """
    import tempfile

    from pipelines import refexp, scenes
    from pipelines.config import compose

    if n < 1 or seed_start + n > 100000:
        raise ValueError(f"bench_refexp: need n >= 1 and seed_start + n <= 100000, got {n}, {seed_start}")
    with tempfile.TemporaryDirectory() as tmp:
        cfg = compose([f"scenes.out_dir={tmp}/scenes", f"scenes.metrics={tmp}/scenes.json",
                       f"refexp.scenes_dir={tmp}/scenes", f"refexp.out_dir={tmp}/refexp",
                       f"refexp.metrics={tmp}/refexp.json"])
        cfg.scenes.parts = {"bench": {"split": "train", "level": "L1", "scenes": int(n),
                                      "seed_start": int(seed_start)}}
        t = time.perf_counter()
        sm = scenes.run(cfg)
        t_scenes = time.perf_counter() - t
        t = time.perf_counter()
        rm = refexp.run(cfg)
        t_refexp = time.perf_counter() - t
    trip = rm["triplets"]
    return {"scenes": n, "triplets": trip,
            "scenes_per_s": round(n / t_scenes, 2),
            "triplets_per_s": round(trip / t_refexp, 1),
            "end_to_end_triplets_per_s": round(trip / (t_scenes + t_refexp), 1),
            "triplets_per_scene": round(trip / n, 2),
            "bytes_per_triplet_parquet": round(rm["bytes"]["parquet"] / max(1, trip), 1),
            "bytes_per_triplet_arrow": round(rm["bytes"]["arrow"] / max(1, trip), 1),
            "bytes_per_scene": round(sm["bytes"] / n, 1),
            "ambiguous_fraction": rm["ambiguous_fraction"]}


if __name__ == "__main__":
    raise SystemExit(main())
