"""Episode execution for the `evaluate` stage: one episode -> one row, in a worker process that
can be killed (:mod:`pipelines.evaluation.pool`), rows appended as they finish so that a killed
run resumes (:mod:`pipelines.evaluation.rowlog`)."""
