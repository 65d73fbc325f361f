# Baseline: per-view OpenCV solvePnPRansac, pose-level fusion by the best multi-view
# reprojection score, at the defaults of dkpmv.pose.PnPFusionConfig.
defaults:
  - pnp_fusion_schema
  - _self_
