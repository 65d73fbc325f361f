# The DKPMV three-stage solver (stage 1 view-pair RANSAC + DLT, stage 2 Umeyama RANSAC,
# stage 3 robust reprojection refinement). Fields: dkpmv.pose.SolverConfig.
_target_: dkpmv.pose.DKPMVSolver
config:
  _target_: dkpmv.pose.SolverConfig
  tau1_px: 8.0
  pair_score: msac
  pair_score_own_views: false
  max_view_pairs: 28
  stage1_score_points: 64
  stage1_complete_views: 2
  stage1_refits: 0
  tau2_mm: 4.0
  stage2_batch: 64
  stage2_max_hypotheses: 512
  stage2_confidence: 0.999
  stage2_refits: 1
  refine: true
  refine_tau_px: null
  refine_rounds: 2
  refine_coarse_observations: 0
  refine_coarse_steps: 0
  loss: huber
  f_scale_px: 2.0
  max_nfev: 30
  symmetry_pair_hypotheses: 3   # with symmetries: extra view-pair hypotheses when a view is unexplained
  symmetry_relabel: true        # ... and a relabelled-views hypothesis (no two views share an element)
  seed: 0
