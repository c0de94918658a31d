"""Stage `train_captioner`: MultiReAct's video captioner (GIT + temporal embedding + LoRA), trained and evaluated.

Reads the demos stage's LeRobot dataset (``captioner.demos_dir``) and the ravens suite's
(``captioner.ravens_dir``, stage demos_ravens): the top camera's video of every episode, decoded
once, its key frames (:func:`pipelines.models.captioner.keyframe_indices`, found from the pixels as
at inference) and its sub-instructions (``meta/subgoals.jsonl``). The last
``captioner.test_per_task`` episodes of every task (by seed) of each suite are held out; training
uses the others of both suites, whole and (``captioner.clips``) cut into every contiguous run of
sub-goals. With object slots (``captioner.model.slots``) the training captions of the
``captioner.copy_suites`` have their objects' names replaced by pointer words and slot indices
(:func:`pipelines.models.demo_clips.slot_caption_targets`).

Training (:class:`pipelines.models.training.Trainer`): phase ``base`` trains the small GIT (the
frozen pretrained tower's features computed once per frame), phase ``lora`` then trains LoRA on
the text decoder's attention plus the image side (projector, visual projection, temporal
embeddings); the ``paper`` profile skips ``base`` (``captioner.train.max_steps: 0``) and adapts a
published GIT checkpoint with LoRA only.

Evaluation (greedy decoding): held-out episodes of the training tasks (``test_id``) and, when
``captioner.heldout_dir`` holds demos recorded at other levels (the ``demos_heldout`` stage: L2
swapped texture pools, L3 held-out shapes and textures), one set per level (``test_L2`` ...), and
the held-out ravens episodes (``test_ravens``; ``per_suite`` sums both suites up): exact match of
the whole list, per-sub-instruction accuracy, count accuracy, token F1, BLEU-4, per task; plus
samples. With slots also ``slot_naming`` (how often the tower's tags name each sub-goal's moved
object and base right, in the slot that shows them: the tower's share of the error) and
``oracle_names`` (the same captions with the labels' names in the slots: the decoder's share).
``test_ravens_constrained``: the ravens set again, its names constrained to the suite's colours
(``captioner.ravens_suite``) as the MultiReAct agents caption, which reads the plain colours from the
pixels (``captioner.model.palette``, :func:`pipelines.models.demo_clips.slot_colours`).
Outputs: ``captioner.out_dir`` (models/captioner/: config.json, tokenizer/, model.safetensors,
adapter/, metrics.json), the learning curve (``captioner.curve`` .csv/.json,
``captioner.figure``), the headline figures for DVC (``captioner.metrics``); checkpoints in
``captioner.checkpoint_dir`` (a killed run resumes).

Commands:
    python -m pipelines.train_captioner
    python -m pipelines.train_captioner captioner.train.max_steps=20 captioner.lora.train.max_steps=10
    python -m pipelines.train_captioner --params params.yaml
    accelerate launch --num_processes 2 --cpu -m pipelines.train_captioner captioner.train.threads=1 \
        captioner.lora.train.threads=1

Example:
    >>> from pipelines.config import compose
    >>> cfg = with_group(compose(), "captioner")
    >>> model_config(cfg).frames, cfg.captioner.out_dir
    (8, 'models/captioner')
"""

from __future__ import annotations

import logging
import time
from collections import defaultdict
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf

from pipelines.config import ROOT, repo_path, stage_main, with_group

log = logging.getLogger("pipelines.train_captioner")


_abs = repo_path  # one definition: pipelines.config.repo_path


def copy_parts(spec: Any) -> dict[str, tuple[str, ...]]:
    """``captioner.copy_suites`` as {suite: name parts copied from the tags}: a list of suites copies texture
    and shape names; a mapping names the parts per suite (``{vima: [texture, shape], ravens: [texture]}``).

    >>> copy_parts(["vima"]), copy_parts({"ravens": ["texture"]})
    ({'vima': ('texture', 'shape')}, {'ravens': ('texture',)})
    """
    if not spec:
        return {}
    if isinstance(spec, str):
        raise ValueError(f"captioner.copy_suites must be a list of suites or a mapping suite -> parts, got {spec!r}")
    if not hasattr(spec, "items"):
        return {str(s): ("texture", "shape") for s in spec}
    out = {}
    for suite, parts in spec.items():
        bad = [x for x in (parts or []) if x not in ("texture", "shape")]
        if bad or not parts:
            raise ValueError(f"captioner.copy_suites.{suite}: parts must be a non-empty list of texture / shape, "
                             f"got {parts!r}")
        out[str(suite)] = tuple(str(x) for x in parts)
    return out


