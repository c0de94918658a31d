# Stage `train_reward` (pipelines/train_reward.py): MultiReAct's reward, a CLIP-style dual encoder scoring
# (frame, assertion); r_t = 1/N when the positive assertion scores at least the negative one.
# Default profile: small CLIP text tower + a [CLS] pooler over the frozen pretrained tower (models/vision),
# trained from scratch (no LoRA: there is no pretrained text tower to adapt). Budget: ~9 training minutes on
# 2 cores (2,400 steps; the accuracy target wins over the budget, see train.max_steps).
# Paper profile overrides (conf/experiment/paper.yaml):
#   reward.model.clip_source: openai/clip-vit-base-patch32 (or a local copy), reward.model.vision_source: clip,
#   reward.model.tokenizer: openai/clip-vit-base-patch32, reward.model.max_text_tokens: 77,
#   reward.train.max_steps: 0, reward.lora.enabled: true, reward.lora.train: {max_steps: 3000, max_minutes: null,
#   batch_size: 64, lr: 1.0e-4, threads: null}.
demos_dir: ${demos.out_dir}/lerobot     # input: the demos stage's LeRobot dataset (train + held-out episodes)
heldout_dir: data/demos_heldout/lerobot # input: demos at other levels (stage demos_heldout: L2, L3); skipped if absent
repo_id: ${demos.repo_id}               # LeRobot repo id stored in both datasets
suite: vima                             # the suite of demos_dir / heldout_dir (its sets keep plain names: test_id ...)
more_suites:                            # further suites trained on together and evaluated apart ("ravens/test_id" ...)
  ravens: {demos_dir: data/demos_ravens/lerobot, heldout_dir: null, repo_id: local/ravens_demos}
camera: top                             # which camera's frames the reward reads (top | front)
out_dir: models/reward                  # config.json, tokenizer/, model.safetensors, (adapter/), metrics.json (rewritten)
headline: reports/metrics/reward.json        # two numbers dvc.yaml declares as metrics (detail: out_dir/metrics.json)
checkpoint_dir: .checkpoints/reward     # base/ (and lora/) periodic checkpoints; a killed run resumes from the newest
curve: reports/curves/reward_learning_curve     # learning curve as <curve>.csv and <curve>.json
figure: reports/figures/reward_learning_curve.png
test_per_task: 4                        # last N episodes (by seed) of every task held out (same split as the captioner)
val_per_task: 2                         # the N episodes before those: validation (curve points, tuning), not trained on
extended: true                          # also train on later boundaries (the sub-goal still holds) from the labels
other_pairs: true                       # also train on earlier sub-goals' changes judged against a later sentence (no)
swapped_pairs: false                    # also train on counterfactual sentences after each sub-goal (another object,
                                        # place or angle: no); evaluated as swapped_agreement either way. Off: with
                                        # them (1,200 steps) the reward said "no" too often (vima val 0.63 vs 0.91);
                                        # at 2,400 steps too: held-out agreement 60.2 (ravens 74.9)
foreign_negatives: 0.25                 # share of training pairs given another episode's sentence whose object is
                                        # not in the scene (holds: no)
rename_objects: 0.5                     # share of training batches whose texture / (non-base) shape names are permuted
                                        # in assertions and tags alike (counterfactual names: copy the tags)
tag_heads: [texture, shape]             # object tags: the tower's texture / shape class names of each token, as the
                                        # text tower's word embeddings (OSCAR-style); [] = none
eval_batch_size: 64                     # frames per forward pass when evaluating
eval_pairs: null                        # held-out pairs judged at curve points (null = all)
target_agreement: 0.9                   # the issue's target on test_id (reported, never lowered)
model:                                  # pipelines.models.reward.RewardConfig
  image_size: [128, 256]                # (H, W) of the frames
  vision_source: models/vision          # models/vision (the pretrain_vision stage's tower) | clip (paper) | scratch
  pool: 2                               # tower cells averaged over 2 x 2 blocks: 16x32 -> 8x16
  select_cells: 32                      # blocks kept as tokens: the most object-like (tower's foreground head); 0 = all 128
  pooler:                               # trainable transformer over [CLS ; merged cells] (CLIP's pooler_output = CLS)
    dim: 128
    layers: 2
    heads: 4
    mlp_ratio: 2.0
    dropout: 0.0
  clip_source: config                   # config (small CLIP from `text`) | hub id / local path of a CLIP checkpoint
  text:                                 # transformers.CLIPTextConfig fields of the small text tower
    hidden_size: 128
    num_hidden_layers: 2
    num_attention_heads: 4
    intermediate_size: 384
    max_position_embeddings: 32
  projection_dim: 128                   # shared image / text embedding width
  logit_scale_init: 2.6592              # log of the initial inverse temperature (CLIP's 1 / 0.07)
  tokenizer: words                      # words (case-preserving, trained on the assertions) | path / hub id
  max_text_tokens: 32                   # assertions are truncated to this many tokens
  pair_weight: 1.0                      # weight of the positive-vs-negative cross-entropy (the reward's decision)
  contrastive_weight: 0.5               # weight of the in-batch image-text contrastive loss
  frames: 2                             # (frame where the sub-goal started, current frame) | 1: the current frame only
  change_cells: 16                      # frames 2: tokens at the blocks whose features changed most between the two
  condition: sentence                   # sentence: score the sub-instruction itself (any caption) | assertions
  positive_template: "{}"               # the positive assertion made from a sentence
  negative_template: "not {}"           # ... and the negative
  fuse_text: true                       # the pooler also attends over the sentence's token states
