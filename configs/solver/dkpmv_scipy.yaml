# DKPMV with scipy.optimize.least_squares (trf) as the stage-3 optimiser instead of the IRLS LM
# (scipy applies its loss per residual coordinate, hence loss_on: coordinate).
defaults:
  - dkpmv
  - _self_
config:
  refine_method: scipy
  loss_on: coordinate
