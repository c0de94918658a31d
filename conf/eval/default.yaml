# Evaluation grid and sharding. A shard is any (tasks, levels, seed range) selection; shards
# write reports/eval/<suite>/<agent>/shards/<shard>.parquet and `eval.merge=true` combines them.
episodes: 10          # seeds per task and level (paper: 100)
seed_start: 100000    # evaluation seeds start here; dataset stages use seeds below it
tasks: all            # "all" or a list of task names
levels: all           # "all" or a list of level names
shard: null           # name of this shard, or null to write the merged outputs directly
merge: false          # true: only merge existing shards into episodes.parquet + metrics.json
out_root: reports/eval
log_mcap: false       # write one MCAP rollout log per episode (datasets issue)
segmentation: false   # render segmentation observations (agents that need them turn it on)
render_assets: true   # render prompt images at reset
