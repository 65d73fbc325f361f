# Multi-view instance matching (dkpmv.matching.config.MatchingConfig; DESIGN.md §1 step 3).
# hydra.utils.instantiate(cfg.matching) -> MultiViewMatcher(config=MatchingConfig(...));
# an unknown key fails there with the offending name.
_target_: dkpmv.matching.multiview.MultiViewMatcher
config:
  _target_: dkpmv.matching.config.MatchingConfig
  sampson_threshold_px: 6.0        # seed pair: median Sampson distance below this (px)
  reprojection_threshold_px: 10.0  # other views: median reprojection error below this (px)
  min_common_keypoints: 6          # keypoints needed for a distance to be defined
  statistic: median                # median | mean (the paper; fails with ~10% outlier
                                   # keypoints) | quantile (for heavy outlier rates)
  quantile: 0.25                   # used by statistic=quantile
  assignment: hungarian            # hungarian | greedy, in the non-seed views
  seed_all_pairs: true             # seed tracks from further view pairs for leftovers
  candidate_triangulation: true    # score candidates with the track re-triangulated with them
  max_keypoints: 64                # evenly spread keypoint subset for the distances (null = all)
  min_baseline_mm: 1.0             # skip degenerate view pairs
