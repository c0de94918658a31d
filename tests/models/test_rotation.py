"""The pixel rotation estimate on real MuJoCo renders: a known yaw turn of an asymmetric object is read back
from two top-camera frames, through the demos' h264 codec too; nothing changed gives None; bad input names itself."""

import math

import numpy as np
import pytest

from pipelines.models.demo_clips import angle_distance, estimate_rotation, snap_angle
from pipelines.sim import ObjectInstance, World, WorldConfig


def _turned(shape: str, degrees: float, slide: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Top frames (before, after) of a scene whose first object turns by ``degrees`` (and slides ``slide`` m)."""
    w = World([ObjectInstance(shape, "red", x=0.5, y=0.05, yaw=0.4),
               ObjectInstance("letter_a", "blue", x=0.4, y=-0.15),     # a bystander that stays put
               ObjectInstance("bowl", "green", x=0.62, y=-0.1)], WorldConfig())
    try:
        w.settle()
        before = w.render("top").copy()
        x, y, _, yaw = w.pose(0)
        w.set_pose(0, x + slide, y, yaw + math.radians(degrees))
        return before, w.render("top").copy()
    finally:
        w.close()


@pytest.mark.parametrize("shape,degrees", [("l_shaped_block", 30), ("l_shaped_block", 90), ("letter_r", 150),
                                           ("letter_t", -60), ("letter_r", 120)])
def test_a_known_turn_is_read_back(shape, degrees):
    est = estimate_rotation(*_turned(shape, degrees))
    assert est is not None
    assert angle_distance(est.degrees, degrees) <= 10, (shape, degrees, est)
    assert est.iou > 0.5


def test_a_turn_with_a_slide_and_the_demo_codec():
    from pipelines.bench import codec_roundtrip

    before, after = _turned("l_shaped_block", 120, slide=0.01)
    frames, _ = codec_roundtrip(np.stack([before, after]), 18, "yuv444p")
    est = estimate_rotation(frames[0], frames[1])
    assert est is not None and angle_distance(est.degrees, 120) <= 10, est
    assert snap_angle(est.degrees, [30, 60, 90, 120, 150]) == 120


def test_nothing_changed_is_none_and_bad_input_is_named():
    before, _ = _turned("letter_r", 0)
    assert estimate_rotation(before, before.copy()) is None
    with pytest.raises(ValueError, match=r"estimate_rotation needs two \(H, W, 3\) frames"):
        estimate_rotation(before, before[:64])
    with pytest.raises(ValueError, match="at least one candidate"):
        estimate_rotation(before, before, candidates=[])
    with pytest.raises(ValueError, match="half"):
        estimate_rotation(before, before, half=2)


def test_circular_angles():
    assert angle_distance(-175, 180) == 5
    assert snap_angle(175, [30, -170, 150]) == -170
    assert snap_angle(-89, [90, -90]) == -90
