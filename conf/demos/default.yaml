# Stage `demos`: oracle demonstration episodes of every task of the suite, recorded during the
# motions, labelled with sub-instructions and assertions, written as one LeRobot v3 dataset.
# Default sizes: 17 tasks x 32 episodes = 544 episodes, ~28000 frames (the captioner and the reward train on
# 28 per task and test on 4; at 8 per task they memorised the training episodes).
# Paper profile: episodes: 100 and levels: all (42 task-level pairs = 4200 episodes: ~1 hour on 2
# cores, ~260 MB).
out_dir: data/demos       # the stage's out: lerobot/ (the dataset), mcap/, README.md (written aside, moved)
metrics: reports/data/demos.json  # episodes, frames, bytes, oracle success rate, per task (an ordinary output)
headline: reports/metrics/demos.json  # episodes, oracle success rate: dvc.yaml's metrics (key = the file's stem)
repo_id: local/vima_demos # LeRobot repo id stored in the dataset (publish pushes under --repo-id)
episodes: 32              # successful (kept) episodes per (task, level)
tasks: all                # "all" or a list of task names
levels: first             # first (each task at its first level: L1, or L4 for L4-only tasks) | all | [L1, ...]
seed_start: 20000         # dataset seeds stay below 100000 (evaluation uses 100000+)
max_attempts: 3           # at most episodes * max_attempts seeds per (task, level); failed oracle runs are dropped
fps: 10                   # frames per second of sim time during motions (the dataset's fps)
image_height: null        # null: sim.image_height (128); 64 x 128 costs ~40% less CPU per episode
image_width: null         # null: sim.image_width (256)
vcodec: h264              # PyAV encoder (no system FFmpeg): h264 (fast) | libsvtav1 (LeRobot's default) | hevc
crf: 18                   # video quality: lower = better and larger. 18 with yuv444p, not LeRobot's 30 with yuv420p:
pix_fmt: yuv444p          # the models read these frames through the vision tower, which was pretrained on the raw
                          # renders. Its per-object accuracy on 300 test scenes (shape / texture) is 92.4 / 97.8 raw,
                          # 72.7 / 88.5 through h264 crf 30 yuv420p (the old setting), 85.8 / 96.2 at crf 30 yuv444p,
                          # 90.7 / 97.5 at crf 23 yuv444p, 91.6 / 98.2 at crf 18 yuv444p, for ~2.3x the bytes of crf 30
                          # yuv420p (2026-12-24, `python -m pipelines.bench codec --cores all`). Agents read raw renders,
                          # so the compressed frames were also a domain
                          # gap between training and use. libsvtav1 takes yuv420p only
gop: 2                    # keyframe interval: small = cheap random access when decoding single frames
preset: null              # encoder speed preset (codec-specific; null = the codec's default)
encoder_threads: null     # threads per camera encoder (null = the codec decides)
workers: 1                # processes recording the next episodes while this one writes the last (seed order kept:
                          # the same dataset for any value); 0 = record here. Measured in the fresh-clone DAG of
                          # 7a30fd7 against unchanged stages (1.44x slower host): demos_ravens gained ~18% (its
                          # hanoi / kits episodes record long); vima's demos gained nothing (LeRobot's writer, ~1.2
                          # cores, dominates; the worker sat at ~30%)
mcap_per_task: 1          # MCAP rollout logs of the first N kept episodes per (task, level); 0 = none
ravens_episodes: 60       # stage demos_ravens: episodes per ravens task (split seen; dvc.yaml passes it as demos.episodes).
                          # 60, not 20: 56 training videos per task instead of 16 took the captioner on ravens from
                          # 16% to 24% per sub-instruction and multireact_cap from 38 to 44 (pyramid 18 -> 53); ~11 min
heldout_episodes: 3       # stage demos_heldout: episodes per (task, level) at L2 and L3 (dvc.yaml passes it as
                          # demos.episodes): the captioner's and reward's out-of-distribution test sets
