# DKPMV without stage 3 (the paper's "w/o NO" ablation).
defaults:
  - dkpmv
  - _self_
config:
  refine: false
