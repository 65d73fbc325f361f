# DKPMV with a single stage-3 round (no tau1 re-gate): ~1.5 ms faster at 256 keypoints,
# slightly less accurate under structured errors (see docs/benchmarks.md).
defaults:
  - dkpmv
  - _self_
config:
  refine_rounds: 1
