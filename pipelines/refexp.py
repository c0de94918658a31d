"""Stage `refexp`: {image, ref_exp, coordinates} triplets from data/scenes, as a Hugging Face dataset.

For every scene, every candidate expression of the four RoboMP² kinds (name, attribute,
spatial, knowledge) is resolved against ground truth under every plausible reading
(:mod:`pipelines.datasets.refexp`); up to ``refexp.per_scene[kind]`` verified ones are kept per
scene, spread over templates. Rows carry the top image (the scene's PNG, not re-encoded), the
expression, the prompt "Given the image, please answer the coordinate of {query}", the pixel
boxes, and kind / template / level / split / scene id.

Outputs (``refexp.out_dir``, written aside and moved into place):
    README.md                         dataset card (YAML header: features, splits, sizes, licence, config)
    data/<split>-00000-of-0000N.parquet   the splits, loadable with datasets.load_dataset
    arrow/                            the same DatasetDict via save_to_disk (datasets.load_from_disk)
and the metrics JSON ``refexp.metrics``: rows per split and kind, the fraction of candidate
expressions rejected as ambiguous (and as empty / wrong number), triplets/s.

Splits: train, val; test_simple_id, test_complex_id (L1 test scenes), test_simple_ood,
test_complex_ood (L2 + L3 test scenes); simple = by name, complex = the other three kinds.

Commands:
    python -m pipelines.refexp
    python -m pipelines.refexp refexp.per_scene.spatial=5 refexp.seed=1
    python -m pipelines.refexp --params params.yaml

Load (offline, one line):
    datasets.load_dataset("data/refexp")                 # the card's configs name the splits
    datasets.load_dataset("parquet", data_files={"train": "data/refexp/data/train-*.parquet"})
    datasets.load_from_disk("data/refexp/arrow")

Example:
    >>> import tempfile
    >>> from pipelines.config import compose
    >>> from pipelines import scenes
    >>> out = tempfile.mkdtemp()
    >>> cfg = compose([f"scenes.out_dir={out}/scenes", f"scenes.metrics={out}/s.json",
    ...                f"refexp.scenes_dir={out}/scenes", f"refexp.out_dir={out}/refexp",
    ...                f"refexp.metrics={out}/r.json"])
    >>> cfg.scenes.parts = {"a": {"split": "train", "level": "L1", "scenes": 3, "seed_start": 0}}
    >>> _ = scenes.run(cfg)
    >>> m = run(cfg)
    >>> list(m["splits"]), m["splits"]["train"]["rows"] > 10
    (['train'], True)
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import sys
import time
import zlib
from collections import Counter
from collections.abc import Sequence
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from pipelines.config import repo_path, stage_main

log = logging.getLogger("pipelines.refexp")

SPLIT_ORDER = ("train", "val", "test_simple_id", "test_complex_id", "test_simple_ood", "test_complex_ood")
SCENE_COLUMNS = ["scene_id", "split", "level", "distribution", "seed", "image_height", "image_width",
                 "top_rgb", "objects"]


_abs = repo_path  # one definition: pipelines.config.repo_path


def thresholds(cfg: DictConfig):
    """The :class:`~pipelines.datasets.refexp.Thresholds` of ``cfg.refexp.thresholds``."""
    from pipelines.datasets.refexp import Thresholds

    d = OmegaConf.to_container(cfg.refexp.thresholds, resolve=True)
    for k in ("between_in", "between_out"):
        if k in d:
            d[k] = tuple(d[k])
    try:
        return Thresholds(**d)
    except TypeError as exc:
        raise ValueError(f"refexp.thresholds: {exc} (valid keys: {sorted(Thresholds.__dataclass_fields__)})") \
            from exc
    except ValueError as exc:
        raise ValueError(f"refexp.thresholds: {exc}") from exc


def quotas(cfg: DictConfig) -> dict[str, int]:
    """``refexp.per_scene`` checked: kind -> non-negative count."""
    from pipelines.datasets.refexp import KINDS

    q = OmegaConf.to_container(cfg.refexp.per_scene, resolve=True)
    for k, v in q.items():
        if k not in KINDS:
            raise ValueError(f"refexp.per_scene: unknown kind {k!r}; valid kinds: {list(KINDS)}")
        if not isinstance(v, int) or v < 0:
            raise ValueError(f"refexp.per_scene.{k} must be a non-negative integer, got {v!r}")
    if not any(q.values()):
        raise ValueError("refexp.per_scene: every quota is 0, nothing would be written")
    return q


def scene_rng(seed: int, scene: dict[str, Any]) -> np.random.Generator:
    """The draw of one scene's kept expressions: depends on the seed and the scene alone."""
    return np.random.default_rng([int(seed), int(scene["seed"]), zlib.crc32(scene["level"].encode()),
                                  zlib.crc32(scene["split"].encode())])


