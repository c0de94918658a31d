"""Grounding a demonstration's captions in the episode (pipelines.planning.grounding) and in the loop."""

from __future__ import annotations

import gymnasium as gym
import pytest

import pipelines.tasks  # noqa: F401  (registers the envs)
from pipelines.planning.grounding import chunks, ground


def test_pyramid_colours_map_by_role_and_swaps_stay_swaps():
    demo = ("build a pyramid on the stand: the blue, cyan and green blocks on the bottom row from left to right, "
            "the yellow and brown blocks in the middle row and the red block on top")
    here = ("build a pyramid on the stand: the red, cyan and blue blocks on the bottom row from left to right, "
            "the brown and yellow blocks in the middle row and the green block on top")
    caps = ["put the blue block on the left of the stand", "put the green block on the right of the stand",
            "put the yellow block on the blue and cyan blocks", "put the red block on the yellow and brown blocks"]
    g = ground(caps, demo, here)
    assert g.aligned and not g.dropped
    assert g.sub_instructions == ["put the red block on the left of the stand",
                                  "put the blue block on the right of the stand",
                                  "put the brown block on the red and cyan blocks",
                                  "put the green block on the brown and yellow blocks"]


def test_hanoi_completes_the_third_peg_and_drops_the_demonstrations_disk_colours():
    caps = ["move the small red disk to the right peg", "move the medium cyan disk to the middle peg",
            "move the small red disk to the middle peg", "move the large green disk to the right peg"]
    g = ground(caps, "move the tower from the left peg to the right peg",
               "move the tower from the middle peg to the left peg")
    # left -> middle and right -> left from the instructions; middle -> right is the one peg left
    assert g.sub_instructions == ["move the small disk to the left peg", "move the medium disk to the right peg",
                                  "move the small disk to the right peg", "move the large disk to the left peg"]
    assert g.dropped == ["cyan", "green", "red"]
    assert g.mapping["place: middle"] == "right"


def test_the_side_shared_by_two_corners_follows_them():
    caps = ["put one end of the cyan rope at the bottom left corner",
            "put the other end of the cyan rope at the bottom right corner",
            "straighten the cyan rope along the bottom side of the square"]
    g = ground(caps, "align the rope from the bottom left corner to the bottom right corner of the square",
               "align the rope from the top left corner to the bottom left corner of the square")
    assert g.sub_instructions == ["put one end of the rope at the top left corner",
                                  "put the other end of the rope at the bottom left corner",
                                  "straighten the rope along the left side of the square"]


def test_a_misnamed_corner_or_side_snaps_to_the_one_the_captions_miss():
    demo = "align the rope from the bottom left corner to the bottom right corner of the square"
    here = "align the rope from the top left corner to the bottom left corner of the square"
    # the captioner said "top right" for the demonstration's "bottom right" and "right" for its "bottom" side
    caps = ["put one end of the cyan rope at the bottom left corner",
            "put the other end of the cyan rope at the top right corner",
            "straighten the cyan rope along the right side of the square"]
    g = ground(caps, demo, here)
    assert g.sub_instructions == ["put one end of the rope at the top left corner",
                                  "put the other end of the rope at the bottom left corner",
                                  "straighten the rope along the left side of the square"]
    assert g.snapped == ["right", "top right"]
    # two misnamed corners, or one said twice: which is which is not known, so they stay as they are
    caps2 = ["put one end of the rope at the top left corner", "put the other end of the rope at the top right corner"]
    assert ground(caps2, demo, here).sub_instructions == caps2
    caps3 = ["put one end of the rope at the bottom left corner",
             "put the other end of the rope at the bottom left corner"]
    assert ground(caps3, demo, here).sub_instructions == ["put one end of the rope at the top left corner",
                                                          "put the other end of the rope at the top left corner"]


def test_multiword_names_and_plurals_and_unknown_shapes():
    g = ground(["put the gray letter E in the brown box"], "pack the letter E in the brown box",
               "pack the L-shaped block in the brown box")
    assert g.sub_instructions == ["put the L-shaped block in the brown box"]
    # "block" / "blocks" is the same template word; the bowl colour maps, the block colour too
    g = ground(["put the brown block in the green bowl"] * 3, "put the brown blocks in a green bowl",
               "put the red block in a dark purple bowl")
    assert g.aligned and g.sub_instructions == ["put the red block in the dark purple bowl"] * 3
    assert chunks("the dark purple bowl")[1] == ("colour", "dark purple")


