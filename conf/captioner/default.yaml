# Stage `train_captioner` (pipelines/train_captioner.py): MultiReAct's video captioner, GIT over key frames of
# a demonstration video + learned temporal embedding, generating "1. <sub-instruction> 2. ...".
# Default profile: small GIT built from config on the frozen pretrained tower (models/vision); phase `base`
# trains it, phase `lora` adapts it with LoRA on attention. Budget: 1,600 + 150 steps, 6.4 + 0.6 min on 2 threads
# (the whole stage 8.5 min on this 2-core machine, the frame cache and the evaluation included; 12.7 on 1 thread).
# Paper profile overrides (conf/experiment/paper.yaml):
#   captioner.model.git_source: microsoft/git-base-vatex   (or a local copy), captioner.model.vision_source: git,
#   captioner.model.tokenizer: microsoft/git-base-vatex, captioner.model.frames: 6, captioner.train.max_steps: 0
#   (no base phase: the checkpoint is frozen), captioner.lora.train: {max_steps: 3000, max_minutes: null,
#   batch_size: 16, lr: 1.0e-4, threads: null}.
demos_dir: ${demos.out_dir}/lerobot     # input: the demos stage's LeRobot dataset (train + held-out episodes)
heldout_dir: data/demos_heldout/lerobot # input: demos at other levels (stage demos_heldout: L2, L3); skipped if absent
repo_id: ${demos.repo_id}               # LeRobot repo id stored in both datasets
ravens_dir: data/demos_ravens/lerobot   # input: the ravens suite's demos (stage demos_ravens), trained on beside vima's
                                        # and evaluated apart (set test_ravens); skipped if absent (null = never)
ravens_repo_id: local/ravens_demos      # LeRobot repo id stored in that dataset
ravens_suite: conf/suite/ravens.yaml    # its colours: test_ravens is also decoded with the names constrained to them
                                        # (test_ravens_constrained: how the MultiReAct agents caption); null = not
copy_suites:                            # model.slots: per suite, the name parts the decoder copies from the tower's tags
  vima: [texture, shape]                # (pointer words); the rest it writes itself. The tower was pretrained on vima
  ravens: [texture]                     # scenes: it names ravens blocks' and bowls' colours right but has no class for
                                        # most ravens shapes (copying its shape tags there: ravens 1%; textures only and
                                        # no clips: 16.2%, measured 2026-12-18). A list of suites copies both parts
camera: top                             # which camera's video the captioner reads (top | front)
out_dir: models/captioner               # config.json, tokenizer/, model.safetensors, adapter/, metrics.json (rewritten)
headline: reports/metrics/captioner.json     # three numbers dvc.yaml declares as metrics (detail: out_dir/metrics.json)
checkpoint_dir: .checkpoints/captioner  # base/ and lora/ periodic checkpoints; a killed run resumes from the newest
curve: reports/curves/captioner_learning_curve   # learning curve as <curve>.csv and <curve>.json
figure: reports/figures/captioner_learning_curve.png
test_per_task: 4                        # last N episodes (by seed) of every task held out for evaluation
clips: false                            # also train on every contiguous run of sub-goals of an episode. Off: with them
                                        # the decoder stopped after 4 sentences on 6-7 sub-goal videos, its own training
                                        # ones included (ravens count accuracy 0.39 -> 0.89 without; vima unchanged)
eval_batch_size: 32                     # videos per generate() call
eval_episodes: 34                       # held-out episodes decoded at curve points (null = all; the final eval uses all)
tag_heads: [texture, shape]             # object tags: the tower's texture / shape class names of each token, as word
                                        # embeddings (OSCAR-style); [] = none
rename_objects: 0.5                     # share of training batches whose texture / (non-base) shape names are permuted
                                        # in captions and tags alike (counterfactual names: copy the tags, don't memorise)
