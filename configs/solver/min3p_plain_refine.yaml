# Min3P "w/ NO": the plain gP3P RANSAC (min3p_plain) followed by the DKPMV stage 3.
defaults:
  - min3p_plain
  - _self_
config:
  refine: true
