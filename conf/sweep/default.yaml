# The retrieval sweep of the DAG (dvc.yaml's evaluate_sweep: RoboMP² Tables 4-5 as success rates). Its own
# group, apart from `eval`, so that changing the sweep's episodes reruns the six sweep runs and the report,
# not the whole evaluation grid (and eval.episodes does not rerun the sweep).
episodes: 3     # seeds per task and level of each sweep run
