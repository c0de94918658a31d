# @package _global_
# Tiny budgets for a minutes-long end-to-end check of the whole DAG (every stage runs, numbers are
# meaningless): python -m pipelines.config experiment=smoke > params.yaml && dvc repro
eval:
  episodes: 1
index:
  episodes: 1   # instructions per task for the retrieval accuracy (the index itself is the same)
sweep:
  episodes: 1
scenes:
  parts:
    train: {scenes: 40}
    pretrain: {scenes: 10}
    pretrain_tasks: {scenes: 13}   # one table of each L1 task
    val: {scenes: 8}
    test_id: {scenes: 8}
    test_l2: {scenes: 5}
    test_l3: {scenes: 5}
demos:
  episodes: 2
  mcap_per_task: 0
  ravens_episodes: 1
  heldout_episodes: 1
pretrain_vision:
  train: {max_steps: 10, eval_every: 5, checkpoint_every: 5}
gcmp:
  base:
    train: {max_steps: 10, eval_every: 5, checkpoint_every: 5}
  adapt:
    train: {max_steps: 10, eval_every: 5, checkpoint_every: 5}
  eval: {limit: 20, latency_queries: 3, val_queries: 20}
captioner:
  test_per_task: 1
  model: {max_new_tokens: 16}   # an untrained decoder never stops: each caption ran to 80 tokens (also in MultiReAct)
  train: {max_steps: 10, eval_every: 5, checkpoint_every: 5}
  lora:
    train: {max_steps: 5, eval_every: 5, checkpoint_every: 5}
reward:
  test_per_task: 1
  train: {max_steps: 10, eval_every: 5, checkpoint_every: 5}
  lora:
    train: {max_steps: 5, eval_every: 5, checkpoint_every: 5}
actor:
  test_per_task: 1
  train: {max_steps: 10, eval_every: 5, checkpoint_every: 5}
  rollout: {episodes: 1, tasks: [packing_shapes]}
