# DKPMV with the fixed thresholds (tau1 8 px, tau2 4 mm, Huber 2 px) instead of the noise-adaptive ones.
defaults:
  - dkpmv
  - _self_
config:
  noise_adaptive: false
