"""Made-up nouns name objects and a made-up adjective is learned from demo pairs; move the one they pick out."""
INSTRUCTION = (
    "This is a {noun1} {obj1}. This is a {noun2} {obj2}. {demo_a1} is {adj} than {demo_b1}. {demo_a2} is "
    "{adj} than {demo_b2}. {demo_a3} is {adj} than {demo_b3}. Put the {adv}{adj} {noun1} into the "
    "{noun2}."
)
TASKS = ["novel_adj_and_noun"]

OPPOSITE = {"taller": "shorter", "shorter": "taller", "lighter": "darker", "darker": "lighter"}


def main():
    text = get_prompt()
    nouns = {}
    for sentence in text.split("."):
        words = sentence.split()
        if len(words) == 5 and words[0] == "This" and words[4].startswith("{"):
            nouns[words[3]] = words[4].strip("{}")
    meanings = [prompt_compare("demo_a" + str(k), "demo_b" + str(k)) for k in (1, 2, 3)]
    meaning = max(meanings, key=meanings.count)  # a tie: the first demo pair's reading
    command = text.split("Put the ")[-1].rstrip(". ")
    words = command.split()
    if words[0] == "less":
        meaning = OPPOSITE[meaning]
        words = words[1:]
    dragged_noun, base_noun = words[1], words[-1]
    base = get_prompt_object(nouns[base_noun])
    shape = prompt_object_info(nouns[dragged_noun]).shape
    candidates = [o for o in select(shape=shape) if o.id != base.id]
    if not candidates:
        return "no candidate"
    if meaning == "taller":
        target = max(candidates, key=lambda o: o.height)
    elif meaning == "shorter":
        target = min(candidates, key=lambda o: o.height)
    elif meaning == "lighter":
        target = max(candidates, key=lambda o: brightness(o))
    else:
        target = min(candidates, key=lambda o: brightness(o))
    pick_place(target, base)


# ruff: noqa: F821
