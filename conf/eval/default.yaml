# Evaluation grid and sharding. A shard is any (tasks, levels, seed range) selection; shards
# write reports/eval/<suite>/<agent>/shards/<shard>.parquet and `eval.merge=true` combines them.
episodes: null        # seeds per task and level (a split for ravens); null: the suite's count below
episodes_per_suite:   # seeds per task and level when `episodes` is null
  vima: 10            # VIMA-Bench: 100 (the paper profile)
  ravens: 25          # two splits: 50 per task, the MultiReAct paper's count (issue 11)
seed_start: 100000    # evaluation seeds start here; dataset stages use seeds below it
tasks: all            # "all" or a list of task names
levels: all           # "all" or a list of level names
shard: null           # name of this shard, or null to write the merged outputs directly
merge: false          # true: only merge existing shards into episodes.parquet + metrics.json
out_root: reports/eval
headline: reports/metrics/eval  # <suite>-<agent>.json: success (ravens: score) per level, dvc.yaml's metrics; null: none; left so with out_root moved: <out_root>/metrics
log_mcap: false       # write one MCAP rollout log per episode (datasets issue)
segmentation: false   # render segmentation observations (agents that need them turn it on)
render_assets: true   # render prompt images at reset
instructions: null    # a reworded test set (JSON lines task, level, seed, prompt, text_prompt; the enrich
                      # stage writes data/enriched/instructions.jsonl): the agent sees that wording
keyframes: 2          # key-frame strips (top camera after every action) of the first N seeds per task and level
# Episodes run in worker processes that are killed past their limits, so a runaway program, a
# memory bomb or a simulator crash becomes a row (timeout / budget_exceeded / crashed), never a hang.
workers: auto         # worker processes: auto = the machine's cores; 0 = in this process (no isolation)
limits:
  wall_s: 60          # hard wall-clock limit per episode (killed -> outcome timeout)
  cpu_s: 60           # CPU seconds per episode (killed -> budget_exceeded)
  memory_mb: 4096     # resident memory of a worker (killed -> budget_exceeded)
resume: true          # rows are logged as episodes finish; a rerun of the same config and code skips
                      # what is done and retries only llm_error episodes
# Shards and fan-out. Shard k of n (shard_index / shard_count) takes every n-th episode of the
# selection and writes shards/<k>-of-<n>.parquet; `eval.merge=true` combines them. Any Hydra
# launcher runs shards in parallel: `python -m pipelines.evaluate -m hydra/launcher=joblib
# eval.shard_count=2 eval.shard_index=0,1` (submitit_slurm on a cluster).
shard_index: 0
shard_count: 1
engine: local         # local (worker processes on this machine) | ray (Ray tasks, one shard each)
ray:
  address: null       # null: start a local Ray instance; "auto" or ray://host:port: an existing cluster
  num_cpus: null      # CPUs of a local instance (null: all)
  shards: null        # Ray tasks (null: one per CPU of the cluster)
