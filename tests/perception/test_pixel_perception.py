"""Perception from pixels alone behind the program API: the tower's objects, ``describe``, and what
the API fills in for a perceptor that gives boxes only (grasp points, prompt-scene turns, ids that
follow a moved object), on real rendered episodes."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch

import pipelines.tasks  # noqa: F401  (registers the environments)
from pipelines.perception.base import PerceptionContext
from pipelines.perception.classical import ClassicalPerceptor
from pipelines.perception.gcmp import GCMPPerceptor
from pipelines.perception.tower_objects import box_iou, describe, tower_objects
from pipelines.planning.api import ProgramAPI, footprint_rotation
from pipelines.sim.shapes import get_shape
from tests.vima_episodes import GT, BoxesOnly

CLASSES = {"kind": ["background", "base", "dragged"], "texture": ["background", "red", "blue_swirl", "wooden"],
           "shape": ["background", "block", "frame", "letter_t"]}
GRID = (8, 16)


class Spy(ClassicalPerceptor):
    """The classical perceptor, recording every context the API hands it."""

    def __init__(self):
        super().__init__()
        self.contexts: list[PerceptionContext] = []

    def locate(self, image, query, context=None):
        self.contexts.append(context)
        return super().locate(image, query, context)

    def describe(self, image, context=None):
        self.contexts.append(context)
        return super().describe(image, context)


def _logits(objects: list[tuple[list[tuple[int, int]], dict[str, int], tuple[float, float, float, float] | list]]):
    """Per-cell logits and box regression for objects given as (cells, head -> class, box or per-cell boxes)."""
    gh, gw = GRID
    lg = {h: np.full((gh * gw, len(c)), -6.0) for h, c in CLASSES.items()}
    for h in lg:
        lg[h][:, 0] = 6.0
    box = np.zeros((gh * gw, 4))
    for cells, tags, boxes in objects:
        for n, (r, c) in enumerate(cells):
            k = r * gw + c
            for h, j in tags.items():
                lg[h][k, 0], lg[h][k, j] = -6.0, 6.0
            x1, y1, x2, y2 = boxes[n] if isinstance(boxes, list) else boxes
            box[k] = [(x1 + x2) / 16 - (c + 0.5), (y1 + y2) / 16 - (r + 0.5), math.log((x2 - x1) / 8),
                      math.log((y2 - y1) / 8)]
    return lg, box


def test_tower_objects_keep_nested_objects_apart_and_join_a_frames_sides():
    # a frame (ring of cells 1..5 x 2..6, its sides disagreeing about its box) with a red block inside
    ring = [(r, c) for r in range(1, 6) for c in range(2, 7) if r in (1, 5) or c in (2, 6)]
    frame_boxes = [(16, 8, 56, 48) if c <= 3 else (24, 8, 64, 48) if c >= 5 else (16, 0, 56, 40) if r <= 2
                   else (16, 16, 56, 56) for r, c in ring]
    block = ([(3, 4)], {"kind": 2, "texture": 1, "shape": 1}, (32, 24, 40, 32))
    lg, box = _logits([(ring, {"kind": 1, "texture": 3, "shape": 2}, frame_boxes), block])
    objs = tower_objects(lg, box, CLASSES, GRID, stride=8)
    names = sorted(describe(o.tags) for o in objs)
    assert names == ["red block", "wooden frame"]
    frame = next(o for o in objs if o.tags["shape"] == "frame")
    assert len(frame.cells) == len(ring)
    assert box_iou(np.array([frame.box]), np.array([[20, 8, 60, 48]]))[0, 0] > 0.7
    # two blocks of the same tags side by side, each sure of its own box, stay two
    lg, box = _logits([([(1, 1)], {"kind": 2, "texture": 1, "shape": 1}, (8, 8, 16, 16)),
                       ([(1, 2)], {"kind": 2, "texture": 1, "shape": 1}, (16, 8, 24, 16))])
    assert len(tower_objects(lg, box, CLASSES, GRID, stride=8)) == 2
    lg, box = _logits([])
    assert tower_objects(lg, box, CLASSES, GRID, stride=8) == []
    with pytest.raises(ValueError, match="at least one head"):
        tower_objects({}, None, CLASSES, GRID, stride=8)


def test_describe_writes_the_catalogues_words():
    assert describe({"texture": "blue_swirl", "shape": "letter_t"}) == "blue swirl letter T"
    assert describe({"texture": "no_such", "colour": "red", "shape": "no_such"}) == "red object"


def test_gcmp_perceptor_describes_from_its_towers_heads_in_the_images_pixels():
    lg, box = _logits([([(2, 3), (2, 4)], {"kind": 2, "texture": 2, "shape": 3}, (24, 16, 40, 24))])
    tower = SimpleNamespace(config=SimpleNamespace(classes=CLASSES, stride=8), grid=GRID,
                            dense_logits=lambda cells: {**{h: torch.tensor(v)[None] for h, v in lg.items()},
                                                        "box": torch.tensor(box)[None]})
    p = GCMPPerceptor("unused")
    p._model = SimpleNamespace(vision=tower, config=SimpleNamespace(image_size=(64, 128)),
                               encode_image=lambda images: torch.zeros(1, 1))
    image = np.zeros((128, 256, 3), np.uint8)  # twice the model's input: boxes come back scaled
    dets = p.describe(image)
    assert [d.label for d in dets] == ["blue swirl letter T"] and dets[0].object_index is None
    assert np.allclose(dets[0].box, (48, 32, 80, 48), atol=0.5)
    assert [d.label for d in p.locate(image, "all objects")] == ["blue swirl letter T"]  # lists the table
    tower.config.classes = {}  # a published tower without dense heads: nothing to say
    assert p.describe(image) == []


def _fake_gcmp(objects, answer, **options) -> GCMPPerceptor:
    """A GCMPPerceptor over a fake tower holding ``objects`` (see :func:`_logits`) whose decoder
    answers every query with the boxes ``answer`` (model pixels; 64 x 128 input)."""
    lg, box = _logits(objects)
    tower = SimpleNamespace(config=SimpleNamespace(classes=CLASSES, stride=8), grid=GRID,
                            dense_logits=lambda cells: {**{h: torch.tensor(v)[None] for h, v in lg.items()},
                                                        "box": torch.tensor(box)[None]})
    p = GCMPPerceptor("unused", **options)
    p._model = SimpleNamespace(vision=tower, config=SimpleNamespace(image_size=(64, 128)),
                               encode_image=lambda images: torch.zeros(1, 1),
                               predict=lambda images, queries, cells=None: [
                                   SimpleNamespace(boxes=list(answer), scores=[0.9] * len(answer))])
    return p


# a red block, a blue swirl block and a red letter T, in model pixels
RED_BLOCK, SWIRL_BLOCK, RED_T = (24, 16, 40, 24), (80, 40, 96, 48), (16, 48, 24, 56)
THREE = [([(2, 3), (2, 4)], {"kind": 2, "texture": 1, "shape": 1}, RED_BLOCK),
         ([(5, 10), (5, 11)], {"kind": 2, "texture": 2, "shape": 1}, SWIRL_BLOCK),
         ([(6, 2)], {"kind": 2, "texture": 1, "shape": 3}, RED_T)]


def _boxes(dets) -> list[tuple[int, ...]]:
    return [tuple(round(v) for v in d.box) for d in dets]


def test_a_set_query_gets_every_object_the_tower_finds_with_those_tags_not_only_the_decoders_one():
    image = np.zeros((64, 128, 3), np.uint8)
    for mode, want in (("tower", {RED_BLOCK, RED_T}), ("union", {RED_BLOCK, RED_T}), ("decoder", {RED_BLOCK})):
        p = _fake_gcmp(THREE, [RED_BLOCK], set_queries=mode)
        assert set(_boxes(p.locate(image, "all red objects"))) == want, mode
        assert set(_boxes(p.locate(image, "red objects"))) == want, mode  # a plural asks for a set too
    p = _fake_gcmp(THREE, [SWIRL_BLOCK], set_queries="union")  # union keeps a decoder box the tags miss
    assert set(_boxes(p.locate(image, "all red objects"))) == {RED_BLOCK, RED_T, SWIRL_BLOCK}
    p = _fake_gcmp(THREE, [RED_BLOCK])
    assert _boxes(p.locate(image, "all blocks")) and _boxes(p.locate(image, "the red block")) == [RED_BLOCK]
    p.model.vision.config.classes = {}  # a published tower without dense heads: the decoder's answer stands
    assert _boxes(p.locate(image, "all red objects")) == [RED_BLOCK]
    assert _boxes(p.locate(image, "the blue swirl block")) == [RED_BLOCK]
    with pytest.raises(ValueError, match="set_queries"):
        GCMPPerceptor("unused", set_queries="tags")


def test_a_by_name_answer_that_misses_the_only_object_with_that_name_is_corrected_by_the_tower():
    image = np.zeros((64, 128, 3), np.uint8)
    wrong = _fake_gcmp(THREE, [RED_BLOCK])  # the decoder points at the red block whatever is asked
    assert _boxes(wrong.locate(image, "the blue swirl block")) == [SWIRL_BLOCK]
    assert _boxes(wrong.locate(image, "the red block")) == [RED_BLOCK]  # right already: unchanged
    assert _boxes(wrong.locate(image, "the red swirl block")) == [RED_BLOCK]  # no such object: the decoder's
    raw = _fake_gcmp(THREE, [RED_BLOCK], verify="none")
    assert _boxes(raw.locate(image, "the blue swirl block")) == [RED_BLOCK]
    with pytest.raises(ValueError, match="verify"):
        GCMPPerceptor("unused", verify="always")


def test_ramp_agent_names_perceptor_options_that_do_not_fit():
    from pipelines.agents.ramp import RampAgent

    with pytest.raises(ValueError, match="agent.perceptor_options"):
        RampAgent(perceptor="ground_truth", perceptor_options={"verify": "tower"})
    assert RampAgent(perceptor="gcmp", perceptor_options={"verify": "none"}).perceptor.verify == "none"


def test_classical_describe_round_trips_through_its_own_locate(episode):
    hits = total = 0
    p = ClassicalPerceptor()
    for seed in range(4):
        env, api = episode("visual_manipulation", seed=seed)
        img = api.get_image()
        dets = p.describe(img)
        assert len(dets) == len(api.all_objects())  # the L1 objects stand apart
        labels = [d.label for d in dets]
        for d in dets:
            if labels.count(d.label) > 1:
                continue
            total += 1
            found = p.locate(img, d.label)
            hits += bool(found) and found[0].box == d.box
    assert total >= 8 and hits == total


def test_a_pixel_perceptor_sees_no_metadata_and_still_solves_the_task(episode):
    spy = Spy()
    for seed in range(3):
        env, api = episode("visual_manipulation", seed=seed, perceptor=spy)
        truth = ProgramAPI(env, GT)
        p = env.episode.params
        dragged, base = api.get_prompt_object("dragged"), api.get_prompt_object("base")
        assert dragged.id >= 1000 and dragged.id != base.id
        real = truth.get_prompt_object("dragged")
        assert math.hypot(dragged.x - real.x, dragged.y - real.y) < 0.02, p
        api.pick_place(dragged, base)
        assert api.last_info["outcome"] == "success"
    assert spy.contexts and all(c.objects == () and c.segmentation is None for c in spy.contexts)


def test_the_grasp_lands_on_the_objects_pixels_not_its_box_centre(episode):
    for seed in range(30):
        env, api = episode("visual_manipulation", seed=seed, perceptor=BoxesOnly())
        frames = [o for o in api.all_objects() if o.shape == "frame"]
        if frames:
            break
    assert frames, "no frame as the base in 30 seeds of visual_manipulation"
    frame = frames[0]
    seg = env.world.segmentation("top")
    cam = env.world.camera("top")
    index = next(o.id for o in ProgramAPI(env, GT).all_objects() if o.shape == "frame")
    (u, v), = cam.table_to_pixel(np.array([[frame.x, frame.y]]))
    assert seg[int(v), int(u)] != index  # the box centre is bare table inside the frame
    (gu, gv), = cam.table_to_pixel(api._grasp(frame)[None])
    assert seg[int(gv), int(gu)] == index


def test_prompt_rotation_from_the_footprints_matches_the_poses(episode):
    """8 of these 9 pairs within 6 degrees; the miss: a camouflage letter G (60 read as 90 degrees),
    whose texture has table-like patches and whose shape is nearly a ring."""
    good = []
    for seed in range(3):
        env, api = episode("twist", seed=seed, perceptor=BoxesOnly())
        truth = ProgramAPI(env, GT)
        for k in (1, 2, 3):
            a, b = truth.prompt_rotation(f"before_{k}", f"after_{k}"), api.prompt_rotation(f"before_{k}", f"after_{k}")
            shape = truth._asset_seen(f"before_{k}")[1][0]
            period = get_shape(next(o.shape for o in truth.base.episode.objects
                                    if o.description == shape.label)).symmetry or 360.0
            d = (a - b + period / 2) % period - period / 2
            good.append(abs(d) <= 6.0)
    assert sum(good) >= 8, good


def test_footprint_rotation_recovers_a_turn_of_an_asymmetric_shape():
    pts = np.array([[x, 0.0] for x in np.linspace(0, 0.05, 11)] + [[0.0, y] for y in np.linspace(0, 0.03, 7)])
    for deg in (0, 45, 130, -100):
        t = math.radians(deg)
        rot = pts @ np.array([[math.cos(t), math.sin(t)], [-math.sin(t), math.cos(t)]])
        got = footprint_rotation(pts, rot + 0.3)
        assert abs((got - deg + 180) % 360 - 180) <= 2.0


def test_an_objects_id_follows_it_to_where_the_program_put_it(episode):
    env, api = episode("visual_manipulation", seed=1, perceptor=BoxesOnly())
    dragged = api.get_prompt_object("dragged")
    start = (dragged.x, dragged.y)
    spot = api.free_spot(dragged, avoid=[api.get_prompt_object("base")], margin=0.2)
    api.pick_place(dragged, spot)
    assert api.last_info["outcome"] == "ongoing"
    ids = [o.id for o in api.all_objects()]
    assert dragged.id in ids and len(set(ids)) == len(ids)
    assert math.dist(api.position(dragged), spot) < 0.03
    assert api.original_position(dragged) == start
    api.restore(dragged)
    assert math.dist(api.position(dragged), start) < 0.03


def test_heights_read_off_the_footprint_order_objects_as_the_poses_do(episode):
    """A perceptor that gives boxes only gets heights from the footprint and the named shape: within a
    quarter of the simulator's for every object of 12 seeds each of three tasks (the README's figure),
    and novel_adj's taller / shorter demo pairs compare as they do under the ground truth (the old API
    answered "lighter" / "darker" for every pair: heights were nan)."""
    ratios, compared, agreed = [], 0, 0
    for task in ("novel_adj", "visual_manipulation", "rearrange"):
        for seed in range(12):
            env, api = episode(task, seed=seed, perceptor=BoxesOnly())
            truth = ProgramAPI(env, GT)
            gt_h = {round(o.x, 2): o.height for o in truth.all_objects()}
            for o in api.all_objects():
                ratios.append(o.height / min(gt_h.items(), key=lambda kv: abs(kv[0] - o.x))[1])
            if task != "novel_adj" or env.episode.params["meaning"] not in ("taller", "shorter"):
                continue
            for k in (1, 2, 3):
                compared += 1
                agreed += (api.prompt_compare(f"demo_a{k}", f"demo_b{k}")
                           == truth.prompt_compare(f"demo_a{k}", f"demo_b{k}"))
    assert compared >= 9 and agreed == compared, (agreed, compared)
    r = np.array(ratios)
    assert len(r) >= 100 and np.all(np.abs(r - 1) <= 0.25), (len(r), r.min(), r.max())
    assert 1.0 <= np.median(r) <= 1.1, np.median(r)  # a few % high: the top face's perspective


def test_select_by_shape_takes_the_top_view_twins_along_for_a_pixel_perceptor(episode):
    """From above a block and a shorter block look alike, so for a perceptor reading pixels either
    shape word selects both; under the ground truth the words stay apart."""
    env, api = episode("visual_manipulation", seed=0, perceptor=ClassicalPerceptor())
    truth = ProgramAPI(env, GT)
    objs = [o._replace(shape=s, name=f"red {s}") for o, s in zip(truth.all_objects(), ("block", "shorter block"),
                                                                 strict=False)]
    assert len(objs) == 2
    for a in (api, truth):
        a.all_objects = lambda objs=objs: list(objs)
    assert [o.shape for o in api.select(shape="shorter block")] == ["block", "shorter block"]
    assert [o.shape for o in api.select(shape="block")] == ["block", "shorter block"]
    assert [o.shape for o in truth.select(shape="block")] == ["block"]
    assert api.select(shape="heart") == []
