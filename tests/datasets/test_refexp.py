"""The `refexp` stage: every expression resolves to exactly its stored boxes under an independent
brute-force resolver; the dataset round-trips through the real `datasets` loaders offline; same
config and seed give the same rows; failures leave no partial output and name the bad file."""

from __future__ import annotations

import math
import re
import shutil
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from pipelines import refexp, scenes
from pipelines.config import compose
from pipelines.datasets import knowledge
from pipelines.datasets.refexp import (
    KINDS,
    NP,
    PROMPT,
    GroundObject,
    Relation,
    candidates,
    features,
    name_np,
    verify,
)
from pipelines.datasets.scenes import SceneStore, decode_rgb
from pipelines.sim.shapes import SHAPES
from pipelines.sim.textures import TEXTURES

PARTS = {
    "train": {"split": "train", "level": "L1", "scenes": 20, "seed_start": 0},
    "val": {"split": "val", "level": "L1", "scenes": 3, "seed_start": 20000},
    "test_id": {"split": "test", "level": "L1", "scenes": 6, "seed_start": 40000},
    "test_l2": {"split": "test", "level": "L2", "scenes": 4, "seed_start": 60000},
    "test_l3": {"split": "test", "level": "L3", "scenes": 6, "seed_start": 80000},
}
BIG_QUOTAS = ["refexp.per_scene.name=3", "refexp.per_scene.attribute=6", "refexp.per_scene.spatial=10",
              "refexp.per_scene.knowledge=4"]


def tiny_cfg(tmp: Path, out: str = "refexp", overrides: list[str] = ()):
    cfg = compose([f"scenes.out_dir={tmp}/scenes", f"scenes.metrics={tmp}/scenes.json",
                   f"refexp.scenes_dir={tmp}/scenes", f"refexp.out_dir={tmp}/{out}",
                   f"refexp.metrics={tmp}/{out}.json", *BIG_QUOTAS, *overrides])
    cfg.scenes.parts = PARTS
    return cfg


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("refexp")
    cfg = tiny_cfg(tmp)
    scenes.run(cfg)
    metrics = refexp.run(cfg)
    return tmp, cfg, metrics


# ------------------------------------------------------------------------------ brute-force resolver
# Written from the templates' wording and the documented semantics only: it parses the text,
# then checks every object of the scene against it (no code shared with the generator).
TEXTURE_BY_DISPLAY = {t.display: t.name for t in TEXTURES.values()}
COLOUR_WORDS = {t.base_colour for t in TEXTURES.values() if t.family == "plain"}


def _plural(noun: str) -> str:
    if noun.startswith("letter "):
        return noun + "s"
    return noun + ("es" if noun[-1] in "sx" or noun[-2:] in ("ch", "sh") else "s")


SHAPE_BY_DISPLAY = {s.display: s.name for s in SHAPES.values()}
SHAPE_BY_PLURAL = {_plural(s.display): s.name for s in SHAPES.values()}
AXIS = {"left": (-1, 0), "right": (1, 0), "top": (0, -1), "bottom": (0, 1)}
REL = {"to the left of": "left", "to the right of": "right", "at the top of": "top", "at the bottom of": "bottom"}
SUP = {"leftmost": "left", "rightmost": "right", "topmost": "top", "bottommost": "bottom"}
ORD = {"second": 2, "third": 3}
PHRASES = {p: (c, False) for c in knowledge.concepts() for p in c.singular}
PHRASES |= {p: (c, True) for c in knowledge.concepts() for p in c.plural}


def centre(o: dict) -> tuple[float, float]:
    x1, y1, x2, y2 = o["box_top"]
    return ((x1 + x2) / 2, (y1 + y2) / 2)


def np_match(text: str, plural: bool):
    """Predicate over scene objects for a noun phrase (strict reading)."""
    if text == ("objects" if plural else "object"):
        return lambda o: True
    words = text.split()
    if len(words) == 2 and words[0] in COLOUR_WORDS and words[1] == ("objects" if plural else "object"):
        return lambda o: o["base_colour"] == words[0]
    shapes = SHAPE_BY_PLURAL if plural else SHAPE_BY_DISPLAY
    if text in shapes:
        return lambda o: o["shape"] == shapes[text]
    parses = []
    for disp, shape in shapes.items():
        if text.endswith(" " + disp):
            prefix = text[: -len(disp) - 1]
            if plural and prefix in COLOUR_WORDS:  # "blue blocks"
                parses.append(lambda o, c=prefix, s=shape: o["base_colour"] == c and o["shape"] == s)
            if not plural and prefix in TEXTURE_BY_DISPLAY:  # "red swirl block"
                parses.append(lambda o, t=TEXTURE_BY_DISPLAY[prefix], s=shape: o["texture"] == t and o["shape"] == s)
    assert len(parses) == 1, f"cannot parse noun phrase {text!r}"
    return parses[0]


