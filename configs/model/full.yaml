# KeypointNet-SAT, full: the paper's setting (256 px crops, 2^6 grid = 4 px cells,
# 256 keypoints, ResNet-34 layout) = the dkpmv.models.KeypointNetConfig defaults; only the
# top-level gnn switch is set here (schema model/schema; a typo fails at composition).
# Parameters: 25.28 M with gnn=attention, 24.24 M with gnn=edgeconv
# (scripts/bench_model.py prints them; docs/benchmarks.md, "Model").
defaults:
  - schema
  - _self_

gnn: ${gnn}
