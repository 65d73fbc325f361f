# DKPMV with fixed gates (tau1 8 px, tau2 4 mm) and a tight Cauchy loss (2 px) in stage 3:
# on the shipped networks' keypoints (a ~1-2 px core, wrong code bits several px off) it
# beats the noise-adaptive default and PoseLib's Min3P end to end; on Gaussian 3-4 px
# keypoints (bench_solver's noisy / harsh settings) it falls far behind the default, which
# is why it is not the default (docs/benchmarks.md, "The loss scale on network keypoints").
defaults:
  - dkpmv
  - _self_
config:
  noise_adaptive: false
  loss: cauchy
  f_scale_px: 2.0
