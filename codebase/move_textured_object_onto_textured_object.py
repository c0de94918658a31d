"""Objects named only by their textures: select the object of one texture and put it onto the object of another."""
INSTRUCTION = "Put the {dragged_texture} object into the {base_texture} object."
TASKS = ["scene_understanding"]


def named_in_order(text, names):
    """The names that occur in text as whole phrases, in the order they appear (a longer name wins
    over one it contains: "dark red" before "red"); works whatever the sentence around them says."""
    text = " " + " ".join(text.lower().replace(".", " ").replace(",", " ").split()) + " "
    found = []
    for name in sorted(set(names), key=lambda n: (-len(n), n)):
        key = " " + name.lower() + " "
        k = text.find(key)
        while k >= 0:
            found.append((k, name))
            text = text[:k + 1] + "#" * (len(key) - 2) + text[k + len(key) - 1:]
            k = text.find(key)
    return [name for pos, name in sorted(found)]


def main():
    named = named_in_order(get_prompt(), [o.texture for o in all_objects() if o.texture])
    if len(named) < 2:
        return "the instruction does not name two textures on the table"
    dragged = select(texture=named[0])
    base = select(texture=named[1])
    if len(dragged) != 1 or len(base) != 1:
        return "ambiguous textures"
    pick_place(dragged[0], base[0])


# ruff: noqa: F821
