# Baseline: per-view OpenCV solvePnPRansac, pose-level fusion by the best multi-view
# reprojection score. Fields: dkpmv.pose.PnPFusionConfig.
_target_: dkpmv.pose.PnPFusionSolver
config:
  _target_: dkpmv.pose.PnPFusionConfig
  reproj_error_px: 8.0
  iterations: 200
  confidence: 0.999
  method: SOLVEPNP_AP3P
  refine: false
  stage3:
    _target_: dkpmv.pose.SolverConfig
    tau1_px: 8.0
    loss: huber
    f_scale_px: 2.0
    max_nfev: 30