def table_regions(world_cfg, camera: str = "top") -> tuple[list[str], list[float]]:
    """The 3 x 3 table regions the sub-instructions name (:func:`pipelines.datasets.subgoals.region_name`, asked
    at each region's centre), row-major from the top left, and where the table's row and column thirds fall in
    ``camera``'s image, as fractions of its height and width: (row 1/3, row 2/3, col 1/3, col 2/3), from the
    camera model of ``world_cfg``.

    >>> from pipelines.sim.world import WorldConfig
    >>> names, bounds = table_regions(WorldConfig())
    >>> names[:4], [round(v, 3) for v in bounds]
    (['top left', 'top', 'top right', 'left'], [0.361, 0.639, 0.361, 0.639])
    """
    from pipelines.datasets.subgoals import region_name
    from pipelines.sim.world import World

    if camera != "top":
        raise ValueError(f"captioner.model.region_bounds: auto needs the top camera (its image rows and columns run "
                         f"along the table's), got captioner.camera={camera!r}; give the bounds or null")
    (x0, x1), (y0, y1) = world_cfg.workspace_x, world_cfg.workspace_y
    w = World([], world_cfg)
    try:
        cam = w.camera(camera)
        names = [region_name(w, (x1 - (r + 0.5) * (x1 - x0) / 3, y1 - (c + 0.5) * (y1 - y0) / 3))
                 for r in range(3) for c in range(3)]
    finally:
        w.close()
    xc, yc = (x0 + x1) / 2, (y0 + y1) / 2
    xs = [x1, x1 - (x1 - x0) / 3, x1 - 2 * (x1 - x0) / 3, x0]     # top edge, the two row bounds, bottom edge
    ys = [y1, y1 - (y1 - y0) / 3, y1 - 2 * (y1 - y0) / 3, y0]     # left edge, the two column bounds, right edge
    v = cam.table_to_pixel(np.array([[x, yc] for x in xs]))[:, 1] / cam.height
    u = cam.table_to_pixel(np.array([[xc, y] for y in ys]))[:, 0] / cam.width
    if not (np.all(np.diff(v) > 0) and np.all(np.diff(u) > 0)):
        raise ValueError(f"captioner.model.region_bounds: the {camera} camera does not show the table's top rows at "
                         f"the image's top and its left columns at the left (rows {v.round(3).tolist()}, columns "
                         f"{u.round(3).tolist()}); give the bounds or null")
    return names, [float(v[1]), float(v[2]), float(u[1]), float(u[2])]


def resolve_palette(spec: Any) -> dict[str, list[int]]:
    """``captioner.model.palette``: ``plain`` (the sim's plain textures, display name -> the RGB the renderer paints
    them in flat), null / {} (off) or a mapping name -> RGB.

    >>> resolve_palette("plain")["red"], resolve_palette(None), resolve_palette({"teal": [0, 128, 128]})
    ([220, 40, 40], {}, {'teal': [0, 128, 128]})
    """
    from pipelines.sim.textures import TEXTURES

    if spec is None or spec == {} or spec == "":
        return {}
    if spec == "plain":
        return {t.display: [int(c) for c in t.colours[0]] for t in TEXTURES.values() if t.family == "plain"}
    if isinstance(spec, Mapping):
        return {str(k): list(v) for k, v in spec.items()}
    raise ValueError(f"captioner.model.palette must be plain, null or a mapping name -> [r, g, b], got {spec!r}")


def model_config(cfg: DictConfig, episodes: Sequence = ()):
    """The :class:`~pipelines.models.captioner.CaptionerConfig` of ``cfg.captioner.model``; with the
    training ``episodes``, object tags (``captioner.tag_heads``) named from the tower's classes; with
    ``region_bounds`` (auto or given) the table regions' names and (auto) their bounds in the top image from
    the sim's camera (:func:`table_regions`)."""
    from pipelines.config import world_config
    from pipelines.models.captioner import CaptionerConfig
    from pipelines.models.demo_clips import object_tags

    d = OmegaConf.to_container(cfg.captioner.model, resolve=True)
    rb = d.get("region_bounds")
    if rb is None or rb == []:
        d["region_bounds"], d["region_words"] = [], []
    elif isinstance(rb, str) and rb != "auto":
        raise ValueError(f"captioner.model.region_bounds must be auto, null or 4 image fractions, got {rb!r}")
    else:
        names, bounds = table_regions(world_config(cfg), str(cfg.captioner.camera) if rb == "auto" else "top")
        d["region_words"], d["region_bounds"] = names, (bounds if rb == "auto" else rb)
    d["palette"] = resolve_palette(d.get("palette"))
    if episodes and d.get("git_source", "config") == "config" and d.get("vision_source") not in ("scratch", "git"):
        d["tags"] = object_tags(_abs(d["vision_source"]), list(cfg.captioner.get("tag_heads") or []), episodes)
    try:
        return CaptionerConfig(**d)
    except TypeError as exc:
        valid = sorted(CaptionerConfig.__dataclass_fields__)
        raise ValueError(f"captioner.model: {exc} (valid keys: {valid})") from exc