@pytest.mark.parametrize("demo, here", [
    ("move the tower from the left peg to the right peg", "stack the blocks into a tower"),  # other words
    ("put the red block in a blue bowl", "put the red block in a bowl"),                    # other entity count
    ("put the red block in the red bowl", "put the blue block in the green bowl"),          # red stands for two
    (None, "put the red block in a blue bowl"),                                             # no instruction
])
def test_instructions_without_a_shared_template_leave_the_captions_alone(demo, here):
    caps = ["put the red block in the blue bowl"]
    g = ground(caps, demo, here)
    assert not g.aligned and g.reason and g.sub_instructions == caps and not g.mapping


def test_identical_instructions_keep_named_colours_and_drop_the_others():
    same = "push the pile of gray blocks into the yellow square"
    g = ground(["push the gray blocks into the yellow zone", "put one end of the cyan rope at the left"], same, same)
    assert g.sub_instructions == ["push the gray blocks into the yellow zone", "put one end of the rope at the left"]
    assert g.dropped == ["cyan"]


def _agent(captioner: dict, ground_flag: bool = True):
    from pipelines.agents.multireact import MultiReActAgent

    return MultiReActAgent(name="t", actor={"kind": "cap"}, captioner=captioner, reward={"kind": "none"},
                           demo={"seed_offset": 60000, "test_seed_start": 100000}, retries=0, max_steps=20,
                           ground=ground_flag)


@pytest.mark.parametrize("task, seed", [("towers_of_hanoi", 100001), ("put_block_in_bowl", 100000)])
def test_the_loop_grounds_a_perfect_demonstration_and_solves_the_episode(task, seed):
    env = gym.make(f"ravens/{task}-v0", level="seen").unwrapped
    try:
        obs, info = env.reset(seed=seed)
        demo = _agent({"kind": "demonstration"}).demo.demonstration(env)
        mine = [g["text"] for g in env.episode.subgoals]
        assert demo.instruction != env.episode.prompt and list(demo.sub_instructions) != mine  # another seed
        agent = _agent({"kind": "demonstration"})
        res = agent.run_episode(env, obs, info)
        assert res.outcome == "success" and res.score == 1.0
        cap = res.trace[0]
        assert cap["tool"] == "video_captioning" and demo.instruction in cap["observation"]
        assert "In this episode:" in cap["observation"]
        assert "grounding" in agent.describe() and agent.describe()["grounding"].startswith("the demonstration's")

        obs, info = env.reset(seed=seed)  # the same captions as written name the demonstration's objects
        res = _agent({"kind": "demonstration"}, ground_flag=False).run_episode(env, obs, info)
        assert res.score < 1.0 and "In this episode:" not in res.trace[0]["observation"]
    finally:
        env.close()


def test_the_loop_rejects_a_non_boolean_ground():
    with pytest.raises(ValueError, match="ground must be true or false"):
        _agent({"kind": "demonstration"}, ground_flag="yes")  # type: ignore[arg-type]


def test_a_misnamed_pickable_shape_snaps_to_the_one_the_instruction_names():
    """The demonstration moves what its instruction names: with one pickable shape named, a caption's other
    pickable shape is that one misnamed and becomes its image (plural kept); with several named, or a
    non-pickable shape (the box, the zone), nothing snaps."""
    g = ground(["put the gray letter V in the brown box"], "pack the cross in the brown box",
               "pack the letter E in the brown box")
    assert g.sub_instructions == ["put the letter E in the brown box"] and g.snapped == ["letter V"]
    g = ground(["push the green hearts into the blue zone"], "push the pile of green blocks into the blue square",
               "push the pile of red blocks into the cyan square")
    assert g.sub_instructions == ["push the red blocks into the cyan zone"] and g.snapped == ["hearts"]
    g = ground(["put the red block in the green bowl"], "put the red blocks in a green bowl",
               "put the blue blocks in a gray bowl")
    assert g.sub_instructions == ["put the blue block in the gray bowl"] and g.snapped == []
    two = ground(["put the heart in the box"], "put the cross and the ring in the box",
                 "put the star and the flower in the box")
    assert two.sub_instructions == ["put the heart in the box"] and two.snapped == []
    assert ground(["put the heart in the box"], "pack a shape in the box", "pack a shape in the box").snapped == []


