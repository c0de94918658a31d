"""Lay the named rope straight along the named side of the square, one bead at a time, its ends first."""
INSTRUCTION = "straighten the {colour} rope along the {side} side of the square"
TASKS = ["align_rope"]

LINE = 0.004  # m: half the width of the square's lines
AXES = {"top": (1, 0), "bottom": (-1, 0), "left": (0, 1), "right": (0, -1)}
TOLERANCE = 0.008  # m: a bead this close to its spot on the side is in place
TAUT = 0.004  # m beyond its spot the far end goes, which pulls the rope straight
MAX_DRAGS = 12


def segment_distance(p, a, b):
    ux, uy = b[0] - a[0], b[1] - a[1]
    t = max(0.0, min(1.0, ((p[0] - a[0]) * ux + (p[1] - a[1]) * uy) / (ux * ux + uy * uy)))
    return distance(p, (a[0] + t * ux, a[1] + t * uy))


def main():
    text = get_prompt().lower().rstrip(".")
    colour = text.partition(" rope")[0].split(" ")[-1]
    side = [w for w in text.partition(" side")[0].split(" ") if w in AXES]
    # "the rope" names no colour: then any rope (a scene has one); a named colour must match
    beads = [b for b in select(texture=None if colour in ("the", "a") else colour) if b.shape == "bead"]
    squares = locate("three-sided square")
    if not beads or not squares or not side:
        return "no " + colour + " rope, square or side to go by"
    square = squares[0]
    h = min(size(square)[:2]) / 2 - LINE
    dx, dy = AXES[side[0]]
    corners = [local_point(square, u * h, v * h) for u, v in ((1, 1), (1, -1), (-1, 1), (-1, -1))]
    corners = sorted(corners, key=lambda c: -((c[0] - square.x) * dx + (c[1] - square.y) * dy))[:2]
    rope = chain(beads[0])
    a, b = corners
    if distance(rope[0], b) + distance(rope[-1], a) < distance(rope[0], a) + distance(rope[-1], b):
        a, b = b, a
    length = sum(distance(rope[k], rope[k + 1]) for k in range(len(rope) - 1))
    side_len = distance(a, b)
    step = min(length, side_len) / (len(rope) - 1)
    inset = max(0.0, (side_len - length) / 2)
    ux, uy = (b[0] - a[0]) / side_len, (b[1] - a[1]) / side_len
    spots = [(a[0] + ux * (inset + k * step), a[1] + uy * (inset + k * step)) for k in range(len(rope))]
    last = len(rope) - 1
    tried = None  # (bead, its error) of the last drag: a drag that did not bring that bead 2 mm nearer is stuck
    for attempt in range(MAX_DRAGS):  # noqa: B007 - a bounded number of drags
        rope = chain(rope[0])
        if all(segment_distance((p.x, p.y), a, b) < TOLERANCE for p in rope):
            return
        err = [distance(p, s) for p, s in zip(rope, spots, strict=True)]
        # the ends first (they hold the rope along the side), the one farther off first; then the bead
        # farthest from its spot. A stuck bead (held by the rest of the rope) gives way to the next one
        order = sorted((j for j in (0, last) if err[j] > TOLERANCE), key=lambda j: -err[j])
        order += sorted((j for j in range(len(rope)) if j not in order), key=lambda j: -err[j])
        if tried is not None and err[tried[0]] > tried[1] - 0.002 and len(order) > 1 and order[0] == tried[0]:
            order = order[1:]
        k = order[0]
        tried = (k, err[k])
        x, y = spots[k]
        if k == last:
            x, y = x + ux * TAUT, y + uy * TAUT
        pick_place(rope[k], (x, y))


# ruff: noqa: F821