class FrameStore:
    """GIT inputs of single frames, computed once (:class:`~pipelines.models.demo_clips.FrameCache`): the
    frozen tower's feature maps, or the frames themselves when the image encoder is not ours."""

    def __init__(self, model, episodes_by_set: dict[str, list], batch_size: int = 32):
        from pipelines.models.demo_clips import FrameCache

        self.model = model
        prepare = model.frame_encoder.features if model.caches_features else (lambda x: x)
        self.cache = FrameCache(episodes_by_set, prepare, batch_size, half=model.caches_features)

    def video(self, name: str, episode: int, frames: Sequence[int]):
        """One GIT input (K, ...) for the given frames."""
        x = self.cache.stack(name, episode, frames)[None]
        return (self.model.video_inputs(x) if self.model.caches_features else self.model.pixel_values(x))[0]


def decode_set(model, store: FrameStore, name: str, episodes: list, batch_size: int, names: dict | None = None
               ) -> list:
    """Greedy outputs of every episode of one evaluation set: sub-instruction lists, or with a slot
    model :class:`~pipelines.models.captioner.SlotCaption` objects (render with ``.text()``; the rotations'
    angles read from the episodes' key frames, ``.text(angles=False)`` keeps the decoder's); ``names``: the names
    allowed (:func:`~pipelines.models.captioner.name_masks`; plain colours read from the pixels, see
    :meth:`~pipelines.models.captioner.Captioner.decode_slots`)."""
    import torch

    from pipelines.models.captioner import parse_caption, select_frames

    c = model.config
    frames = [select_frames(ep.keyframes, c.frames, pad=c.pad_frames) for ep in episodes]
    out: list = [None] * len(episodes)
    by_len: dict[int, list[int]] = defaultdict(list)  # one batch holds videos of one length
    for i, f in enumerate(frames):
        by_len[len(f)].append(i)
    for ix in by_len.values():
        for s in range(0, len(ix), batch_size):
            part = ix[s:s + batch_size]
            pv = torch.stack([store.video(name, i, frames[i]) for i in part])
            raw = [[episodes[i].frames[f] for f in frames[i]] for i in part]   # the rotations' angles read from them
            got = (model.decode_slots(pv, names=names, frames=raw) if c.slots
                   else [parse_caption(t) for t in model.generate(pv, names=names)])
            for i, t in zip(part, got, strict=True):
                out[i] = t
    return out


def slot_naming(model, outputs: list, episodes: list, known: dict) -> dict[str, Any]:
    """How often the tower names each sub-goal's objects right in the slot that shows them (texture,
    shape, both; moved object and base apart), with ``place_words`` where the moved object went
    (``moved_place``) and with ``region_words`` the table region it is in (``moved_region``): the bound the
    tags, the places and the regions put on the captions."""
    from pipelines.models.captioner import select_frames
    from pipelines.models.demo_clips import place_word, region_phrase, subgoal_names, subgoal_transitions

    c = model.config
    hits: dict[str, list[float]] = defaultdict(list)
    for out, ep in zip(outputs, episodes, strict=True):
        frames = select_frames(ep.keyframes, c.frames, pad=c.pad_frames)
        ts = subgoal_transitions(frames, [int(s["end"]) - 1 for s in ep.sub_instructions])
        for sub, t in zip(ep.sub_instructions, ts, strict=True):
            for r, nm in enumerate(subgoal_names(ep, sub, known)):
                if nm is None or 2 * t + r >= len(out.names):
                    continue
                got = out.names[2 * t + r]
                role = ("moved", "base")[r]
                for part, k in (("texture", 0), ("shape", 1)):
                    if nm[k]:
                        hits[f"{role}_{part}"].append(float(got[k] == nm[k]))
                if nm[0] and nm[1]:
                    hits[f"{role}_both"].append(float(tuple(got[:2]) == tuple(nm)))
            found = place_word(sub["text"], model.places, c.place_nouns) if model.places else None
            if found is not None and 2 * t < len(out.names):   # the place the moved object went (left / middle ...)
                hits["moved_place"].append(float(out.names[2 * t][2] == found[1]))
            region = region_phrase(sub["text"], model.regions) if model.regions else None
            if region is not None and 2 * t < len(out.names):  # the table region it is in (top left / centre ...)
                hits["moved_region"].append(float(out.names[2 * t][3] == region[2]))
    return {k: {"accuracy": round(float(np.mean(v)), 4), "n": len(v)} for k, v in sorted(hits.items())}