samples: 5                              # predicted vs reference captions written to metrics.json per set
target_sub_instruction_accuracy: 0.9    # the issue's target on test_id (reported, never lowered)
model:                                  # pipelines.models.captioner.CaptionerConfig
  frames: 8                             # key frames per video (GIT num_image_with_embedding); 7 moves + the start
                                        # (towers of hanoi: 7 sub-goals)
  image_size: [128, 256]                # (H, W) of the demo frames
  vision_source: models/vision          # models/vision (the pretrain_vision stage's tower) | git (paper) | scratch
  select_cells: 8                       # image tokens per frame: the pooled cells most likely showing an object now or in
                                        # the previous frame (tower's foreground head), one shared projector; 0 = merge
                                        # (8, was 20: the slots carry the objects; 80 instead of 176 image tokens)
  pool: 2                               # average the 16x32 tower cells over 2x2 blocks before selecting (8x16 blocks)
  merge: [4, 8]                         # select_cells 0 only: tower cells (rows, cols) concatenated into one token
  cell_dim: 128                         # per-cell projector width (= image token width when selecting)
  git_source: config                    # config (small GIT from `git`) | hub id / local path of a GIT checkpoint
  git:                                  # transformers.GitConfig fields of the small text decoder
    hidden_size: 192
    num_hidden_layers: 3
    num_attention_heads: 4
    intermediate_size: 576
    hidden_dropout_prob: 0.1
    attention_probs_dropout_prob: 0.1
    max_position_embeddings: 128        # caption tokens (the longest list here is ~60 words)
  tie_embeddings: true                  # GIT's output layer shares the word embeddings (object tags can be copied out)
  slots: true                           # per key frame two object slots (what moved since the previous one, what it now
                                        # rests on: the changed cells with the tower's tags) and a pointer: the decoder
                                        # writes [TEX] / [SHP] + a slot, replaced by that slot's tag words
  change_threshold: 0.1                 # slots: mean abs pixel change (0-1) of a cell at which it counts as changed
  split_moves: true                     # slots: a move whose source stays occupied (a disk lifted off a stack) is cut
                                        # into source and destination cells (split_move), not pooled as one blob
  min_split: 2.0                        # split_moves: tower cells between the two groups at which it is a move
  relative_positions: true              # slots: also embed each slot's place relative to the span of the video's moves
                                        # (the stand moves more than a peg's width: absolute cells cannot name the peg)
  align_sentences: true                 # slots: the decoder's state in sentence k also reads transition k's two slots
                                        # (the k-th move; without it hanoi's pegs were written from the language prior:
                                        # one sequence for every video, its training videos' too)
  count_sentences: keyframes            # slots: one sentence per key-frame transition with a change (no end before the
                                        # last, a new item after it ends the list; free: the decoder decides). On the
                                        # task-table tower's model (2026-12-25, one decoding of the same weights): vima
                                        # 60.2 -> 62.5% per sub-instruction (list length 85 -> 98.5%), ravens 38 -> 39,
                                        # L2 / L3 22 -> 22
  place_words: [left, middle, right]    # slots: a place named by its position in a row ("the left peg": a word of
  place_nouns: [peg]                    # place_words before a noun of place_nouns) is the pointer word [POS]: copied
                                        # from where the moved slot's object went relative to the span of the video's
                                        # moves (place_index; words ordered along the image's columns), not generated
                                        # (hanoi's pegs right in 70% of moves when written by the decoder); [] = off
  region_bounds: auto                   # slots: "the <region> of the table" is the pointer word [REG], copied from the
                                        # table region (3 x 3) the moved slot's object is in, read from its absolute
                                        # place in the top image (region_index) against where the table's thirds fall
                                        # there (auto: from the sim's top camera; or 4 image fractions; null = off).
                                        # Written by the decoder, vima's regions were right in ~5% of moves; read from
                                        # the slot by this rule, 82% of test_id's / 75% of training moves (2026-12-24)
  palette: plain                        # slots: plain colour -> RGB (plain = the sim's plain textures, which the
                                        # renderer paints flat); a video whose names are constrained to such colours
                                        # (the ravens suite's) gets its objects' colours read from the pixels
                                        # (demo_clips.slot_colours), not from the tower's tags, which name ravens'
                                        # plain disks "red and green stripe" or "wooden". test_ravens: 41.0% per
                                        # sub-instruction free, 70.0% constrained with the pixels (hanoi 10.7 ->
                                        # 92.9%; models/captioner/metrics.json, a8f35e8, 2026-12-25); null = off
  tokenizer: words                      # words (case-preserving word level, trained on the training captions) | path / hub id
  max_new_tokens: 80                    # generation limit
  frame_deltas: true                    # join each frame's tower features with their change since the previous frame
  pad_frames: false                     # false: a video with fewer key frames feeds fewer frames (batches bucketed by length)
  keyframes:                            # pipelines.models.captioner.keyframe_indices (pixels only, as at inference)
    rest_threshold: 0.1                 # mean abs frame difference (0-255) below which the scene rests
    min_rest: 3                         # a rest lasts more than this many frame pairs
    motion_threshold: 1.0               # the first difference above this starts the first action
    min_gap: 8                          # frames between two key frames at least
