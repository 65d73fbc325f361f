# DKPMV with scipy.optimize.least_squares (trf) as the stage-3 optimiser instead of the IRLS LM.
defaults:
  - dkpmv
  - _self_
config:
  refine_method: scipy