def place_accuracy(preds: list[list[str]], refs: list[list[str]], places: list[str], nouns: list[str]
                   ) -> dict[str, Any] | None:
    """Of the reference sub-instructions that name a place ("to the left peg": :func:`place_word`), the share
    whose predicted sentence at the same position names the same place (None when no reference names one).

    >>> place_accuracy([["move it to the left peg", "move it to the left peg"]],
    ...                [["move it to the left peg", "move it to the right peg", "rotate it"]],
    ...                ["left", "right"], ["peg"])
    {'accuracy': 0.5, 'n': 2}
    """
    from pipelines.models.demo_clips import place_word

    hits = []
    for pred, ref in zip(preds, refs, strict=True):
        for i, r in enumerate(ref):
            want = place_word(r, places, nouns)
            if want is not None:
                got = place_word(pred[i], places, nouns) if i < len(pred) else None
                hits.append(float(got is not None and got[1] == want[1]))
    return {"accuracy": round(float(np.mean(hits)), 4), "n": len(hits)} if hits else None


def evaluate_set(model, store: FrameStore, name: str, episodes: list, batch_size: int,
                 samples: int = 0, known: dict | None = None, names: dict | None = None) -> dict[str, Any]:
    """Caption metrics of one set, overall and per task (+ a few samples). With a slot model and the
    tower's names of the sidecar classes (``known``), also the captions with the names taken from the
    labels instead of the tower's tags (``oracle_names``: what the decoder gets right when the tags are
    perfect) and how often the tags name the right objects (``slot_naming``); ``names``: see :func:`decode_set`."""
    from pipelines.models.captioner import caption_metrics, parse_caption, select_frames
    from pipelines.models.demo_clips import oracle_slot_names

    outputs = decode_set(model, store, name, episodes, batch_size, names)
    refs = [ep.texts for ep in episodes]
    extra: dict[str, Any] = {}
    if model.config.slots:
        preds = [parse_caption(o.text()) for o in outputs]
        if known is not None:
            c = model.config
            oracle = [parse_caption(o.text(oracle_slot_names(ep, select_frames(ep.keyframes, c.frames,
                                                                                pad=c.pad_frames), known,
                                                             model.places, c.place_nouns, model.regions)))
                      for o, ep in zip(outputs, episodes, strict=True)]
            m = caption_metrics(oracle, refs)
            extra["oracle_names"] = {k: round(m[k], 4) for k in ("sub_instruction_accuracy", "object_accuracy",
                                                                 "exact_match")}
            extra["slot_naming"] = slot_naming(model, outputs, episodes, known)
        # the same captions with the angles the decoder wrote (what the pixel rotation fill adds, measured)
        m = caption_metrics([parse_caption(o.text(angles=False)) for o in outputs], refs)
        extra["decoder_angles"] = {k: round(m[k], 4) for k in ("sub_instruction_accuracy", "exact_match")}
    else:
        preds = outputs
    res: dict[str, Any] = {k: (round(v, 4) if isinstance(v, float) else v)
                           for k, v in caption_metrics(preds, refs).items()}
    places = getattr(model, "places", [])
    acc = place_accuracy(preds, refs, places, list(model.config.place_nouns)) if places else None
    if acc is not None:   # the place words right (towers of hanoi's pegs), whatever the rest of the sentence says
        extra["place_accuracy"] = acc
    res.update(extra)
    by_task: dict[str, list[int]] = defaultdict(list)
    for i, ep in enumerate(episodes):
        by_task[ep.task].append(i)
    res["per_task"] = {t: {k: (round(v, 4) if isinstance(v, float) else v) for k, v in
                           caption_metrics([preds[i] for i in ix], [refs[i] for i in ix]).items()}
                       for t, ix in sorted(by_task.items())}
    for t, ix in sorted(by_task.items()) if places else ():
        acc = place_accuracy([preds[i] for i in ix], [refs[i] for i in ix], places, list(model.config.place_nouns))
        if acc is not None:
            res["per_task"][t]["place_accuracy"] = acc
    if samples:
        res["samples"] = [{"task": episodes[i].task, "seed": episodes[i].seed, "reference": refs[i],
                           "predicted": preds[i]} for i in range(min(samples, len(episodes)))]
    return res


