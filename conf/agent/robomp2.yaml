# RAMP planner with the `gcmp` perceptor (RoboMP²'s Table 7 success side: what perception costs the
# planner; `ramp` is the same planner on ground truth). Needs models/gcmp (stage train_gcmp).
name: robomp2
_target_: pipelines.agents.ramp.RampAgent
codebase: codebase
perceptor: gcmp
perceptor_options:       # pipelines.perception.gcmp.GCMPPerceptor: the decoder's answers checked by its tower
  set_queries: tower     # tower | union | decoder: how "all red objects" is answered
  verify: tower          # tower | none: a by-name answer that misses the one object with that name
retrieval: ${retrieval}
llm: ${llm}
ablation: none
max_actions: 30
timeout_s: 20.0
