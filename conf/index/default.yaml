# Stage `index`: indexes over codebase/ and retrieval accuracy on sampled suite instructions.
codebase: codebase
out_dir: data/index
metrics: reports/data/index.json      # retrieval accuracy per scorer, lambda, ablation (paper Tables 4-5; the report reads it)
headline: reports/metrics/index.json  # full RAMP top-1 / top-k: what dvc.yaml declares as metrics
episodes: 5          # instructions sampled per task (text prompts of seeds seed_start...)
seed_start: 0
lambdas: [0.0, 0.25, 0.5, 0.75, 1.0]
