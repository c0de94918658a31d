# @package _global_
# The paper profile: 100 episodes per task and level (VIMA-Bench protocol; ravens 50 per task), published backbones.
profile: paper
eval:
  episodes_per_suite: {vima: 100, ravens: 25}   # VIMA-Bench's 100 per task and level; MultiReAct's 50 per task
  limits:  # published models (a local LLM backend) need more room and time per episode
    wall_s: 600
    cpu_s: null
    memory_mb: null
scenes:
  parts:   # 25,000 scenes (~12 min, ~200 MB); refexp ~200,000 triplets at the same quotas
    train: {scenes: 20000}
    val: {scenes: 1000}
    test_id: {scenes: 2000}
    test_l2: {scenes: 1000}
    test_l3: {scenes: 1000}
demos:
  episodes: 100   # per (task, level)
  levels: all     # 42 task-level pairs = 4200 episodes, ~1 h on 2 cores, ~260 MB
# Models: the published backbones by hub id (or a local copy: any of these may be a path), frozen,
# only projectors / LoRA trained. Needs the weights on disk or network access, and a GPU; not run here.
pretrain_vision:
  train: {max_steps: 1, max_minutes: 0.1}   # unused by the models below (they bring their own towers)
gcmp:
  cache_features: false              # EVA-CLIP features of 20000 images would not fit in host memory
  threads: null
  model:
    vision_source: "hf:Salesforce/blip2-flan-t5-xl"   # its vision_model is EVA-CLIP ViT-g/14, as in RoboMP²
    save_vision: false
    lm_source: google/flan-t5-xl
    tokenizer: google/flan-t5-xl
    answer_format: text              # the published "[x1, y1, x2, y2]" answers
    tag_heads: []                    # our tower's dense heads do not exist on a published tower
    lm: {}
  base:
    enabled: false                   # the published LM is not retrained: LoRA adaptation only
  adapt:
    lora_lr_scale: 1.0               # LoRA at 1e-4
    modules_lr_scale: 0.3            # projector at 3e-5
    train: {max_steps: 20000, max_minutes: null, batch_size: 16, lr: 1.0e-4, threads: null}
captioner:
  model:
    git_source: microsoft/git-base-vatex
    vision_source: git
    tokenizer: microsoft/git-base-vatex
    frames: 6
    slots: false                     # slots read our tower's tags; GIT's CLIP encoder has none
    split_moves: false               # (both read the slots)
    relative_positions: false
    align_sentences: false
  train: {max_steps: 0}              # no base phase: the checkpoint is frozen
  lora:
    train_modules: [visual_projection, img_temporal_embedding]   # GIT's own image side (no tower projector)
    train: {max_steps: 3000, max_minutes: null, batch_size: 16, lr: 1.0e-4, threads: null}
reward:
  model:
    clip_source: openai/clip-vit-base-patch32
    vision_source: clip
    tokenizer: openai/clip-vit-base-patch32
    max_text_tokens: 77
    fuse_text: false                 # CLIP's own towers: late fusion of (start, now) embeddings, no cross-reading
    change_cells: 0
  train: {max_steps: 0}
  lora:
    enabled: true
    train: {max_steps: 3000, max_minutes: null, batch_size: 64, lr: 1.0e-4, threads: null}
actor:   # CLIPort's sizes: a ResNet-like 64-128-256-512 trunk, full-resolution maps, 36 rotations (10 degrees)
  model:
    widths: [64, 128, 256, 512]
    decoder_widths: [256, 128, 64, 64]
    out_stride: 1
    n_rotations: 36
    crop: 64
    crop_widths: [32, 64, 128]
  train: {max_steps: 200000, max_minutes: null, batch_size: 8, lr: 1.0e-4, threads: null, eval_every: 5000,
          checkpoint_every: 5000}
  rollout: {episodes: 100}