def keyframe_stats(episodes: list) -> dict[str, float]:
    """How often the key frames found from the pixels match the episode's sub-goal boundaries."""
    n = len(episodes)
    if not n:
        return {}
    count = sum(len(ep.keyframes) >= len(ep.sub_instructions) + 1 for ep in episodes)
    return {"episodes": n, "mean_keyframes": round(float(np.mean([len(ep.keyframes) for ep in episodes])), 3),
            "at_least_one_per_subgoal": round(count / n, 4)}


def run(cfg: DictConfig) -> dict[str, Any]:
    """Train and evaluate the captioner; returns (and writes) its metrics."""
    import torch

    from pipelines.datasets.scenes import staged_output, write_json
    from pipelines.models.captioner import (
        PLACE_POINTER,
        POINTER_WORDS,
        REGION_POINTER,
        SLOT_MODULES,
        Captioner,
        Renamer,
        apply_lora,
        build_word_tokenizer,
        format_caption,
        select_frames,
        trainable_names,
    )
    from pipelines.models.demo_clips import (
        BucketSampler,
        caption_examples,
        code_hash,
        dataset_hash,
        load_demo_episodes,
        renamable_classes,
        sidecar_hash,
        slot_caption_targets,
        split_by_task,
        tower_hash,
        tower_names,
    )
    from pipelines.models.training import EpochSampler, Phase, TrainConfig, train_phases, trainable_summary

    cfg = with_group(cfg, "captioner")
    cc = cfg.captioner
    mcfg = model_config(cfg)
    tc = TrainConfig.from_dict(OmegaConf.to_container(cc.train, resolve=True)) if cc.train.max_steps else None
    lc = OmegaConf.to_container(cc.lora, resolve=True)
    ltc = TrainConfig.from_dict(lc["train"]) if lc["enabled"] else None
    if tc is None and ltc is None:
        raise ValueError("captioner: nothing to train (train.max_steps is 0 and lora.enabled is false)")
    threads = (tc or ltc).threads
    if threads:
        torch.set_num_threads(int(threads))

    # -- data
    t0 = time.perf_counter()
    demos = _abs(cc.demos_dir)
    episodes = load_demo_episodes(demos, cc.camera, mcfg.keyframes, cc.repo_id, keep="keyframes")
    train_eps, test_eps = split_by_task(episodes, int(cc.test_per_task))
    ravens = _abs(cc.ravens_dir) if cc.get("ravens_dir") else None
    ravens_test: list = []
    suites = ["vima"] * len(train_eps)   # suite of every training episode
    if ravens is not None and (ravens / "meta" / "info.json").exists():  # the ravens suite: trained on too
        r_train, ravens_test = split_by_task(load_demo_episodes(ravens, cc.camera, mcfg.keyframes,
                                                                cc.ravens_repo_id, keep="keyframes"),
                                             int(cc.test_per_task))
        suites += ["ravens"] * len(r_train)
        train_eps = train_eps + r_train
    elif ravens is not None:
        log.warning("captioner: %s does not exist: no ravens training or evaluation (run demos_ravens)", ravens)
    mcfg = model_config(cfg, train_eps)  # object tags named from the training episodes
    sets: dict[str, list] = {"train": train_eps, "test_id": test_eps}
    held = _abs(cc.heldout_dir) if cc.get("heldout_dir") else None
    if held is not None and (held / "meta" / "info.json").exists():
        for ep in load_demo_episodes(held, cc.camera, mcfg.keyframes, cc.repo_id, keep="keyframes"):
            sets.setdefault(f"test_{ep.level}", []).append(ep)
    elif held is not None:
        log.warning("captioner: %s does not exist: no held-out-object evaluation (run the demos_heldout stage)", held)
    if ravens_test:
        sets["test_ravens"] = ravens_test
    log.info("captioner: %s episodes loaded in %.1f s", {k: len(v) for k, v in sets.items()}, time.perf_counter() - t0)

    # -- model
    examples = caption_examples(train_eps, clips=bool(cc.clips))
    k = mcfg.frames
    example_frames = [select_frames(ex.frames, k, pad=mcfg.pad_frames) for ex in examples]
    known = tower_names(_abs(mcfg.vision_source), mcfg.tags) if mcfg.slots else None
    # training captions: with slots the objects' names become pointer words ([TEX] [SHP]) + their slots, in
    # the suites whose objects the tower was pretrained on (copy_suites); elsewhere the decoder names them
    copy = copy_parts(cc.get("copy_suites"))
    known_in = {suite: {h: (known[h] if h in parts else {}) for h in known} for suite, parts in copy.items()} \
        if known is not None else {}
    targets = [slot_caption_targets(train_eps[ex.episode], ex.subgoals, f, known_in[suites[ex.episode]],
                                    mcfg.place_words if mcfg.slots else [], mcfg.place_nouns,
                                    mcfg.region_words if mcfg.slots else [])
               if mcfg.slots and suites[ex.episode] in copy else (list(ex.texts), [])
               for ex, f in zip(examples, example_frames, strict=True)]
    if mcfg.tokenizer == "words":
        tags = [t for names in mcfg.tags.values() for t in names]  # tag words must be in the vocabulary
        tok = build_word_tokenizer([format_caption(ep.texts) for ep in train_eps] + tags
                                   + [format_caption(t) for t, _ in targets] + list(POINTER_WORDS)
                                   + ([PLACE_POINTER] if mcfg.slots and mcfg.place_words else [])
                                   + ([REGION_POINTER] if mcfg.slots and mcfg.region_words else []))
    else:
        from transformers import AutoTokenizer

        tok = AutoTokenizer.from_pretrained(mcfg.tokenizer)
    torch.manual_seed(int(cfg.seed))
    model = Captioner(mcfg, tok, root=ROOT)
    store = FrameStore(model, sets, int(cc.eval_batch_size))
    log.info("captioner: %d training examples (%d episodes), vocabulary %d, %d image tokens", len(examples),
             len(train_eps), len(tok), model.image_tokens)
    eval_n = cc.get("eval_episodes")
    eval_eps = test_eps[: int(eval_n)] if eval_n else test_eps

    rename_p = float(cc.get("rename_objects", 0.0))
    renamers = {h: Renamer(mcfg.tags[h], renamable_classes(_abs(mcfg.vision_source), h, train_eps))
                for h in mcfg.tags} if rename_p > 0 else {}

    def sampler(config: TrainConfig):
        if mcfg.pad_frames:  # every video has `frames` frames
            return EpochSampler(len(examples), config.batch_size, config.seed)
        return BucketSampler(tuple(len(f) for f in example_frames), config.batch_size, config.seed)

    def make_batch_fn(config: TrainConfig):
        def batch_fn(step: int, rank: int, world: int):
            idx = sampler(config).indices(step, rank, world)
            pv = torch.stack([store.video("train", examples[i].episode, example_frames[i]) for i in idx])
            texts = [format_caption(targets[i][0]) for i in idx]
            batch: dict[str, Any] = {}
            rng = np.random.default_rng([config.seed, step, rank, 13])
            if renamers and rng.random() < rename_p:  # counterfactual object names (captions and tags alike)
                batch["renaming"] = {}
                for head, r in renamers.items():
                    perm = r.permutation(rng)
                    texts = [r.apply(t, perm)[0] for t in texts]
                    batch["renaming"][head] = r.apply("", perm)[1]
            enc = model.encode_texts(texts)
            if mcfg.slots:  # the slot of every pointer word, in order (renaming keeps the pointer words)
                plabels = torch.full_like(enc["input_ids"], -100)
                is_ptr = torch.isin(enc["input_ids"], torch.tensor(model.pointer_ids))
                for row, i in enumerate(idx):
                    pos = is_ptr[row].nonzero()[:, 0]
                    if len(pos) != len(targets[i][1]):
                        raise ValueError(f"captioner: {len(pos)} pointer words for {len(targets[i][1])} slots")
                    plabels[row, pos] = torch.tensor(targets[i][1], dtype=torch.long)
                batch["pointer_labels"] = plabels
            return {**batch, "pixel_values": pv, **enc}
        return batch_fn

    def eval_fn(m, step):
        if not eval_eps:
            return {}
        res = evaluate_set(m, store, "test_id", eval_eps, int(cc.eval_batch_size))
        return {"test_id_sub_instruction_accuracy": res["sub_instruction_accuracy"],
                "test_id_exact_match": res["exact_match"], "test_id_token_f1": res["token_f1"]}

    def loss_fn(m, batch):
        return m.loss(batch)

    base_fp = {"model": mcfg.to_dict(), "seed": int(cfg.seed), "rename": rename_p,
               "data": sidecar_hash(demos) + (sidecar_hash(ravens) if ravens_test else ""),
               "dataset": dataset_hash(demos) + (dataset_hash(ravens) if ravens_test else ""),  # the frames' bytes
               "code": code_hash(*code_modules()), "tower": tower_hash(mcfg.vision_source), "clips": bool(cc.clips),
               "copy": {k: list(v) for k, v in copy.items()},
               "test_per_task": int(cc.test_per_task)}
    train_modules = tuple(t for t in lc["train_modules"] if (mcfg.slots or t not in SLOT_MODULES)
                          and (mcfg.align_sentences or t != "sentence_align"))
    plan = [Phase("base", tc, make_batch_fn(tc))] if tc is not None else []
    if ltc is not None:
        plan.append(Phase("lora", ltc, make_batch_fn(ltc), fingerprint={"lora": {k2: v for k2, v in lc.items()
                                                                                  if k2 != "train"}},
                          prepare=lambda m: apply_lora(m, int(lc["r"]), int(lc["alpha"]), float(lc["dropout"]),
                                                       tuple(lc["target_modules"]), train_modules)))
    trained = train_phases("captioner", model, plan, loss_fn, checkpoint_dir=_abs(cc.checkpoint_dir),
                           fingerprint_base=base_fp, eval_fn=eval_fn)
    model, curve, phases = trained.model, trained.curve, trained.phases
    if "lora" in phases:
        phases["lora"]["trainable_names_sample"] = trainable_names(model)[:6]
    if not trained.is_main:
        return {}

    # -- evaluation
    model.eval()
    metrics: dict[str, Any] = {
        "profile": cfg.get("profile", "default"),
        "train": {"phases": phases, "minutes": trained.minutes,
                  "episodes": len(train_eps), "examples": len(examples), "vocabulary": len(tok),
                  "image_tokens": model.image_tokens, **trainable_summary(model)},
        "keyframes": {name: keyframe_stats(eps) for name, eps in sets.items()},
    }
    t1 = time.perf_counter()
    n_samples = int(cc.get("samples", 5))
    for name, eps in sets.items():
        if name == "train" or not eps:
            continue
        metrics[name] = evaluate_set(model, store, name, eps, int(cc.eval_batch_size), n_samples, known)
    if sets.get("test_ravens") and cc.get("ravens_suite"):
        # the MultiReAct tool's `names: constrained`: colours among the suite's; plain colours are then read from
        # the pixels when the model has a palette (Captioner.pixel_palette)
        from pipelines.models.captioner import suite_texture_names
        from pipelines.tasks.suite import suite_from_config

        path = _abs(cc.ravens_suite)
        names = {"texture": suite_texture_names(suite_from_config(OmegaConf.load(path), str(path)))}
        metrics["test_ravens_constrained"] = {
            "names": names, **evaluate_set(model, store, "test_ravens", sets["test_ravens"], int(cc.eval_batch_size),
                                           n_samples, known, names=names)}
    metrics["eval_seconds"] = round(time.perf_counter() - t1, 1)
    metrics["per_suite"] = {suite: {"set": key, "sub_instruction_accuracy": metrics[key]["sub_instruction_accuracy"],
                                    "object_accuracy": metrics[key]["object_accuracy"],
                                    "episodes": metrics[key]["episodes"]}
                            for suite, key in (("vima", "test_id"), ("ravens", "test_ravens"))
                            if metrics.get(key, {}).get("episodes")}
    if "test_id" in metrics and metrics["test_id"]["episodes"]:
        for key in ("sub_instruction_accuracy", "exact_match", "token_f1", "bleu4"):
            metrics[f"test_id_{key}"] = metrics["test_id"][key]
        metrics["target_sub_instruction_accuracy"] = float(cc.target_sub_instruction_accuracy)
        target = float(cc.target_sub_instruction_accuracy)
        metrics["target_reached"] = bool(metrics["test_id_sub_instruction_accuracy"] >= target)
    with staged_output(_abs(cc.out_dir)) as tmp:
        model.save_pretrained(tmp)
        write_json(tmp / "metrics.json", metrics)
        (tmp / "README.md").write_text(readme(cc, metrics))
    curve.save(_abs(str(cc.curve) + ".csv"), _abs(str(cc.curve) + ".json"))
    curve.save_split(_abs(str(cc.curve)))  # <curve>_train.csv / <curve>_eval.csv for dvc plots
    curve.plot(_abs(cc.figure), "video captioner (GIT + temporal embedding; base then LoRA): loss and held-out "
               "per-sub-instruction accuracy", metrics=["test_id_sub_instruction_accuracy", "test_id_exact_match",
                                                       "test_id_token_f1"])
    log.info("captioner: held-out per-sub-instruction accuracy %s, exact match %s",
             metrics.get("test_id_sub_instruction_accuracy"), metrics.get("test_id_exact_match"))
    return metrics


