"""Learn a made-up adjective (taller/shorter/lighter/darker) from demo pairs, then move what it picks out."""
INSTRUCTION = (
    "{demo_a1} is {adj} than {demo_b1}. {demo_a2} is {adj} than {demo_b2}. {demo_a3} is {adj} than "
    "{demo_b3}. Put the {adv}{adj} {dragged} into the {base}."
)
TASKS = ["novel_adj"]

OPPOSITE = {"taller": "shorter", "shorter": "taller", "lighter": "darker", "darker": "lighter"}


def pick_by(meaning, candidates):
    if meaning == "taller":
        return max(candidates, key=lambda o: o.height)
    if meaning == "shorter":
        return min(candidates, key=lambda o: o.height)
    if meaning == "lighter":
        return max(candidates, key=lambda o: brightness(o))
    return min(candidates, key=lambda o: brightness(o))


def main():
    meanings = [prompt_compare("demo_a" + str(k), "demo_b" + str(k)) for k in (1, 2, 3)]
    meaning = max(meanings, key=meanings.count)  # a tie: the first demo pair's reading
    command = get_prompt().split("Put the ")[-1]
    if command.startswith("less "):
        meaning = OPPOSITE[meaning]
    base = get_prompt_object("base")
    kind = prompt_object_info("dragged")
    candidates = [o for o in select(shape=kind.shape) if o.id != base.id]
    if not candidates:
        return "no object of that shape"
    pick_place(pick_by(meaning, candidates), base)


# ruff: noqa: F821