def generate(cfg: DictConfig, progress: bool = True) -> tuple[dict[str, Any], dict[str, Any]]:
    """Read the scenes, verify and select expressions: (split -> RowBuffer, candidate statistics)."""
    from pipelines.datasets.refexp import GroundObject, RowBuffer, candidates, output_split, select
    from pipelines.datasets.scenes import SceneStore

    rc = cfg.refexp
    store = SceneStore(_abs(rc.scenes_dir))
    th = thresholds(cfg)
    q = quotas(cfg)
    buffers: dict[str, RowBuffer] = {}
    stats: dict[str, Counter] = {"all": Counter()}
    scenes_per_split: Counter = Counter()
    bar = tqdm(total=len(store), desc="refexp", unit="scene", file=sys.stderr, mininterval=1.0,
               disable=not progress or bool(os.environ.get("PIPELINES_NO_PROGRESS")))
    for split in store.splits:
        if split == "pretrain":  # the vision tower's own scenes (mixed texture pools): no expressions
            continue
        for scene in store.rows(split, SCENE_COLUMNS):
            objs = [GroundObject.from_row(o) for o in scene["objects"]]
            cands = candidates(objs, th)
            for c in cands:
                for key in ("all", c.kind):
                    st = stats.setdefault(key, Counter())
                    st["candidates"] += 1
                    st["accepted" if c.ok else f"rejected_{c.reason}"] += 1
            for c in select(cands, q, scene_rng(int(rc.seed), scene)):
                out = output_split(scene["split"], scene["distribution"], c.kind)
                if out not in buffers:
                    buffers[out] = RowBuffer()
                buffers[out].add(scene["top_rgb"], c, objs, out, scene)
                scenes_per_split[(out, scene["scene_id"])] += 1
            bar.update()
    bar.close()
    order = [s for s in SPLIT_ORDER if s in buffers] + sorted(set(buffers) - set(SPLIT_ORDER))
    scene_counts = Counter(s for s, _ in scenes_per_split)
    return {s: buffers[s] for s in order}, {"stats": stats, "scenes": dict(scene_counts), "store": store}


def _size_category(n: int) -> str:
    for hi, name in ((1_000, "n<1K"), (10_000, "1K<n<10K"), (100_000, "10K<n<100K"),
                     (1_000_000, "100K<n<1M")):
        if n < hi:
            return name
    return "1M<n<10M"