train:                                  # phase `base` (pipelines.models.training.TrainConfig); max_steps 0 skips it
  max_steps: 1600                       # the budget, in optimizer steps (0.24 s each on 2 threads on this 2-core box).
                                        # 1600, not 1000: with align_sentences, hanoi's pegs right 69% -> 71% of moves
                                        # and ravens 36.6% -> 42.6% per sub-instruction (2000: pegs 78%, ravens 40.6%).
                                        # With split_move's bare-peg tie-break (b2bcd52): 1600 -> multireact_cap 75.3
                                        # (hanoi 69.3, rope 66.0), 2000 -> 73.0 (hanoi 74.3, rope 54.0; ravens 38.6%):
                                        # kept at 1600, the difference is within the 20-episode intervals
  max_minutes: 20.0                     # safety cap only (reported when hit)
  batch_size: 16                        # videos per process per step
  lr: 1.0e-3                            # AdamW peak learning rate
  weight_decay: 0.01
  warmup_steps: 40
  schedule: cosine
  min_lr_ratio: 0.05
  grad_clip: 1.0
  seed: ${seed}
  log_every: 10                         # steps per learning-curve row
  eval_every: 500                       # steps per held-out evaluation (curve points)
  checkpoint_every: 200                 # steps per checkpoint
  keep_checkpoints: 2
  resume: true
  progress: true
  threads: 2                            # torch threads per process. Quiet 2-core machine, 2026-12-18, `python -m
                                        # pipelines.bench models --cores 0` vs `--cores all` (real tower, no trained
                                        # captioner / reward: the base phase's model): captioner 28.7 -> 37.4 samples/s at
                                        # 8 frames, reward 200 -> 223; with the trained (LoRA) models no gain (41.7 / 39.4,
                                        # 192 / 194). In the DAG: captioner stage 12.7 -> 8.5 min, reward 7.4 -> 4.5. 1 had
                                        # been measured faster on the shared box under outside load
lora:                                   # phase `lora`: peft LoRA on the text decoder's attention
  enabled: true
  r: 8                                  # LoRA rank
  alpha: 16                             # LoRA scaling numerator (scale = alpha / r)
  dropout: 0.05
  target_modules: [query, value]        # GIT text attention projections (the tower's attention is not touched)
  train_modules: [image_encoder.reduce, image_encoder.role, visual_projection, img_temporal_embedding, pointer,
                  sentence_align]
                                        # trained beside LoRA (reduce matches reduce_slot too)
  train:                                # TrainConfig of the LoRA phase
    max_steps: 150
    max_minutes: 6.0                    # safety cap only
    batch_size: 16
    lr: 5.0e-4
    weight_decay: 0.0
    warmup_steps: 10
    schedule: cosine
    min_lr_ratio: 0.05
    grad_clip: 1.0
    seed: ${seed}
    log_every: 10
    eval_every: 200
    checkpoint_every: 200
    keep_checkpoints: 2
    resume: true
    progress: true
    threads: 2