def readme(cc: DictConfig, metrics: dict[str, Any]) -> str:
    """The README of the model folder: what it is, how to load it, its headline figures."""
    rows = "\n".join(f"| {k} | {v['episodes']} | {v['sub_instruction_accuracy']:.3f} | {v['exact_match']:.3f} | "
                     f"{v['object_accuracy']:.3f} | {v['token_f1']:.3f} | {v['bleu4']:.3f} |"
                     for k, v in metrics.items() if k.startswith("test_") and isinstance(v, dict))
    return f"""# {cc.out_dir}: MultiReAct video captioner (GIT + temporal embedding, LoRA)

Written by `python -m pipelines.train_captioner` (stage `train_captioner`), profile `{metrics['profile']}`,
from `{cc.demos_dir}`: {metrics['train']['episodes']} training episodes ({metrics['train']['examples']} examples with
clips), {metrics['train']['minutes']} training minutes. Files: `config.json`, `tokenizer/`, `model.safetensors` (every
non-LoRA weight, the frozen tower's included), `adapter/` (the LoRA weights, peft `save_pretrained`),
`metrics.json` (all figures, per task, samples).

```python
from pipelines.models.captioner import Captioner, video_captioning
subs = video_captioning(frames, model="{cc.out_dir}")   # frames: (T, H, W, 3) uint8 top-camera video
```

| set | episodes | per-sub-instruction acc. | exact match | moved-object acc. | token F1 | BLEU-4 |
|---|---|---|---|---|---|---|
{rows}

Target (issue 5): per-sub-instruction accuracy >= {cc.target_sub_instruction_accuracy} on `test_id`
(reached: {metrics.get('target_reached')}). See reports/figures/ for the learning curve.
"""


