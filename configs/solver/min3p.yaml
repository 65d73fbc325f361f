# Baseline: gP3P (Min3P) LO-RANSAC + bundle refinement from PoseLib, all views' 2D-3D
# correspondences, at the defaults of dkpmv.pose.Min3PConfig (PoseLib's default iteration
# counts; stage3 = SolverConfig defaults).
defaults:
  - min3p_schema
  - _self_