class Resolver:
    def __init__(self, objs: list[dict], cfg):
        self.objs = objs
        th = cfg.refexp.thresholds
        self.cone = (th.cone_in_deg + th.cone_out_deg) / 2
        self.s_range = ((th.between_in[0] + th.between_out[0]) / 2, (th.between_in[1] + th.between_out[1]) / 2)
        self.off = (th.between_in[2] + th.between_out[2]) / 2

    def select(self, text: str, plural: bool = False, exclude=()) -> set[int]:
        m = np_match(text, plural)
        return {o["index"] for o in self.objs if m(o) and o["index"] not in exclude}

    def one(self, text: str) -> int:
        s = self.select(text)
        assert len(s) == 1, f"reference {text!r} is not unique: {s}"
        return s.pop()

    def rel(self, i: int, r: int, side: str) -> bool:
        (u, v), (ru, rv) = centre(self.objs[i]), centre(self.objs[r])
        ax, ay = AXIS[side]
        along, across = (u - ru) * ax + (v - rv) * ay, abs((u - ru) * ay - (v - rv) * ax)
        return along > 0 and math.degrees(math.atan2(across, along)) < self.cone

    def between(self, i: int, a: int, b: int) -> bool:
        p, pa, pb = (np.array(centre(self.objs[k])) for k in (i, a, b))
        ab, ap = pb - pa, p - pa
        s = ap @ ab / (ab @ ab)
        off = abs(ab[0] * ap[1] - ab[1] * ap[0]) / (ab @ ab)
        return self.s_range[0] < s < self.s_range[1] and off < self.off

    def kth(self, members: set[int], side: str, k: int) -> set[int]:
        ax, ay = AXIS[side]
        order = sorted(members, key=lambda i: -(centre(self.objs[i])[0] * ax + centre(self.objs[i])[1] * ay))
        assert len(order) >= k
        return {order[k - 1]}

    def resolve(self, text: str) -> set[int]:
        objs = self.objs
        if text in PHRASES:
            c, plural = PHRASES[text]
            key = {"shape": "shape", "texture": "texture"}.get(c.about)
            if key:
                return {o["index"] for o in objs if o[key] in c.yes}
            return {o["index"] for o in objs if o["family"] == "plain" and o["base_colour"] in c.yes}
        if m := re.fullmatch(r"all objects with the same (colour|shape|texture) as the (.+)", text):
            r = objs[self.one(m[2])]
            key = {"colour": "base_colour", "shape": "shape", "texture": "texture"}[m[1]]
            return {o["index"] for o in objs if o[key] == r[key] and o["index"] != r["index"]}
        if m := re.fullmatch(r"all (.+)", text):
            return self.select(m[1], plural=True)
        rels = "|".join(REL)
        if m := re.fullmatch(rf"the (.+) ({rels}) the (.+), (second|third) from the (left|right|top|bottom)", text):
            side = REL[m[2]]
            assert m[5] == side
            r = self.one(m[3])
            return self.kth({i for i in self.select(m[1], exclude=[r]) if self.rel(i, r, side)}, side, ORD[m[4]])
        if m := re.fullmatch(rf"the (.+) ({rels}) the (.+)", text):
            r = self.one(m[3])
            return {i for i in self.select(m[1], exclude=[r]) if self.rel(i, r, REL[m[2]])}
        if m := re.fullmatch(r"the (leftmost|rightmost|topmost|bottommost) (.+)", text):
            return self.kth(self.select(m[2]), SUP[m[1]], 1)
        if m := re.fullmatch(r"the (second|third) (.+) from the (left|right|top|bottom)", text):
            return self.kth(self.select(m[2]), m[3], ORD[m[1]])
        if m := re.fullmatch(r"the (.+) in the middle of the (.+)", text):
            group = self.select(m[2], plural=True)
            assert len(group) == 2
            a, b = sorted(group)
            return {i for i in self.select(m[1], exclude=group) if self.between(i, a, b)}
        if m := re.fullmatch(r"the (.+?) between the (.+)", text):
            pieces = m[2].split(" and the ")
            assert len(pieces) == 2, text
            a, b = self.one(pieces[0]), self.one(pieces[1])
            return {i for i in self.select(m[1], exclude=[a, b]) if self.between(i, a, b)}
        if m := re.fullmatch(r"the (.+)", text):
            return self.select(m[1])
        raise AssertionError(f"unparsed expression {text!r}")


