# DKPMV with the paper's Eq. 22 stage-1 pair score (inliers / (1 + summed error over all pairs)).
defaults:
  - dkpmv
  - _self_
config:
  pair_score: paper