train:                                  # pipelines.models.training.TrainConfig; max_steps 0 skips the full training
  max_steps: 2400                       # optimizer steps: the budget (~0.23 CPU-s each here; vima + ravens demos).
                                        # 1200 -> 2400 (2026-12-24, this repo's DAG data, /tmp runs of
                                        # `python -m pipelines.train_reward --params params.yaml
                                        # reward.train.max_steps=N reward.out_dir=/tmp/...`): held-out agreement
                                        # vima 85.0 -> 89.8, L2 80.4 -> 89.9, L3 87.7 -> 88.4, ravens 83.3 -> 87.4;
                                        # with the "other" pairs (all_agreement) 77.4 -> 79.1, ravens 77.2 -> 81.2;
                                        # but vima's discriminative agreement 33.2 -> 26.5 (it says "holds" more:
                                        # 35 -> 40% of direct pairs, truth 50%); training 4.9 -> 9.3 min
  max_minutes: 20.0                     # safety cap only (~2x the quiet time); when it binds the run says CUT SHORT
  batch_size: 32                        # frames per process per step
  lr: 1.0e-3                            # AdamW peak learning rate
  weight_decay: 0.01
  warmup_steps: 30
  schedule: cosine
  min_lr_ratio: 0.05
  grad_clip: 1.0
  seed: ${seed}
  log_every: 10                         # steps per learning-curve row
  eval_every: 300                       # steps per validation evaluation (curve points)
  checkpoint_every: 200                 # steps per checkpoint
  keep_checkpoints: 2
  resume: true
  progress: true
  threads: 2                            # torch threads per process. Reproducible across processes on 2 since the
                                        # pooler's row / column embedding is an F.embedding lookup: as `row[idx]` its
                                        # backward (index_put, accumulate) added repeated indices with atomic float
                                        # adds in thread order, and two processes of one config trained different
                                        # weights (2,400 steps: 91.7 vs 89.8). Check, 2026-12-24: `python -m
                                        # pipelines.train_reward --params params.yaml reward.train.max_steps=30
                                        # reward.out_dir=/tmp/detA ...` twice -> the same model.safetensors bytes
                                        # (tests/models/test_determinism.py guards every model's backward).
                                        # 1 costs ~1.6x (stage 4.5 -> 7.4 min at 1,200 steps on the 12-18 host).
                                        # Quiet 2-core machine, 2026-12-18, `python -m
                                        # pipelines.bench models --cores 0` vs `--cores all` (real tower, no trained
                                        # captioner / reward: the base phase's model): captioner 28.7 -> 37.4 samples/s at
                                        # 8 frames, reward 200 -> 223; with the trained (LoRA) models no gain (41.7 / 39.4,
                                        # 192 / 194). In the DAG: captioner stage 12.7 -> 8.5 min, reward 7.4 -> 4.5. 1 had
                                        # been measured faster on the shared box under outside load
lora:                                   # peft LoRA on CLIP's attention (paper profile); off by default
  enabled: false
  r: 8                                  # LoRA rank
  alpha: 16                             # LoRA scaling numerator (scale = alpha / r)
  dropout: 0.05
  target_modules: [q_proj, v_proj]      # CLIP attention projections (text tower; vision tower too in the paper profile)
  train_modules: [visual_projection, text_projection, logit_scale]  # trained beside LoRA
  train:                                # TrainConfig of the LoRA phase
    max_steps: 100
    max_minutes: 5.0                    # safety cap only
    batch_size: 32
    lr: 5.0e-4
    weight_decay: 0.0
    warmup_steps: 10
    schedule: cosine
    min_lr_ratio: 0.05
    grad_clip: 1.0
    seed: ${seed}
    log_every: 10
    eval_every: 50
    checkpoint_every: 50
    keep_checkpoints: 2
    resume: true
    progress: true
    threads: 2