def scene_objects(tmp: Path) -> dict[str, list[dict]]:
    store = SceneStore(tmp / "scenes")
    return {r["scene_id"]: r["objects"] for s in store.splits for r in store.rows(s, ["scene_id", "objects"])}


# ------------------------------------------------------------------------------ tests
def test_every_stored_expression_resolves_to_exactly_its_boxes(built):
    tmp, cfg, _ = built
    objs = scene_objects(tmp)
    kinds, templates, n = set(), set(), 0
    for path in sorted((tmp / "refexp" / "data").glob("*.parquet")):
        for row in pq.read_table(path, columns=["ref_exp", "coordinates", "target_indices", "scene_id",
                                                "kind", "template", "n_targets"]).to_pylist():
            scene = objs[row["scene_id"]]
            got = Resolver(scene, cfg).resolve(row["ref_exp"])
            assert got == set(row["target_indices"]), (row["scene_id"], row["ref_exp"])
            if not row["ref_exp"].startswith("all "):
                assert len(got) == 1, row["ref_exp"]
            ordered = sorted(got, key=lambda i: centre(scene[i]))
            want = [[round(v, 2) for v in scene[i]["box_top"]] for i in ordered]
            assert np.allclose(row["coordinates"], want, atol=0.011), row["ref_exp"]
            assert row["n_targets"] == len(got)
            kinds.add(row["kind"])
            templates.add(row["template"])
            n += 1
    assert kinds == set(KINDS)
    assert n > 300 and len(templates) >= 15


def test_every_accepted_candidate_of_every_template_resolves_by_brute_force(built):
    """Not only the sampled rows: every verified candidate of every scene."""
    tmp, cfg, _ = built
    from pipelines.refexp import thresholds

    th = thresholds(cfg)
    seen = set()
    for scene in scene_objects(tmp).values():
        res = Resolver(scene, cfg)
        for c in candidates([GroundObject.from_row(o) for o in scene], th):
            if c.ok:
                assert res.resolve(c.text) == set(c.targets), c.text
                seen.add(c.template)
    expected = {"name", "attribute/colour", "attribute/shape", "attribute/all_colour", "attribute/all_shape",
                "attribute/same_colour", "attribute/same_shape", "attribute/same_texture", "spatial/relation",
                "spatial/relation_ordinal", "spatial/superlative", "spatial/ordinal", "spatial/middle",
                "spatial/between", "knowledge/shape", "knowledge/colour", "knowledge/texture"}
    assert expected <= seen, expected - seen


def _objs(*specs):
    return [GroundObject.make(i, s, t, (u - 8, v - 8, u + 8, v + 8)) for i, (s, t, u, v) in enumerate(specs)]


def _ok(objs) -> dict[str, tuple[int, ...]]:
    return {c.text: c.targets for c in candidates(objs) if c.ok}


def _verdict(objs, text: str) -> str:
    return next(c.reason or "ok" for c in candidates(objs) if c.text == text)


def test_ambiguous_expressions_are_dropped():
    two = _objs(("block", "red", 40, 60), ("block", "red", 140, 60), ("cross", "blue", 220, 60))
    assert _verdict(two, "the red block") == "ambiguous"
    assert _ok(two)["the leftmost red block"] == (0,)
    assert _ok(two)["all red objects"] == (0, 1)
    swirl = _objs(("block", "red", 40, 60), ("block", "red_swirl", 140, 60))
    assert _verdict(swirl, "the red block") == "ambiguous"  # a red swirl block is a red block too
    assert _ok(swirl)["the red swirl block"] == (1,)
    assert _verdict(swirl, "the red object") == "ambiguous"
    short = _objs(("block", "blue", 40, 60), ("shorter_block", "green", 140, 60))
    assert _verdict(short, "the block") == "ambiguous" and _ok(short)["the shorter block"] == (1,)
    stripe = _objs(("cross", "blue", 40, 60), ("heart", "red_blue_stripe", 140, 60))
    assert _verdict(stripe, "the blue object") == "ambiguous"  # the stripe shows blue
    food = _objs(("bowl", "green", 60, 60), ("square", "white", 190, 60))
    assert _verdict(food, "something you could serve food on") == "ambiguous"  # a square is a tray
    assert _ok(food)["the object that can hold water"] == (0,)
    one = _objs(("block", "red", 40, 60), ("cross", "blue", 140, 60))
    assert _verdict(one, "all red objects") == "number"


