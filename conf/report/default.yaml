# Paper-style tables and figures from reports/eval/<suite>/<agent>/ (every suite found there).
eval_root: reports/eval
tables_dir: reports/tables
figures_dir: reports/figures/eval
summary: reports/tables/summary.json   # per-agent level averages, the tables written (an ordinary output)
headline: reports/metrics/report.json  # the retrieval sweep's success per run: dvc.yaml's metrics
index_metrics: reports/data/index.json      # retrieval accuracy -> reports/tables/retrieval.md
enriched_metrics: reports/data/enriched.json  # the enrich stage's retrieval on reworded instructions (Table 3)
gcmp_metrics: models/gcmp/metrics.json        # GCMP's detection figures (Table 7's other side), where trained
agents: all           # "all" or a list of agent names found under eval_root/<suite>/
ci_level: 0.95        # Wilson interval
html: reports/index.html   # the static HTML page (all tables, figures, key frames)