def dataset_card(cfg: DictConfig, split_rows: dict[str, int], split_bytes: dict[str, int],
                 parquet_bytes: int, examples: dict[str, str], metrics: dict[str, Any],
                 scenes_meta: dict[str, Any]) -> str:
    """The README.md of the dataset: YAML header for the Hub plus a human description."""
    import datasets as hf
    from datasets.info import DatasetInfosDict
    from datasets.utils.metadata import MetadataConfigs
    from huggingface_hub import DatasetCardData

    from pipelines.datasets.knowledge import concepts
    from pipelines.datasets.refexp import FIELD_DOCS, PROMPT, features

    rc = cfg.refexp
    total = sum(split_rows.values())
    card = DatasetCardData(license=str(rc.license), language=["en"], pretty_name=str(rc.pretty_name),
                           task_categories=["object-detection"], size_categories=[_size_category(total)],
                           tags=["robotics", "referring-expression-comprehension", "visual-grounding",
                                 "synthetic", "mujoco", "robomp2"])
    splits = hf.SplitDict()
    for s, n in split_rows.items():
        splits.add(hf.SplitInfo(name=s, num_bytes=split_bytes[s], num_examples=n))
    info = hf.DatasetInfo(features=features(), splits=splits, download_size=parquet_bytes,
                          dataset_size=sum(split_bytes.values()))
    DatasetInfosDict({"default": info}).to_dataset_card_data(card)
    MetadataConfigs({"default": {"data_files": [{"split": s, "path": f"data/{s}-*.parquet"}
                                                for s in split_rows]}}).to_dataset_card_data(card)
    kinds = metrics["splits"]
    cand = metrics["candidates"]
    lines = [
        "---", card.to_yaml(), "---", "",
        f"# {rc.pretty_name}", "",
        "Referring-expression comprehension triplets {image, ref_exp, coordinates} in the style of "
        "RoboMP² (its goal-conditioned multimodal perceptor is fine-tuned on such triplets), over "
        "rendered MuJoCo tabletop scenes of the VIMA-style `vima` suite. Every expression was resolved "
        "against the simulator's ground truth under every plausible reading and kept only when all "
        "readings pick the same referents; nothing is hand-labelled.", "",
        "## Load", "", "```python", "import datasets",
        "ds = datasets.load_dataset(\"data/refexp\")                  # this folder (offline)",
        "ds = datasets.load_dataset(\"parquet\", data_files={\"train\": \"data/refexp/data/train-*.parquet\"})",
        "ds = datasets.load_from_disk(\"data/refexp/arrow\")           # when arrow/ was written",
        "```", "",
        f"The model prompt is `{PROMPT}` with `{{query}}` = `ref_exp` (column `prompt`). `coordinates` are "
        "[x1, y1, x2, y2] pixel boxes of the image, one per referent, left to right.", "",
        "## Splits", "",
        "| split | rows | scenes | " + " | ".join(("name", "attribute", "spatial", "knowledge")) + " |",
        "|---|---|---|---|---|---|---|",
    ]
    for s, n in split_rows.items():
        k = kinds[s]["kinds"]
        lines.append(f"| {s} | {n} | {kinds[s]['scenes']} | "
                     + " | ".join(str(k.get(x, 0)) for x in ("name", "attribute", "spatial", "knowledge")) + " |")
    lines += [
        "", "- `train`, `val`: scenes of level L1 (seen shapes, textures in their training roles).",
        "- `test_simple_id` / `test_complex_id`: new L1 scenes; simple = by name, complex = attribute, "
        "spatial and knowledge (RoboMP² Table 7).",
        "- `test_simple_ood` / `test_complex_ood`: held-out scenes, L2 (dragged and base texture pools "
        "swapped) and L3 (novel shapes and textures); the `level` column tells them apart.", "",
        "## Kinds and templates (one example each, from the first split)", "",
        "| template | example |", "|---|---|",
        *[f"| {t} | {ex} |" for t, ex in sorted(examples.items())],
        "", "## Fields", "", "| field | meaning |", "|---|---|",
        *[f"| {k} | {v} |" for k, v in FIELD_DOCS.items()],
        "", "## How references are verified", "",
        "- Colour words: a texture's base colour, or any colour a person might see in it (stripes, dots, "
        "swirls, materials); \"block\" also covers \"shorter block\" and \"L-shaped block\"; an expression "
        "whose readings disagree is dropped.",
        "- Spatial words are top-image terms (left / right / top / bottom of the image), from box centres: "
        f"a direction holds within {cfg.refexp.thresholds.cone_in_deg} degrees of its axis and at least "
        f"{cfg.refexp.thresholds.min_along_px} px along it, fails beyond "
        f"{cfg.refexp.thresholds.cone_out_deg} degrees, and in between the expression is dropped; ordinals "
        f"need neighbours {cfg.refexp.thresholds.order_gap_px} px apart by centre and by leading edge; "
        "\"in the middle of\" / \"between\" need the centre near the middle of the segment joining the two.",
        "- Knowledge: a small table over the catalogue (`pipelines/datasets/knowledge.py`: shape "
        "affordances, colour associations, materials, letters); a concept is only said in a scene with "
        f"none of its arguable objects. {len(concepts())} concepts.",
        f"- Candidates: {cand['total']} generated, {cand['accepted']} verified, "
        f"{cand['ambiguous_fraction']:.1%} rejected as ambiguous, {cand['empty_fraction']:.1%} as empty, "
        f"{cand['number_fraction']:.1%} as a wrong number; up to {dict(OmegaConf.to_container(rc.per_scene))} "
        "kept per scene.", "",
        "## How it was generated", "",
        "`dvc repro refexp` (or `python -m pipelines.scenes && python -m pipelines.refexp`) in the "
        "pipelines repository, from this configuration:", "", "```yaml",
        OmegaConf.to_yaml(OmegaConf.create({"sim": scenes_meta["world"], "suite": scenes_meta["suite"],
                                            "scenes": scenes_meta["config"],
                                            "refexp": OmegaConf.to_container(rc, resolve=True)})).rstrip(),
        "```", "",
        "Same configuration and seeds give the same rows. Scenes are rendered with MuJoCo (no shadows) "
        "at the configured image size; textures are procedural (no third-party assets).", "",
        "## Licence", "", f"{rc.license}. The images, names and boxes are generated by the pipeline's code.", "",
    ]
    return "\n".join(lines)


