# Stage `enrich` (pipelines/enrich.py): the enriched test set of RoboMP²'s Table 3, every evaluation
# episode of these tasks with its instruction reworded (synonyms, another clause order, another
# sentence frame; placeholders, numbers and directions kept). `method: llm` asks the `llm` group's
# backend instead (cache it with llm.cache_dir; a reply that changes the meaning falls back to the rules).
# The six tasks are ours to choose (text instructions whose wording can vary); any vima task works.
tasks: [visual_manipulation, scene_understanding, rotate, same_shape, manipulate_old_neighbor,
        pick_in_order_then_restore]
levels: all                       # "all" (every level each task is in) or a list
seed_start: ${eval.seed_start}    # the evaluation's seeds, so evaluate can run on them
episodes: ${eval.episodes}          # null (eval's default): the evaluation's count for the suite (vima 10)
method: rules                     # rules | llm
out: data/enriched/instructions.jsonl
metrics: reports/data/enriched.json   # counts, methods, retrieval (the report reads it; an ordinary output)
headline: reports/metrics/enrich.json  # retrieval top-1 original vs reworded: dvc.yaml's metrics