def test_a_misnamed_colour_snaps_to_the_one_the_instruction_names_and_no_caption_does():
    """The demonstration's zone was the instruction's blue square; a caption calling it yellow names a colour
    the mapping does not know while blue goes unsaid, so yellow is blue misnamed and becomes blue's image.
    Two unknown colours, or none of the instruction's colours left unsaid, and the colour is dropped."""
    demo = "push the pile of cyan blocks into the blue square"
    here = "push the pile of red blocks into the green square"
    g = ground(["push the cyan blocks into the yellow zone"], demo, here)
    assert g.sub_instructions == ["push the red blocks into the green zone"] and g.snapped == ["yellow"]
    assert not g.dropped
    g = ground(["push the gray blocks into the yellow zone"], demo, here)  # two unknown: which is which?
    assert g.sub_instructions == ["push the blocks into the zone"] and g.dropped == ["gray", "yellow"]
    g = ground(["push the cyan zone"], demo, here)  # blue unsaid, but nothing unknown (nor one colour for two)
    assert g.sub_instructions == ["push the red zone"] and not g.snapped
    g = ground(["push the cyan blocks into the blue zone", "then the yellow one"], demo, here)  # nothing unsaid
    assert g.sub_instructions[1] == "then the one" and g.dropped == ["yellow"]


def test_a_patterned_colour_is_the_instructions_colour_it_starts_with():
    """The tower names a plain green block with the vima texture nearest to it ("green polka dot"): a pattern
    whose first word is a colour the instruction names is that colour; then the zone's unknown red snaps to the
    unsaid blue. A pattern of two colours, or of one the instruction does not name, is dropped as before."""
    demo = "push the pile of green blocks into the blue square"
    here = "push the pile of purple blocks into the white square"
    g = ground(["push the green polka dot blocks into the red zone"], demo, here)
    assert g.sub_instructions == ["push the purple blocks into the white zone"]
    assert g.snapped == ["green polka dot", "red"] and not g.dropped
    g = ground(["push the red and yellow stripe blocks into the green zone"],          # two colours in it
               "push the pile of red blocks into the blue square", here)
    assert g.sub_instructions == ["push the blocks into the zone"]
    assert g.dropped == ["green", "red and yellow stripe"] and not g.snapped
    g = ground(["push the yellow swirl blocks into the orange zone"], demo, here)      # yellow: not named
    assert g.sub_instructions == ["push the blocks into the zone"] and g.dropped == ["orange", "yellow swirl"]


def test_one_colour_for_two_things_gives_the_other_thing_the_unsaid_colour():
    """"the yellow blocks into the yellow zone" of "the yellow blocks into the gray square": the instruction gives
    yellow to the blocks and gray goes unsaid, so the zone is gray's image. Nothing unsaid, the colour given once,
    or a colour the instruction binds to a list ("the blue, cyan and green blocks") and nothing is rebound."""
    demo = "push the pile of yellow blocks into the gray square"
    here = "push the pile of green blocks into the cyan square"
    g = ground(["push the yellow blocks into the yellow zone"], demo, here)
    assert g.sub_instructions == ["push the green blocks into the cyan zone"] and g.snapped == ["yellow"]
    g = ground(["push the yellow blocks into the yellow zone", "the gray one"], demo, here)    # gray is said
    assert g.sub_instructions[0] == "push the green blocks into the green zone" and not g.snapped
    g = ground(["push the yellow zone"], demo, here)                                           # given once
    assert g.sub_instructions == ["push the green zone"]
    pyramid = "stack the {}, cyan and green blocks in a pyramid"
    g = ground(["put the blue block on the table", "put the cyan block beside the blue block"],
               pyramid.format("blue"), pyramid.format("red"))
    assert g.sub_instructions == ["put the red block on the table", "put the cyan block beside the red block"]
    assert not g.snapped
