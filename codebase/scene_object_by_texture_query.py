"""Resolve texture-only references with texture queries over the objects the scene image shows."""
INSTRUCTION = "Put the {dragged_texture} object in {scene} into the {base_texture} object."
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
    in_scene = {obj.id: obj for obj, pose in get_prompt_scene("scene")}
    named = named_in_order(get_prompt(), [o.texture for o in in_scene.values() if o.texture])
    if len(named) < 2:
        return "the instruction does not name two textures of the scene"
    dragged = [o for o in locate(named[0] + " objects") if o.id in in_scene]
    base = [o for o in locate(named[1] + " objects") if o.id in in_scene]
    if dragged and base:
        pick_place(dragged[0], base[0])


# ruff: noqa: F821
