# Stage `pretrain_vision` (pipelines/pretrain_vision.py): the shared vision tower, pretrained on dense
# per-cell simulator labels (kind / texture / colour / shape / background + box) of the train scenes.
# Default profile: ~0.6M parameters, budget 6 of the 40 training minutes on 2 cores.
# Paper profile: not run (GCMP, captioner and reward use the published towers), see conf/experiment/paper.yaml.
scenes_dir: ${scenes.out_dir}        # input: the scenes stage's out
train_splits: [train, pretrain]      # scene splits it trains on (those present); pretrain mixes the texture pools
out_dir: models/vision               # config.json + model.safetensors + metrics.json (rewritten completely)
headline: reports/metrics/vision.json # the three object-cell accuracies dvc.yaml declares as metrics
checkpoint_dir: .checkpoints/pretrain_vision   # periodic checkpoints; a killed run resumes from the newest
curve: reports/curves/vision_learning_curve    # <curve>.csv/.json (all rows), <curve>_train.csv + <curve>_eval.csv (dvc plots)
figure: reports/figures/vision_learning_curve.png
eval_batch_size: 32                  # scenes per forward pass when measuring accuracy
background_weight: 0.3               # cross-entropy weight of the background class (~90% of cells)
augment:
  max_shift_px: 8                    # random translation of image + labels, up to this many pixels
model:                               # pipelines.models.vision.VisionConfig (image size comes from sim)
  stem_channels: [32, 64]            # stride-2 convolutions before the last one to `dim`: stride 8
  dim: 128                           # cell feature size
  layers: 2                          # transformer layers over the 16 x 32 cells
  heads: 4                           # attention heads
  mlp_ratio: 2.0                     # feed-forward width / dim
  dropout: 0.0                       # transformer dropout
  min_pixels: 6                      # a cell is labelled with an object covering at least this many of its 64 pixels
  box_head: true                     # also regress the box of the object under each cell
train:                               # pipelines.models.training.TrainConfig
  max_steps: 2000                    # optimizer steps: the budget (the cosine schedule spans them)
  max_minutes: 40.0                  # safety cap only (~3x the quiet 2-core time); when it binds the run says CUT SHORT
  batch_size: 16                     # scenes per process per step
  lr: 2.0e-3                         # AdamW peak learning rate
  weight_decay: 0.05
  warmup_steps: 30
  schedule: cosine
  min_lr_ratio: 0.05
  grad_clip: 1.0
  seed: ${seed}
  log_every: 10                      # steps per learning-curve row
  eval_every: 200                    # steps per val evaluation (curve points)
  checkpoint_every: 100              # steps per checkpoint
  keep_checkpoints: 2
  resume: true
  progress: true
  threads: 2                         # torch threads per process (use 1 per process under accelerate launch)
