# The `ravens` suite: CLIPort's long-horizon tasks (the MultiReAct paper's benchmark) in our MuJoCo
# world, scored with partial credit (benchmark.md, "Suite `ravens`"). Hydra composes this file under
# `suite` (`suite=ravens`); pipelines.tasks.ravens.build_levels reads it. Its split schema is
# CLIPort's: `seen` uses the training colours, `unseen` the evaluation colours (orange, purple,
# pink and white never appear in training) and shapes held out of the seen split.
name: ravens
splits:
  seen:
    description: CLIPort's training colours; the shapes of the seen split
    colours: [blue, red, green, yellow, brown, gray, cyan]
    shapes: [letter_a, letter_e, letter_g, letter_m, letter_t, letter_v, block, cross, triangle,
             flower, heart, ring, pentagon, l_shaped_block]
  unseen:
    description: CLIPort's evaluation colours (orange, purple, pink, white are new) and held-out shapes
    colours: [blue, red, green, orange, purple, pink, white]
    shapes: [letter_r, diamond, hexagon, round, star]
