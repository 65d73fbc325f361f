# DKPMV with the paper's robust loss on the residual norm sigma(||e||) instead of per coordinate.
defaults:
  - dkpmv
  - _self_
config:
  loss_on: norm
