"""Model code: the vision tower, GCMP, the captioner and the reward, and what they share.

- :mod:`pipelines.models.training`: the training loop every model uses (seeds, progress,
  checkpoints and resumption, NaN stop, budgets, learning curves, ``accelerate launch``);
- :mod:`pipelines.models.vision`: the small vision encoder pretrained on dense simulator labels;
- :mod:`pipelines.models.tokenizer`: offline tokenizers extended with location tokens;
- :mod:`pipelines.models.gcmp`: the goal-conditioned multimodal perceptor (RoboMP²);
- :mod:`pipelines.models.bench`: training and inference throughput.

This layer imports torch / transformers / peft only (no simulator, no tasks).

Importing it selects a passive OpenMP wait policy (unless the caller chose one) before torch
loads: on a 2-core machine shared with other jobs, spinning OpenMP threads made small-matrix
work 5-20x slower (measured: a 3-layer T5 encoder pass went from 5 ms to 100-400 ms).
"""

import os

if not os.environ.get("PIPELINES_OMP_DEFAULT"):  # set by `python -m pipelines.bench omp` to measure the default
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
