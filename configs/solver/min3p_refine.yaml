# Min3P followed by the DKPMV stage-3 refinement.
defaults:
  - min3p
  - _self_
config:
  refine: true