def code_modules() -> list:
    """The modules whose source decides what this stage trains (in its checkpoint fingerprints)."""
    import pipelines.models.captioner as model_mod
    import pipelines.models.demo_clips as demo_clips_mod
    import pipelines.models.training as training_mod
    import pipelines.models.vision as vision_mod

    return [model_mod, demo_clips_mod, training_mod, vision_mod]


def headline(cfg: DictConfig, metrics: dict):
    """``captioner.sub_acc`` (per-sub-instruction accuracy) and ``captioner.exact_match`` (whole captions) on
    held-out demos of the training tasks, ``captioner.ood_sub_acc`` on the L2 / L3 demos (their mean),
    ``captioner.ravens_sub_acc`` on the held-out ravens demos and ``captioner.ravens_constrained_sub_acc`` on them with
    the names constrained to the suite's colours (as the MultiReAct agents caption); per
    task, per level, BLEU and token F1: ``<out_dir>/metrics.json``."""
    import numpy as np

    from pipelines.headline import Headline, rnd

    test = metrics.get("test_id") or {}
    ood = [v["sub_instruction_accuracy"] for k, v in metrics.items()
           if k.startswith("test_L") and isinstance(v, dict) and v.get("episodes")]
    return Headline(cfg.captioner.get("headline"), "captioner",
                    {"sub_acc": rnd(test.get("sub_instruction_accuracy")),
                     "exact_match": rnd(test.get("exact_match")),
                     "ood_sub_acc": rnd(float(np.mean(ood))) if ood else None,
                     "ravens_sub_acc": rnd((metrics.get("test_ravens") or {}).get("sub_instruction_accuracy")),
                     "ravens_constrained_sub_acc": rnd((metrics.get("test_ravens_constrained") or {})
                                                       .get("sub_instruction_accuracy"))})


def main(argv: Sequence[str] | None = None) -> int:
    return stage_main(run, argv, headline=headline, omp_wait_policy="ACTIVE")


if __name__ == "__main__":
    raise SystemExit(main())
