"""How far an object turned in place between two top-camera frames, from the pixels alone.

The captioner writes "rotate the dark red L-shaped block 90 degrees" for the rotate and twist tasks,
and an angle is the one thing in those sentences its decoder cannot copy from the tower's tags: it
wrote the angle itself and got none of the 10 held-out rotations right (README, "Models"). This
module is the measurement a copy pointer for the angle (like ``[REG]`` for the table region) would
read: the object's silhouette in the frame before (``before``) turned by each candidate angle and
laid over its silhouette after (``after``), the best overlap wins.

1. What moved: the largest blob of pixels that changed by more than ``change_threshold`` (sum over
   R, G, B; an opening drops the codec's speckle).
2. The object: the pixels around that blob that differ from the table (the frame's median colour)
   by more than ``object_threshold``, the connected component nearest the blob's centre, in a
   window of ``2 * half`` pixels in each frame.
3. The angle: each silhouette centred on its own centroid (so a small slide does not matter); the
   ``candidates`` angle whose rotation of the before-silhouette has the highest IoU with the
   after-silhouette. Angles are counter-clockwise as the top camera shows them, the convention of
   the sub-instructions (:mod:`pipelines.datasets.subgoals`: "... 30 degrees clockwise" when negative).

A shape with a symmetry (a square block) gives tied angles; the rotate task only turns asymmetric
shapes. :func:`snap_angle` rounds an estimate to the angles a vocabulary knows (those the training
sub-instructions say). Measured on the demos (``python -m pipelines.bench rotation``,
``reports/bench/rotation.json``).

Example:
    >>> import numpy as np
    >>> before = np.full((64, 64, 3), 200, np.uint8); before[20:44, 28:34] = (150, 20, 20)  # a bar ...
    >>> before[38:44, 28:44] = (150, 20, 20)                                                # ... with a foot: an L
    >>> after = np.rot90(before).copy()                                                     # turned 90 degrees ccw
    >>> est = estimate_rotation(before, after)
    >>> est.degrees, est.iou > 0.7  # the interpolation of sub-pixel shifts and turns keeps it below 1
    (90, True)
    >>> snap_angle(85, [30, 60, 90, 120, 150]), snap_angle(-170, [30, 60, 90, 120, 150, -90]), snap_angle(7, [])
    (90, 150, 7)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

#: every 5 degrees, as the sub-instructions round them, one full turn (-175 .. 180)
DEFAULT_CANDIDATES: tuple[int, ...] = tuple(range(-175, 181, 5))


@dataclass(frozen=True)
class RotationEstimate:
    """An in-place turn seen from the top camera."""

    degrees: int                   # counter-clockwise in the image, one of the candidates
    iou: float                     # overlap of the turned before-silhouette with the after one (0..1)
    centre: tuple[float, float]    # (row, col) of the changed blob, pixels
    changed_pixels: int            # size of that blob


def _check_frames(before: np.ndarray, after: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a, z = np.asarray(before), np.asarray(after)
    if a.shape != z.shape or a.ndim != 3 or a.shape[-1] != 3:
        raise ValueError(f"estimate_rotation needs two (H, W, 3) frames of one size, got {a.shape} and {z.shape}")
    return a.astype(np.float32), z.astype(np.float32)


def _component_near(mask: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """The connected component of ``mask`` nearest ``centre`` (ties: the larger)."""
    from scipy import ndimage

    lab, n = ndimage.label(ndimage.binary_dilation(mask))   # thin strokes the codec broke stay one object
    lab = lab * mask
    if n == 0:
        return mask
    idx = range(1, n + 1)
    sizes = np.asarray(ndimage.sum(mask, lab, idx))
    cents = np.asarray(ndimage.center_of_mass(mask, lab, idx), dtype=float).reshape(n, 2)
    cents[sizes == 0] = 1e6  # a label whose pixels were all dilation
    dist = np.hypot(*(cents - centre).T)
    return lab == 1 + int(np.argmin(dist - 0.02 * sizes))


def estimate_rotation(before: np.ndarray, after: np.ndarray, candidates: Sequence[int] = DEFAULT_CANDIDATES,
                      half: int = 16, change_threshold: float = 40.0, object_threshold: float = 60.0,
                      min_pixels: int = 5) -> RotationEstimate | None:
    """The angle (degrees, counter-clockwise in the image) the object that changed between ``before`` and
    ``after`` (two (H, W, 3) uint8 frames of one camera) turned by, or None when nothing changed or no
    object silhouette of ``min_pixels`` pixels is found (see the module docstring for the steps)."""
    from scipy import ndimage

    if not candidates:
        raise ValueError("estimate_rotation needs at least one candidate angle")
    if half < 4:
        raise ValueError(f"estimate_rotation: half (the window's half size in pixels) must be >= 4, got {half}")
    a, z = _check_frames(before, after)
    changed = ndimage.binary_opening(np.abs(a - z).sum(-1) > change_threshold)
    blobs, n = ndimage.label(ndimage.binary_dilation(changed, iterations=2))
    if n == 0:
        return None
    sizes = np.asarray(ndimage.sum(changed, blobs, range(1, n + 1)))
    big = 1 + int(np.argmax(sizes))
    cy, cx = (float(v) for v in ndimage.center_of_mass(blobs == big))
    table = np.median(a.reshape(-1, 3), axis=0)
    r0, c0 = int(round(cy)), int(round(cx))

    def window(img: np.ndarray) -> np.ndarray:   # 2 half x 2 half around the blob, the frame's edge repeated
        p = np.pad(img, ((half, half), (half, half)) + ((0, 0),) * (img.ndim - 2), mode="edge")
        return p[r0:r0 + 2 * half, c0:c0 + 2 * half]

    mid = np.array([half, half], dtype=float)
    sil = []
    for img in (a, z):
        m = _component_near(window(np.abs(img - table).sum(-1) > object_threshold), mid)
        if m.sum() < min_pixels:
            return None
        shift = mid - np.asarray(ndimage.center_of_mass(m))
        sil.append(ndimage.shift(m.astype(np.float32), shift, order=1))
    sa, sz = sil
    best, best_iou = int(candidates[0]), -1.0
    for deg in candidates:
        r = ndimage.rotate(sa, float(deg), reshape=False, order=1)
        iou = float(np.minimum(r, sz).sum() / (np.maximum(r, sz).sum() + 1e-6))
        if iou > best_iou + 1e-9:
            best, best_iou = int(deg), iou
    return RotationEstimate(best, round(best_iou, 4), (round(cy, 2), round(cx, 2)), int(sizes[big - 1]))


def angle_distance(a: float, b: float) -> float:
    """Smallest difference between two angles in degrees (0..180).

    >>> angle_distance(170, -170), angle_distance(30, 90)
    (20.0, 60.0)
    """
    d = abs(float(a) - float(b)) % 360.0
    return min(d, 360.0 - d)


def snap_angle(degrees: int, allowed: Sequence[int]) -> int:
    """The angle of ``allowed`` nearest ``degrees`` on the circle (``degrees`` itself when ``allowed`` is empty;
    ties: the first of ``allowed``)."""
    if not allowed:
        return int(degrees)
    return int(min(allowed, key=lambda v: angle_distance(degrees, v)))
