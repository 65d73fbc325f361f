# DKPMV with the robust loss on each residual coordinate (u, v separately) instead of the
# paper's sigma(||e||) on the residual norm (the default).
defaults:
  - dkpmv
  - _self_
config:
  loss_on: coordinate
