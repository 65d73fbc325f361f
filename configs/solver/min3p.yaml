# Baseline: gP3P (Min3P) LO-RANSAC + bundle refinement from PoseLib, all views' 2D-3D
# correspondences. Fields: dkpmv.pose.Min3PConfig (PoseLib's default iteration counts).
_target_: dkpmv.pose.Min3PSolver
config:
  _target_: dkpmv.pose.Min3PConfig
  max_reproj_error_px: 8.0
  min_iterations: 1000
  max_iterations: 100000
  success_prob: 0.9999
  refine: false
  seed: 0
  stage3:
    _target_: dkpmv.pose.SolverConfig
    tau1_px: 8.0
    loss: huber
    f_scale_px: 2.0
    max_nfev: 30