def test_spatial_relations_need_a_clear_margin():
    ref = ("cross", "blue", 100, 60)
    clear = _objs(ref, ("block", "red", 150, 68))       # 9 degrees off the axis
    unclear = _objs(ref, ("block", "red", 130, 90))     # 45 degrees: neither right nor below
    assert _ok(clear)["the object to the right of the blue cross"] == (1,)
    for side in ("right", "bottom"):
        assert verify(unclear, Relation(NP("any"), side, name_np(unclear[0]))).reason == "ambiguous"
    assert verify(clear, Relation(NP("any"), "left", name_np(clear[0]))).reason == "empty"
    row = _objs(("block", "red", 20, 60), ("block", "green", 60, 60), ("block", "blue", 64, 20),
                ("cross", "red", 200, 60))
    assert _verdict(row, "the second block from the left") == "ambiguous"  # 4 px apart along the axis
    middle = _objs(("block", "blue", 40, 60), ("block", "blue", 200, 60), ("heart", "yellow", 118, 64))
    assert _ok(middle)["the yellow heart in the middle of the blue blocks"] == (2,)


def test_splits_fields_and_prompt(built):
    tmp, _, metrics = built
    import datasets

    ds = datasets.load_from_disk(str(tmp / "refexp" / "arrow"))
    assert list(ds) == ["train", "val", "test_simple_id", "test_complex_id", "test_simple_ood", "test_complex_ood"]
    for split, d in ds.items():
        assert d.features == features()
        assert set(d["split"]) == {split}
        kinds = set(d["kind"])
        if split.startswith("test_simple"):
            assert kinds == {"name"}
        elif split.startswith("test_complex"):
            assert "name" not in kinds and kinds <= {"attribute", "spatial", "knowledge"}
        levels = set(d["level"])
        assert levels == ({"L1"} if not split.endswith("ood") else {"L2", "L3"})
        assert set(d["distribution"]) == {"ood" if split.endswith("ood") else "id"}
        assert all(p == PROMPT.format(query=q) for p, q in zip(d["prompt"], d["ref_exp"], strict=True))
        assert metrics["splits"][split]["rows"] == d.num_rows
    assert 0 < metrics["candidates"]["ambiguous_fraction"] < 1


def test_round_trip_through_load_dataset_parquet_and_load_from_disk(built, tmp_path):
    import datasets

    tmp, _, _ = built
    root = tmp / "refexp"
    files = {s: str(root / "data" / f"{s}-*.parquet") for s in ("train", "test_complex_ood")}
    pq_ds = datasets.load_dataset("parquet", data_files=files, cache_dir=str(tmp_path / "c1"))
    disk = datasets.load_from_disk(str(root / "arrow"))
    card_ds = datasets.load_dataset(str(root), cache_dir=str(tmp_path / "c2"))  # the card's one-liner
    assert set(card_ds) == set(disk)
    store = SceneStore(tmp / "scenes")
    top = {r["scene_id"]: r["top_rgb"] for s in store.splits for r in store.rows(s, ["scene_id", "top_rgb"])}
    for split in files:
        a, b, c = pq_ds[split], disk[split], card_ds[split]
        assert a.features == b.features == c.features == features()
        assert a.num_rows == b.num_rows == c.num_rows > 0
        assert a["ref_exp"] == b["ref_exp"] == c["ref_exp"]
        assert a["coordinates"] == b["coordinates"]
        for k in (0, a.num_rows - 1):
            img = a[k]["image"]
            assert img.size == (a[k]["width"], a[k]["height"])
            assert np.array_equal(np.asarray(img.convert("RGB")), decode_rgb(top[a[k]["scene_id"]]))
            assert np.array_equal(np.asarray(b[k]["image"]), np.asarray(img))


def test_dataset_card_has_the_hub_yaml_header(built):
    from huggingface_hub import DatasetCard

    tmp, cfg, metrics = built
    card = DatasetCard.load(tmp / "refexp" / "README.md")
    assert card.data.license == cfg.refexp.license
    info = card.data.dataset_info
    assert [f["name"] for f in info["features"]] == list(features())
    assert {s["name"]: s["num_examples"] for s in info["splits"]} == {
        k: v["rows"] for k, v in metrics["splits"].items()}
    for entry in card.data.configs[0]["data_files"]:
        assert list((tmp / "refexp").glob(entry["path"])), entry
    assert "How it was generated" in card.text and "per_scene" in card.text


