"""Plain colours read from the pixels on real MuJoCo renders: the object that moved between two top-camera frames
and what it now rests on, a disk lifted off one stack onto another of the same colour (the uncovered background
must not win), through the demos' h264 codec too; nothing changed or no palette gives None; bad input is named."""

import numpy as np
import pytest

from pipelines.models.captioner import suite_texture_names
from pipelines.models.demo_clips import slot_colours
from pipelines.sim import ObjectInstance, World, WorldConfig
from pipelines.sim.textures import TEXTURES
from pipelines.tasks.suite import load_suite
from pipelines.train_captioner import resolve_palette

PALETTE = resolve_palette("plain")


def _moved(objects: list[ObjectInstance], index: int, to: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    """Top frames (before, after) of a scene whose object ``index`` is moved to ``to`` (x, y, z)."""
    w = World(objects, WorldConfig())
    try:
        w.settle()
        before = w.render("top").copy()
        _, _, _, yaw = w.pose(index)
        w.set_pose(index, *to, yaw)
        w.settle()
        return before, w.render("top").copy()
    finally:
        w.close()


def test_a_block_put_into_a_bowl_names_both():
    before, after = _moved([ObjectInstance("block", "red", x=0.45, y=0.15),
                            ObjectInstance("bowl", "yellow", x=0.6, y=-0.1),
                            ObjectInstance("block", "blue", x=0.4, y=-0.2)], 0, (0.6, -0.1, 0.05))
    got = slot_colours(before, after, PALETTE)
    assert (got.moved, got.base) == ("red", "yellow"), got


def test_a_disk_moved_between_two_stacks_of_one_colour_is_named_not_the_stacks():
    """The small red disk leaves a large blue disk for another large blue one: blue is uncovered where it
    was and covered where it went, as many pixels as red shows; the blue continuing around both changes
    tells the background from the object."""
    before, after = _moved([ObjectInstance("disk", "blue", x=0.5, y=0.15, scale=1.5),
                            ObjectInstance("disk", "blue", x=0.5, y=-0.15, scale=1.5),
                            ObjectInstance("disk", "red", x=0.5, y=0.15, z=0.03)], 2, (0.5, -0.15, 0.03))
    got = slot_colours(before, after, PALETTE)
    assert got.moved == "red", got


def test_through_the_demo_codec_and_none_when_nothing_is_found():
    from pipelines.bench import codec_roundtrip

    before, after = _moved([ObjectInstance("block", "green", x=0.45, y=0.15),
                            ObjectInstance("bowl", "gray", x=0.6, y=-0.1)], 0, (0.6, -0.1, 0.05))
    frames, _ = codec_roundtrip(np.stack([before, after]), 18, "yuv444p")
    got = slot_colours(frames[0], frames[1], PALETTE)
    assert (got.moved, got.base) == ("green", "gray"), got
    assert slot_colours(before, before.copy(), PALETTE) is None                  # nothing changed
    assert slot_colours(before, after, {}) is None                               # no palette
    assert slot_colours(before, after, {"pink": PALETTE["pink"]}).moved is None  # no such colour in view
    with pytest.raises(ValueError, match=r"slot_colours needs two \(H, W, 3\) frames"):
        slot_colours(before, after[:64], PALETTE)


def test_the_palette_and_the_suite_colours():
    assert PALETTE["red"] == list(TEXTURES["red"].colours[0]) and "red swirl" not in PALETTE
    colours = suite_texture_names(load_suite("ravens"))
    assert set(colours) >= {"red", "blue", "orange", "white"} and set(colours) <= set(PALETTE)
    assert not set(suite_texture_names(load_suite("vima"))) <= set(PALETTE)  # patterns: the pixels stay off
    with pytest.raises(ValueError, match="palette must be plain"):
        resolve_palette("pastel")
