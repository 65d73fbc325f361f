# DKPMV with a single stage-3 round (no re-gate around the refined pose): faster,
# slightly less accurate under structured errors (see docs/benchmarks.md).
defaults:
  - dkpmv
  - _self_
config:
  refine_rounds: 1