def test_same_config_and_seed_give_the_same_rows(built):
    tmp, cfg, _ = built
    refexp.run(tiny_cfg(tmp, out="again"))
    for path in sorted((tmp / "refexp" / "data").glob("*.parquet")):
        other = tmp / "again" / "data" / path.name
        assert pq.read_table(path).equals(pq.read_table(other)), path.name
        assert path.read_bytes() == other.read_bytes(), path.name
    refexp.run(tiny_cfg(tmp, out="seed1", overrides=["refexp.seed=1"]))
    a = pq.read_table(tmp / "refexp" / "data" / "train-00000-of-00001.parquet", columns=["ref_exp"])
    b = pq.read_table(tmp / "seed1" / "data" / "train-00000-of-00001.parquet", columns=["ref_exp"])
    assert a.column("ref_exp").to_pylist() != b.column("ref_exp").to_pylist()


def test_missing_or_corrupted_scenes_name_the_file(built, tmp_path):
    tmp, _, _ = built
    cfg = tiny_cfg(tmp_path)
    with pytest.raises(FileNotFoundError, match=str(tmp_path / "scenes" / "meta.json")):
        refexp.run(cfg)
    shutil.copytree(tmp / "scenes", tmp_path / "scenes")
    shard = tmp_path / "scenes" / "test" / "test-00000.parquet"
    shard.write_bytes(shard.read_bytes()[:100])  # truncated
    with pytest.raises(ValueError, match=f"scenes shard {shard} is corrupted"):
        refexp.run(cfg)
    assert not (tmp_path / "refexp").exists() and not list(tmp_path.glob(".refexp.*"))


def test_interrupted_run_leaves_the_previous_output(built, tmp_path, monkeypatch):
    tmp, _, _ = built
    shutil.copytree(tmp / "scenes", tmp_path / "scenes")
    shutil.copytree(tmp / "refexp", tmp_path / "refexp")
    before = {p.relative_to(tmp_path): p.read_bytes() for p in (tmp_path / "refexp").rglob("*") if p.is_file()}

    def boom(*a, **k):
        raise KeyboardInterrupt  # as if killed while writing the card, after the shards

    monkeypatch.setattr(refexp, "dataset_card", boom)
    with pytest.raises(KeyboardInterrupt):
        refexp.run(tiny_cfg(tmp_path, overrides=["refexp.seed=5"]))
    after = {p.relative_to(tmp_path): p.read_bytes() for p in (tmp_path / "refexp").rglob("*") if p.is_file()}
    assert after == before
    assert not list(tmp_path.glob(".refexp.*"))


def test_bad_refexp_config_fails_naming_the_field(tmp_path):
    cfg = tiny_cfg(tmp_path)
    cfg.refexp.per_scene.spatial = -1
    with pytest.raises(ValueError, match="refexp.per_scene.spatial"):
        refexp.quotas(cfg)
    cfg = tiny_cfg(tmp_path, overrides=["refexp.thresholds.cone_in_deg=60"])
    with pytest.raises(ValueError, match="refexp.thresholds"):
        refexp.thresholds(cfg)


def test_knowledge_table_covers_the_catalogue_affordances():
    tags = {t for s in SHAPES.values() for t in s.affords}
    for tag in tags:
        name = tag.replace(" ", "_")
        assert tag in knowledge.UNPHRASED or name in knowledge.CONCEPTS, tag
        if name in knowledge.CONCEPTS:
            c = knowledge.get_concept(name)
            assert {s.name for s in SHAPES.values() if tag in s.affords} <= c.yes
            assert not (c.yes & c.maybe) and c.singular
    assert knowledge.get_concept("hold_water").fits("pan", "red") is True  # EXTRA_AFFORDS
    for t in TEXTURES:
        assert TEXTURES[t].base_colour in knowledge.colour_words(t)
    with pytest.raises(KeyError, match="valid"):
        knowledge.get_concept("levitate")


def test_bench_refexp_reports_throughput():
    from pipelines.bench import bench_refexp

    out = bench_refexp(4)
    assert out["scenes"] == 4 and out["triplets"] > 0
    assert out["triplets_per_s"] > 0 and out["scenes_per_s"] > 0 and out["bytes_per_triplet_parquet"] > 0
