"""Drag one end of the named rope (or the other end, once one is at a corner) to the named corner of the square."""
INSTRUCTION = "put one end of the {colour} rope at the {corner} corner"
TASKS = ["align_rope"]

LINE = 0.004  # m: half the width of the square's lines (a corner is the middle of its lines' ends)
AXES = {"top": (1, 0), "bottom": (-1, 0), "left": (0, 1), "right": (0, -1)}


def corners(square):
    h = min(size(square)[:2]) / 2 - LINE
    return [local_point(square, u * h, v * h) for u, v in ((1, 1), (1, -1), (-1, 1), (-1, -1))]


def named_corner(square, words):
    dx = sum(AXES[w][0] for w in words if w in AXES)
    dy = sum(AXES[w][1] for w in words if w in AXES)
    return max(corners(square), key=lambda c: (c[0] - square.x) * dx + (c[1] - square.y) * dy)


def main():
    text = get_prompt().lower().rstrip(".")
    head, sep, tail = text.partition(" rope")
    colour = head.split(" ")[-1]
    words = tail.partition(" corner")[0].split(" ")
    # "the rope" names no colour: then any rope (a scene has one); a named colour must match
    beads = [b for b in select(texture=None if colour in ("the", "a") else colour) if b.shape == "bead"]
    squares = locate("three-sided square")
    if not beads or not squares or not any(w in AXES for w in words):
        return "no " + colour + " rope, square or corner to go by"
    square = squares[0]
    goal = named_corner(square, words)
    rope = chain(beads[0])
    ends = [rope[0], rope[-1]]
    if "other end" in text:
        # one end holds another corner (the one an earlier sub-instruction named), the other serves this one.
        # Which end does which: the pairing nearer to done. Move the end farther from its corner: the free end
        # at first; on a retry, the end the last drag pulled off its corner, not the one already at the goal
        rest = [c for c in corners(square) if distance(c, goal) > 0.05]
        home = [min(rest, key=lambda c: distance(e, c)) for e in ends]
        pairs = [(distance(ends[i], goal), distance(ends[1 - i], home[1 - i]), i) for i in (0, 1)]
        to_goal, to_home, i = min(pairs, key=lambda p: p[0] + p[1])
        if to_goal >= to_home:
            mover, fixed = ends[i], ends[1 - i]
        else:
            mover, fixed, goal = ends[1 - i], ends[i], home[1 - i]
        # a rope shorter than the side cannot reach both corners: stop short of this one by half the
        # difference (the other half pulls the fixed end along the side), so both ends stay near theirs
        length = sum(distance(rope[k], rope[k + 1]) for k in range(len(rope) - 1))
        gap = distance(fixed, goal)
        if gap > length:
            t = 1 - (gap - length) / 2 / gap
            goal = (fixed.x + (goal[0] - fixed.x) * t, fixed.y + (goal[1] - fixed.y) * t)
    else:
        mover = min(ends, key=lambda e: distance(e, goal))
    pick_place(mover, goal)


# ruff: noqa: F821