def run(cfg: DictConfig) -> dict[str, Any]:
    """Generate, verify and write the refexp dataset; returns the metrics dict."""
    import datasets as hf
    import pyarrow.parquet as pq
    from datasets.table import InMemoryTable

    from pipelines.datasets.refexp import features
    from pipelines.datasets.scenes import staged_output, write_json

    rc = cfg.refexp
    shard_rows = int(rc.shard_rows)
    if shard_rows < 1:
        raise ValueError(f"refexp.shard_rows must be >= 1, got {shard_rows}")
    t0 = time.perf_counter()
    buffers, info = generate(cfg)
    store = info["store"]
    stats = info["stats"]
    feats = features()
    out_dir = _abs(rc.out_dir)
    split_rows: dict[str, int] = {}
    split_bytes: dict[str, int] = {}
    parquet_bytes = arrow_bytes = 0
    examples: dict[str, str] = {}
    metrics_splits: dict[str, Any] = {}
    with staged_output(out_dir) as tmp:
        (tmp / "data").mkdir()
        dsets = {}
        for split, buf in buffers.items():
            table = buf.table()
            n = table.num_rows
            shards = max(1, -(-n // shard_rows))
            for k in range(shards):
                path = tmp / "data" / f"{split}-{k:05d}-of-{shards:05d}.parquet"
                # dictionary-encoded image bytes: rows of one scene share a single stored PNG
                pq.write_table(table.slice(k * shard_rows, shard_rows), path, row_group_size=1000,
                               use_dictionary=True, compression="zstd")
                parquet_bytes += path.stat().st_size
            split_rows[split] = n
            split_bytes[split] = table.nbytes
            kinds = Counter(buf.columns["kind"])
            templates = Counter(buf.columns["template"])
            metrics_splits[split] = {
                "rows": n, "scenes": info["scenes"].get(split, 0),
                "kinds": dict(sorted(kinds.items())), "templates": dict(sorted(templates.items())),
                "levels": dict(sorted(Counter(buf.columns["level"]).items())),
                "mean_targets": round(float(np.mean(buf.columns["n_targets"])), 3) if n else 0.0,
            }
            for t, text in zip(buf.columns["template"], buf.columns["ref_exp"], strict=True):
                examples.setdefault(t, text)
            if rc.save_to_disk:
                fp = hashlib.sha256(json.dumps([split, n, OmegaConf.to_container(rc, resolve=True),
                                                store.meta["config"]], sort_keys=True, default=str)
                                    .encode()).hexdigest()[:16]
                dsets[split] = hf.Dataset(InMemoryTable(table), info=hf.DatasetInfo(features=feats),
                                          split=hf.NamedSplit(split), fingerprint=fp)
        if rc.save_to_disk:
            bars = hf.is_progress_bar_enabled()
            hf.disable_progress_bars()  # our own bar covers the stage
            try:
                hf.DatasetDict(dsets).save_to_disk(str(tmp / "arrow"))
            finally:
                if bars:
                    hf.enable_progress_bars()
            arrow_bytes = sum(f.stat().st_size for f in (tmp / "arrow").rglob("*") if f.is_file())
        total = sum(split_rows.values())
        elapsed = time.perf_counter() - t0
        al = stats["all"]

        def frac(c: Counter, key: str) -> float:
            return round(c[key] / max(1, c["candidates"]), 4)

        metrics = {
            "triplets": total,
            "triplets_per_s": round(total / max(elapsed, 1e-9), 1),
            "scenes": len(store),
            "ambiguous_fraction": frac(al, "rejected_ambiguous"),
            "splits": metrics_splits,
            "candidates": {
                "total": al["candidates"], "accepted": al["accepted"],
                "rejected_ambiguous": al["rejected_ambiguous"], "rejected_empty": al["rejected_empty"],
                "rejected_number": al["rejected_number"],
                "ambiguous_fraction": frac(al, "rejected_ambiguous"), "empty_fraction": frac(al, "rejected_empty"),
                "number_fraction": frac(al, "rejected_number"),
                "per_kind": {k: {"candidates": stats[k]["candidates"], "accepted": stats[k]["accepted"],
                                 "ambiguous_fraction": frac(stats[k], "rejected_ambiguous")}
                             for k in ("name", "attribute", "spatial", "knowledge") if k in stats},
            },
            "bytes": {"parquet": parquet_bytes, "arrow": arrow_bytes},
        }
        card = dataset_card(cfg, split_rows, split_bytes, parquet_bytes, examples, metrics, store.meta)
        (tmp / "README.md").write_text(card)
    write_json(_abs(rc.metrics), metrics)
    log.info("wrote %d triplets from %d scenes to %s (%.0f triplets/s; %.1f%% of candidates ambiguous)",
             total, len(store), out_dir, metrics["triplets_per_s"], 100 * metrics["ambiguous_fraction"])
    return metrics


def headline(cfg: DictConfig, metrics: dict):
    """``refexp.triplets`` and ``refexp.ambiguous_fraction`` (the share of candidate expressions
    rejected as ambiguous) for ``dvc exp show``; per split, kind and template: ``refexp.metrics``."""
    from pipelines.headline import Headline, rnd

    return Headline(cfg.refexp.get("headline"), "refexp",
                    {"triplets": metrics.get("triplets"), "ambiguous_fraction": rnd(metrics.get("ambiguous_fraction"))})


def main(argv: Sequence[str] | None = None) -> int:
    return stage_main(run, argv, headline=headline)


if __name__ == "__main__":
    raise SystemExit(main())
