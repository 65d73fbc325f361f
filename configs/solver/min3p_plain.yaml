# Min3P "w/o NO" exactly as the paper's ablation (Table V): gP3P (poselib.gp3p) on
# 3-correspondence samples in a plain MSAC RANSAC, no local optimisation and no final
# refinement (PoseLib's own RANSAC always runs LO, so the RANSAC is ours).
defaults:
  - min3p
  - _self_
config:
  refinement: none
